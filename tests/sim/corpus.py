"""A randomized corpus of checked episodes: the simulator's invariants over many agent-steps.

Each case is one episode (reset to truncation) of a batch of warehouses, every step checked
by :func:`simcheck.run_checked` (positions, swaps, passability, shelves, headings, the task
cycle, rewards, the sequential mask, ``choose`` never overridden, and at the end the episode
metrics with ``collisions`` 0). Cases take turns over the layout kinds ``small``, ``large``
and ``generated`` (a fresh ``generate_layout`` warehouse each time); everything else is drawn
from the corpus seed and the case's index, so a case can be run again alone:
the warehouse options (:data:`OPTION_SETS`), the test policy (:data:`POLICY_WEIGHTS`: random
raw actions, adversarial ones, ``choose`` from random scores with and without ε, greedy), the
commit orders (the core's, or a random ``step(order=...)`` each step), the batch size, the
episode length and the seed.

``benchmarks/invariant_corpus.py`` runs it from the command line (10⁶ agent-steps);
``test_invariant_corpus.py`` runs a small version in CI and the full one as a ``slow`` test.
"""

from __future__ import annotations

import time
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from simcheck import run_checked

from agvmarl.errors import LayoutError
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.layout import Layout, generate_layout, load_layout

LAYOUT_KINDS = ("small", "large", "generated")

# Warehouse options (WarehouseConfig fields) a case runs with; "half" is half the AGVs the
# layout's charging cells allow (at least one).
OPTION_SETS: dict[str, dict[str, Any]] = {
    "default": {},
    "idle=return, station_capacity=1": {"idle": "return", "station_capacity": 1},
    "station_capacity=1": {"station_capacity": 1},
    "pick_steps=0": {"pick_steps": 0},
    "agent_order=fixed": {"agent_order": "fixed"},
    "state=rich": {"state": "rich"},
    "observation=shortest, reward=shortest": {"observation": "shortest", "reward": "shortest"},
    "n_agents=1": {"n_agents": 1},
    "n_agents=half, station_capacity=2, idle=return": {
        "n_agents": "half",
        "station_capacity": 2,
        "idle": "return",
    },
    "pick_steps=0, agent_order=fixed, state=rich, idle=return, station_capacity=1": {
        "pick_steps": 0,
        "agent_order": "fixed",
        "state": "rich",
        "idle": "return",
        "station_capacity": 1,
    },
}

# How often each test policy (simcheck.policy_actions) is drawn. The greedy ones plan a
# breadth-first path per AGV (about 3x the cost of the others) but are the ones that deliver
# shelves often, so that the whole task cycle is checked many times.
POLICY_WEIGHTS: dict[str, int] = {
    "random": 4,
    "choose": 2,
    "choose_epsilon": 4,
    "crowd": 1,
    "swap": 1,
    "state_mask": 2,
    "epsilon": 4,
    "greedy": 2,
}
ORDERS = ("core", "random")
EPISODE_STEPS = (40, 100, 200)
BATCH_SIZES = (1, 2, 4)


@dataclass(frozen=True)
class Case:
    """One checked episode of the corpus; ``generated`` holds ``generate_layout``'s keyword
    arguments for a generated layout (empty for a built-in)."""

    index: int
    kind: str
    generated: tuple[tuple[str, Any], ...]
    options: str
    policy: str
    orders: str
    seed: int
    num_envs: int
    steps: int

    def layout(self) -> Layout:
        if self.kind != "generated":
            return load_layout(self.kind)
        return generate_layout(**dict(self.generated))

    def describe(self) -> str:
        where = self.kind
        if self.generated:
            where += "(" + ", ".join(f"{k}={v}" for k, v in self.generated) + ")"
        return (
            f"case {self.index}: {where}, options [{self.options}], policy {self.policy}, "
            f"orders {self.orders}, seed {self.seed}, {self.num_envs} envs x {self.steps} steps"
        )


def _generated_params(rng: np.random.Generator) -> tuple[tuple[str, Any], ...]:
    """``generate_layout`` arguments for a valid warehouse (drawn again while invalid)."""
    while True:
        params = {
            "block_rows": int(rng.integers(1, 5)),
            "block_cols": int(rng.integers(1, 7)),
            "block_height": int(rng.integers(1, 4)),
            "block_width": int(rng.integers(1, 4)),
            "stations": int(rng.integers(1, 5)),
            "chargers": int(rng.integers(1, 17)),
            "empty_fraction": float(rng.choice([0.0, 0.1, 0.3, 0.6])),
            "seed": int(rng.integers(0, 10_000)),
        }
        try:
            generate_layout(**params)
        except LayoutError:  # e.g. 3 x 3 blocks, or more stations than the bottom row holds
            continue
        return tuple(params.items())


def draw_case(corpus_seed: int, index: int) -> Case:
    """Case ``index`` of the corpus with seed ``corpus_seed`` (the same every time)."""
    rng = np.random.default_rng([corpus_seed, index])
    kind = LAYOUT_KINDS[index % len(LAYOUT_KINDS)]
    generated = _generated_params(rng) if kind == "generated" else ()
    names = list(POLICY_WEIGHTS)
    weights = np.array([POLICY_WEIGHTS[p] for p in names], dtype=float)
    policy = str(rng.choice(names, p=weights / weights.sum()))
    return Case(
        index=index,
        kind=kind,
        generated=generated,
        options=str(rng.choice(list(OPTION_SETS))),
        policy=policy,
        orders=str(rng.choice(ORDERS)),
        seed=int(rng.integers(0, 2**31 - 1)),
        num_envs=int(rng.choice(BATCH_SIZES)),
        steps=int(rng.choice(EPISODE_STEPS)),
    )


