"""The import graph of agvmarl: no cycles (lazy imports inside functions included) and the
layering of docs/ARCHITECTURE.md (the simulator knows nothing of learning or experiments;
the learners know nothing of planners or experiments).

The graph is read from the source with ``ast``, so an import inside a function counts like
one at the top. Imports by name through ``importlib`` (the CLI's command modules, the lazy
exports of ``agvmarl`` and ``agvmarl.learn``) are registries, not edges.
"""

from __future__ import annotations

import ast
from pathlib import Path

import agvmarl

ROOT = Path(agvmarl.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(ROOT.rglob("*.py"))}


def _imports(name: str, path: Path) -> set[str]:
    """Every module ``name`` imports anywhere in its source (agvmarl modules by their own
    name, a package by its ``__init__``; other libraries by their top-level name)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for alias in node.names:
                sub = f"{base}.{alias.name}"  # `from pkg import module` is that module
                found.add(sub if sub in MODULES else base)
    return {m if m.startswith("agvmarl") else m.split(".")[0] for m in found} - {name}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _reachable(start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for child in GRAPH.get(todo.pop(), ()):
            if child not in seen:
                seen.add(child)
                todo.append(child)
    return seen


def _cycle() -> list[str] | None:
    """One import cycle of agvmarl's modules (``[a, b, …, a]``), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for child in sorted(GRAPH[node] & GRAPH.keys()):
            if state.get(child) == 1:
                return [*path[path.index(child) :], child]
            if child not in state and (found := visit(child)):
                return found
        path.pop()
        state[node] = 2
        return None

    for name in sorted(GRAPH):
        if name not in state and (found := visit(name)):
            return found
    return None


def test_the_graph_sees_lazy_and_relative_imports() -> None:
    # experiments.sources imports the learners inside a function only.
    assert "agvmarl.learn.policy" in GRAPH["agvmarl.experiments.sources"]
    assert "agvmarl.planners" in GRAPH["agvmarl.experiments.sources"]
    assert {"agvmarl.learn.checkpoint", "torch"} <= GRAPH["agvmarl.learn.policy"]
    assert "agvmarl.sim.core" in GRAPH["agvmarl.sim.episodes"]


def test_no_import_cycle() -> None:
    cycle = _cycle()
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def _offending(layer: str, forbidden: tuple[str, ...]) -> dict[str, list[str]]:
    """Modules of ``layer`` and the forbidden modules they reach, directly or not."""
    out = {}
    for name in GRAPH:
        if _within(name, layer):
            bad = sorted(m for m in _reachable(name) if any(_within(m, f) for f in forbidden))
            if bad:
                out[name] = bad
    return out


def test_the_simulator_imports_no_learning_planning_or_experiments() -> None:
    forbidden = ("torch", "agvmarl.learn", "agvmarl.planners", "agvmarl.experiments")
    assert _offending("agvmarl.sim", forbidden) == {}


def test_the_learners_import_no_planners_or_experiments() -> None:
    assert _offending("agvmarl.learn", ("agvmarl.planners", "agvmarl.experiments")) == {}


def test_the_planners_import_no_torch_learners_or_experiments() -> None:
    forbidden = ("torch", "agvmarl.learn", "agvmarl.experiments")
    assert _offending("agvmarl.planners", forbidden) == {}


def test_learners_reach_the_warehouse_only_through_the_factory() -> None:
    """The learners see the batched API; only ``learn.envs`` builds our warehouse. They may
    use the episode loop (``sim.episodes``), which plays any batched environment."""
    direct = {
        (name, m)
        for name, imported in GRAPH.items()
        if name.startswith("agvmarl.learn")
        for m in imported
        if m.startswith("agvmarl.sim") and m != "agvmarl.sim.episodes"
    }
    assert {name for name, _ in direct} == {"agvmarl.learn.envs"}
