"""What heat maps, replays and transfer tables run: a run directory's policy
(:func:`load_policy`), a planner, or random actions."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from agvmarl.errors import AgvmarlError
from agvmarl.experiments.runs import algo_label, warehouse_config
from agvmarl.rundir import read_config
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.episodes import Policy, RandomPolicy
from agvmarl.sim.layout import Layout, load_layout


@dataclass
class Source:
    """A policy with the layout and warehouse options it is to be run in.

    ``label`` names it in figures; ``layout_ref`` is what ``load_layout`` accepts (a built-in
    name or a file path) and ``run_dir`` the run directory it came from, if any.
    """

    label: str
    policy: Policy
    layout: Layout
    layout_ref: str
    config: WarehouseConfig
    run_dir: Path | None = None
    note: str = ""

    def on(self, layout_ref: str) -> Source:
        """The same policy and warehouse options on another layout (zero-shot transfer)."""
        if layout_ref == self.layout_ref:
            return self
        return replace(self, layout=load_layout(layout_ref), layout_ref=layout_ref)

    def with_steps(self, steps: int | None) -> WarehouseConfig:
        """The warehouse options with ``max_steps`` replaced (None keeps the run's)."""
        return self.config if steps is None else replace(self.config, max_steps=int(steps))


def from_run(run_dir: str | Path, device: str = "cpu") -> Source:
    """The policy of a run directory via :func:`load_policy`.

    Synthetic run directories (``synthetic: true``, written by ``agvmarl sweep --synthetic``)
    have no policy; they are played by random valid actions and labelled so.
    """
    run_dir = Path(run_dir)
    cfg = read_config(run_dir)
    layout_ref = str(cfg.get("layout", "small"))
    algo = algo_label(cfg) or run_dir.name
    seed = cfg.get("seed")
    label = f"{algo}" + (f" seed {seed}" if seed is not None else "")
    note = ""
    if cfg.get("synthetic"):
        policy: Policy = RandomPolicy(int(seed or 0))
        note = "synthetic run: played by random valid actions"
        label += " [synthetic: random]"
    else:
        policy = load_policy(run_dir, device)
    layout = load_layout(_resolve_layout(layout_ref, run_dir))
    return Source(label, policy, layout, layout_ref, warehouse_config(cfg), run_dir, note)


def _resolve_layout(ref: str, run_dir: Path) -> str:
    """A layout path relative to the run directory works too (results moved elsewhere)."""
    if ref.endswith(".txt") and not Path(ref).is_file() and (run_dir / ref).is_file():
        return str(run_dir / ref)
    return ref


def load_policy(run_dir: str | Path, device: str = "cpu") -> Policy:
    """The policy of a run directory: a trained learner, or a planner's baseline run.

    A learner run gives its greedy network (:func:`agvmarl.learn.load_learned_policy`, on
    ``device``); a planner run the planner with its ``planner_options``.
    """
    config = read_config(run_dir)
    try:
        if "planner" in config:
            from agvmarl.planners import make_planner

            return make_planner(config["planner"], **config.get("planner_options", {}))
        from agvmarl.learn.policy import load_learned_policy

        return load_learned_policy(run_dir, device=device)
    except ImportError as exc:  # the learners or planners are not (fully) there yet
        missing = getattr(exc, "name", None) or "agvmarl.learn / agvmarl.planners"
        raise AgvmarlError(
            f"{run_dir}: loading its policy needs {missing}, which is not available in this "
            f"checkout ({exc})"
        ) from exc


def from_planner(
    name: str, layout: str = "small", config: WarehouseConfig | None = None, **options: Any
) -> Source:
    """A classical planner from ``agvmarl.planners.make_planner``."""
    try:
        from agvmarl.planners import make_planner
    except ImportError as exc:
        raise AgvmarlError(
            "planners (agvmarl.planners) are not available in this checkout"
        ) from exc
    policy = make_planner(name, **options)
    return Source(
        f"{name} (planner)", policy, load_layout(layout), layout, config or WarehouseConfig()
    )


def from_random(
    layout: str = "small", config: WarehouseConfig | None = None, seed: int = 0
) -> Source:
    """Uniformly random valid actions (a baseline that needs nothing trained)."""
    return Source(
        "random", RandomPolicy(seed), load_layout(layout), layout, config or WarehouseConfig()
    )


def resolve(
    spec: str,
    layout: str = "small",
    config: WarehouseConfig | None = None,
    device: str = "cpu",
    seed: int = 0,
) -> Source:
    """``RUN_DIR`` | ``planner:NAME`` | ``random`` → a :class:`Source`."""
    if spec == "random":
        return from_random(layout, config, seed)
    if spec.startswith("planner:"):
        return from_planner(spec.split(":", 1)[1], layout, config)
    path = Path(spec)
    if not path.is_dir():
        raise AgvmarlError(f"{spec}: no such run directory (or say planner:NAME or random)")
    return from_run(path, device)