def make_core(case: Case) -> WarehouseBatch:
    """The batch of warehouses of ``case``; the state grid grows to fit a large layout."""
    layout = case.layout()
    options = dict(OPTION_SETS[case.options])
    if options.get("n_agents") == "half":
        options["n_agents"] = max(1, layout.n_chargers // 2)
    options["state_size"] = max(20, layout.rows, layout.cols)
    return WarehouseBatch(layout, num_envs=case.num_envs, max_steps=case.steps, **options)


def run_case(case: Case) -> dict[str, Any]:
    """Run and check one case; AssertionError (naming the step) at the first violation."""
    core = make_core(case)
    out = run_checked(core, case.policy, case.steps, case.seed, orders=case.orders)
    out["layout"] = core.layout
    out["n_agents"] = core.n_agents
    return out


def _failed_check(exc: AssertionError) -> str:
    """The message of a failed check, and where the check is (its source line)."""
    frame = traceback.extract_tb(exc.__traceback__)[-1]
    message = " ".join(str(exc).split()) or "assertion failed"
    return f"{message} [{Path(frame.filename).name}:{frame.lineno}: {frame.line}]"


@dataclass
class CorpusReport:
    """What a corpus run checked. ``agent_steps`` counts the cases that passed; a case with a
    violation is named in ``violations`` with the check that failed."""

    seed: int
    agent_steps: int = 0
    cases: int = 0
    seconds: float = 0.0
    deliveries: int = 0
    overridden: int = 0
    by_kind: Counter[str] = field(default_factory=Counter)
    by_options: Counter[str] = field(default_factory=Counter)
    by_policy: Counter[str] = field(default_factory=Counter)
    by_orders: Counter[str] = field(default_factory=Counter)
    generated_shapes: set[tuple[int, int, int]] = field(default_factory=set)  # rows, cols, N
    violations: list[str] = field(default_factory=list)


def run_corpus(
    agent_steps: int,
    seed: int = 0,
    max_violations: int = 10,
    only: int | None = None,
    log: Callable[[str], None] | None = None,
) -> CorpusReport:
    """Check cases ``0, 1, …`` until ``agent_steps`` agent-steps passed (or ``max_violations``
    cases failed); ``only``: just that one case."""
    report = CorpusReport(seed=seed)
    start = time.perf_counter()
    index = 0 if only is None else only
    while True:
        case = draw_case(seed, index)
        try:
            out = run_case(case)
        except AssertionError as exc:
            report.violations.append(f"{case.describe()}: {_failed_check(exc)}")
        except Exception as exc:  # the simulator crashing is a violation too
            report.violations.append(f"{case.describe()}: {type(exc).__name__}: {exc}")
        else:
            steps = int(out["agent_steps"])
            report.agent_steps += steps
            report.deliveries += int(out["deliveries"].sum())
            report.overridden += int(out["overridden"].sum())
            report.by_kind[case.kind] += steps
            report.by_options[case.options] += steps
            report.by_policy[case.policy] += steps
            report.by_orders[case.orders] += steps
            if case.kind == "generated":
                lay = out["layout"]
                report.generated_shapes.add((lay.rows, lay.cols, int(out["n_agents"])))
        report.cases += 1
        if log and report.cases % 50 == 0:
            log(f"  {report.cases} cases, {report.agent_steps:,} agent-steps")
        index += 1
        if only is not None or len(report.violations) >= max_violations:
            break
        if report.agent_steps >= agent_steps:
            break
    report.seconds = time.perf_counter() - start
    return report


def summary(report: CorpusReport) -> list[str]:
    """The report as lines of text (agent-steps, layouts, violations, seconds)."""

    def shares(counter: Counter[str]) -> str:
        total = max(1, sum(counter.values()))
        return ", ".join(f"{k} {100 * v / total:.0f}%" for k, v in counter.most_common())

    shapes = sorted(report.generated_shapes)
    generated = f"{len(shapes)} generated"
    if shapes:
        generated += (
            f" ({min(r for r, _, _ in shapes)}-{max(r for r, _, _ in shapes)} rows, "
            f"{min(c for _, c, _ in shapes)}-{max(c for _, c, _ in shapes)} cols, "
            f"{min(n for _, _, n in shapes)}-{max(n for _, _, n in shapes)} AGVs)"
        )
    rate = report.agent_steps / report.seconds if report.seconds else 0.0
    lines = [
        f"agent-steps checked: {report.agent_steps:,} in {report.cases} cases (seed {report.seed})",
        f"layouts: {shares(report.by_kind)}; {generated}",
        f"options: {shares(report.by_options)}",
        f"policies: {shares(report.by_policy)}",
        f"orders: {shares(report.by_orders)}",
        f"deliveries: {report.deliveries:,}; overridden actions: {report.overridden:,}",
        f"violations: {len(report.violations)}",
    ]
    lines += [f"  {v}" for v in report.violations]
    lines.append(f"seconds: {report.seconds:.1f} ({rate:,.0f} agent-steps/s)")
    return lines
