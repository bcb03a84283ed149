"""The fleet-size study: controllers on generated warehouses that grow with their fleet.

For every fleet size of :data:`FLEETS` a Kiva-style warehouse is generated (its parameters
and seed are the registry entry, so the layout is the same every time) with about one AGV
per 20 cells, the density of the built-in layouts; every controller plays the same
held-out episodes on it:

- the planners of :data:`agvmarl.planners.PLANNERS` (``--planners``);
- trained runs (``--runs``: run directories or results folders with checkpoints), applied
  as they are: the agent network sees only its own local window, so it drives any fleet on
  any layout (zero-shot, as ``agvmarl transfer`` plays it);
- the throughput bound (:func:`agvmarl.planners.bound.throughput_bound`), which no
  controller can beat in expectation.

Each (controller, fleet size, cell seed) is one *cell*, played by :func:`run_cell` into its
own run directory ``OUT/runs/fleet<N>/<controller>/seed<k>/`` (``config.yaml``,
``episodes.csv`` and ``status.json``, as a planner's ``agvmarl baseline`` writes them, but no
``metrics.csv``: it has no training curve, and ``agvmarl plot``/``report`` of a folder above
it do not take it for a training run), so the grid goes through the sweep's backends
(:func:`agvmarl.experiments.sweep.run_sweep`: local worker processes or a Ray cluster), a
stopped study resumes where it stopped, and the tables are read back from the run
directories alone.

Every episode is played on its own (one warehouse, a batch of one), so the decision time is
that of one warehouse. ``ms_per_step`` is the CPU time of the controller's ``act`` alone
(observations, network or search, and the masking it calls), not the simulator's step, in
the playing thread (``time.thread_time``), with one torch thread: what one core spends per
decision, unaffected by other processes sharing the machine. ``wall_ms_per_step`` is the
same interval on the wall clock.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from agvmarl import rundir
from agvmarl.config import to_mapping
from agvmarl.errors import AgvmarlError, ConfigError
from agvmarl.experiments.runs import Run, algo_order, layout_name, warehouse_config
from agvmarl.experiments.stats import summarize
from agvmarl.experiments.sweep import RunSpec, SweepReport, run_sweep
from agvmarl.experiments.tables import Section, Table, Value
from agvmarl.provenance import software_versions
from agvmarl.rundir import HELD_OUT_SEED
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.episodes import Policy, evaluate
from agvmarl.sim.layout import Layout, generate_layout, load_layout


@dataclass(frozen=True)
class Fleet:
    """One warehouse of the study: :func:`agvmarl.sim.layout.generate_layout`'s parameters.

    One AGV per charging cell (``chargers`` = the fleet), blocks of 2 x 2 shelves, about one
    picking station per 10 AGVs.
    """

    block_rows: int
    block_cols: int
    stations: int
    seed: int = 0

    def generate(self, agvs: int) -> Layout:
        return generate_layout(
            block_rows=self.block_rows,
            block_cols=self.block_cols,
            stations=self.stations,
            chargers=agvs,
            seed=self.seed,
        )

    def params(self, agvs: int) -> dict[str, int]:
        """The generator's arguments (what ``agvmarl layout generate`` takes)."""
        return {
            "block_rows": self.block_rows,
            "block_cols": self.block_cols,
            "stations": self.stations,
            "chargers": agvs,
            "seed": self.seed,
        }


# Fleet size -> its warehouse: 31x31, 44x43, 60x61 and 100x100 cells, 0.050-0.055 AGVs per
# cell (small: 0.042, large: 0.035; the 100x100 of benchmarks/bench_inference_scale.py).
FLEETS: dict[int, Fleet] = {
    20: Fleet(block_rows=5, block_cols=6, stations=2),  # 20x19: for quick tries and tests
    50: Fleet(block_rows=9, block_cols=10, stations=5),
    100: Fleet(block_rows=13, block_cols=14, stations=10),
    200: Fleet(block_rows=18, block_cols=20, stations=20),
    500: Fleet(block_rows=31, block_cols=33, stations=50),
}
STUDY_FLEETS = (50, 100, 200, 500)
BOUND = "bound"  # the controller column of the throughput bound
# Columns of a cell's episodes.csv after the usual ones: the controller's decision time.
TIMING_COLUMNS = ("decisions", "ms_per_step", "wall_ms_per_step")
CSV_KEYS = ("controller", "trained_on", "layout", "agvs", "rows", "cols", "runs", "episodes")
CSV_STEPS = "steps"
SUMMARY_METRICS = ("deliveries_per_100_steps", "ms_per_step", "deliveries", "avg_path_length")


def fleet_layout(agvs: int) -> Layout:
    """The generated warehouse of fleet size ``agvs`` (a key of :data:`FLEETS`)."""
    if agvs not in FLEETS:
        raise ConfigError(
            f"fleet size {agvs}: no warehouse for it (agvmarl.experiments.scale.FLEETS has "
            f"{', '.join(map(str, FLEETS))})"
        )
    return FLEETS[agvs].generate(agvs)


def parse_fleets(text: str) -> list[int]:
    """``"50,100"`` -> ``[50, 100]``, each a key of :data:`FLEETS` (ConfigError if not)."""
    out: list[int] = []
    for item in text.split(","):
        try:
            agvs = int(item.strip())
        except ValueError:
            raise ConfigError(f"--fleets: {item.strip()!r} is not a whole number") from None
        fleet_layout(agvs)  # the one check of a known size
        if agvs in out:
            raise ConfigError(f"--fleets: {agvs} is named twice")
        out.append(agvs)
    return out


def parse_caps(texts: Sequence[str]) -> dict[tuple[str, int], int]:
    """``["whca:500=200"]`` -> ``{("whca", 500): 200}``: shorter episodes for one
    controller at one fleet size (a planner too slow to play full ones)."""
    caps: dict[tuple[str, int], int] = {}
    for text in texts:
        try:
            left, steps_text = text.split("=")
            name, agvs_text = left.rsplit(":", 1)
            caps[(name.strip(), int(agvs_text))] = int(steps_text)
        except ValueError:
            raise ConfigError(
                f"--cap {text!r}: say CONTROLLER:AGVS=STEPS, e.g. whca:500=200"
            ) from None
    for (name, agvs), cap in caps.items():
        fleet_layout(agvs)
        if cap < 1:
            raise ConfigError(f"--cap {name}:{agvs}={cap}: steps must be >= 1")
    return caps


def write_layouts(fleets: Sequence[int], folder: str | Path) -> dict[int, str]:
    """Write ``fleet<N>.txt`` for each fleet size into ``folder``; ``{agvs: path}``. A file
    already there with other cells is refused (a study must not mix two warehouses)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for agvs in fleets:
        text = fleet_layout(agvs).to_text()
        path = folder / f"fleet{agvs}.txt"
        if path.is_file() and path.read_text().strip() != text.strip():
            raise AgvmarlError(
                f"{path} holds another warehouse than FLEETS[{agvs}] generates; move it away"
            )
        if not path.is_file():
            path.write_text(text + "\n")
        paths[agvs] = portable(path)
    return paths


# ------------------------------------------------------------------------------ controllers
def portable(path: str | Path) -> str:
    """``path`` relative to the working directory where it lies below it (a study kept in a
    repository names its layouts and controllers wherever the repository is), else
    absolute."""
    full = Path(path).resolve()
    try:
        return str(full.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(full)


def controller_name(run: Run) -> str:
    """A trained run's controller: its algorithm, ``ALGO+OBSERVATION`` where it saw another
    observation than SPEC §5's (runs of one algorithm that see differently stay apart)."""
    observation = warehouse_config(run.config).observation
    return run.algo if observation == WarehouseConfig().observation else f"{run.algo}+{observation}"


def controller_dirname(source: str, run: Run | None) -> str:
    """A cell's folder name: ``planner-NAME``, or ``CONTROLLER-LAYOUT-seedK`` for a trained
    run (so runs of one algorithm trained on different layouts stay apart)."""
    if run is None:
        return source.replace(":", "-")
    return f"{controller_name(run)}-{run.layout}-seed{run.seed}"


def learner_sources(paths: Sequence[str | Path]) -> list[Run]:
    """The trained runs in ``paths`` (run directories or results folders); AgvmarlError for
    a path that holds none, a planner run, an unfinished run or one without its model."""
    from agvmarl.experiments.runs import find_runs

    runs: dict[Path, Run] = {}
    for path in paths:
        found = find_runs(path)  # AgvmarlError: no such folder, or no run directory in it
        learners = [r for r in found if not r.is_planner]
        if not learners:
            raise AgvmarlError(f"{path}: holds planner runs only; --runs takes trained runs")
        for run in learners:
            if run.unfinished:
                raise AgvmarlError(f"{run.path}: the run is not finished (status {run.state})")
            if not rundir.files(run.path).model.is_file():
                raise AgvmarlError(
                    f"{run.path}: no {rundir.files(run.path).model.relative_to(run.path)} "
                    "(a collected run keeps no checkpoints; give the run's own directory)"
                )
            runs.setdefault(run.path.resolve(), run)
    return list(runs.values())


# ------------------------------------------------------------------------------ the grid
@dataclass(frozen=True)
class CellSpec(RunSpec):
    """One cell: ``source`` (``planner:NAME`` or a trained run's directory) on the warehouse
    of ``agvs`` AGVs (``layout``, its file), ``episodes`` episodes of ``steps`` steps with
    seeds ``first_seed + i``. ``algo`` names the controller, ``seed`` the cell seed."""

    source: str = ""
    agvs: int = 0
    episodes: int = 5
    steps: int = 500
    first_seed: int = HELD_OUT_SEED
    trained_on: str = ""

    @property
    def name(self) -> str:
        """``fleet<N>/<controller folder>/seed<k>``: runs of one algorithm trained on
        different layouts stay apart in the study's log."""
        path = Path(self.run_dir)
        return f"{path.parent.parent.name}/{path.parent.name}/{path.name}"


def build_cells(
    fleets: Sequence[int],
    planners: Sequence[str],
    runs: Sequence[Run],
    out: str | Path,
    episodes: int = 5,
    seeds: int = 1,
    steps: int = 500,
    caps: Mapping[tuple[str, int], int] | None = None,
) -> list[CellSpec]:
    """Every cell of the study, fleet sizes outermost; writes the layouts to
    ``OUT/layouts``. Cell seed k plays episode seeds ``HELD_OUT_SEED + k*episodes + i``.
    ``caps``: ``(controller, agvs) -> steps`` for shorter episodes (:func:`parse_caps`)."""
    from agvmarl.planners import PLANNERS

    for name in planners:
        if name not in PLANNERS:
            raise ConfigError(f"planner {name!r}: not one of {', '.join(PLANNERS)}")
    if episodes < 1 or seeds < 1 or steps < 1:
        raise ConfigError("episodes, seeds and steps must be >= 1")
    caps = dict(caps or {})
    sources: list[tuple[str, str, Run | None, str]] = [
        (f"planner:{p}", p, None, "") for p in planners
    ] + [(portable(r.path), controller_name(r), r, r.layout) for r in runs]
    known = {name for _, name, _, _ in sources}
    for name, agvs in caps:
        if name not in known:
            raise ConfigError(f"--cap {name}:{agvs}: no controller {name!r} in this study")
    layouts = write_layouts(fleets, Path(out) / "layouts")
    root = Path(out).resolve() / "runs"
    cells = []
    for agvs in fleets:
        for source, name, run, trained_on in sources:
            for k in range(seeds):
                run_dir = root / f"fleet{agvs}" / controller_dirname(source, run) / f"seed{k}"
                cells.append(
                    CellSpec(
                        algo=source if run is None else name,
                        layout=layouts[agvs],
                        seed=k,
                        run_dir=str(run_dir),
                        threads=1,
                        source=source,
                        agvs=agvs,
                        episodes=episodes,
                        steps=caps.get((name, agvs), steps),
                        first_seed=HELD_OUT_SEED + k * episodes,
                        trained_on=trained_on,
                    )
                )
    return cells


class TimedPolicy:
    """A policy whose ``act`` calls are timed: ``cpu_s`` (this thread's CPU time) and
    ``wall_s`` summed over ``calls``. Everything else is the wrapped policy's."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy
        self.name = policy.name
        self.cpu_s = 0.0
        self.wall_s = 0.0
        self.calls = 0

    def reset(self, env: Any) -> None:
        self.policy.reset(env)

    def act(self, env: Any) -> tuple[np.ndarray, np.ndarray | None]:
        cpu, wall = time.thread_time(), time.perf_counter()
        out = self.policy.act(env)
        self.cpu_s += time.thread_time() - cpu
        self.wall_s += time.perf_counter() - wall
        self.calls += 1
        return out

    def __getattr__(self, name: str) -> Any:  # episode_metrics and the like
        return getattr(self.policy, name)


def cell_config(spec: CellSpec) -> dict[str, Any]:
    """A cell's ``config.yaml``: what it played, and how to generate its warehouse."""
    return {
        "study": "scale",
        "controller": spec.algo,
        "source": spec.source,
        "trained_on": spec.trained_on,
        "layout": spec.layout,
        "agvs": spec.agvs,
        "generator": FLEETS[spec.agvs].params(spec.agvs),
        "seed": spec.seed,
        "episodes": spec.episodes,
        "episode_seeds": [spec.first_seed, spec.first_seed + spec.episodes - 1],
        "steps": spec.steps,
    }


def _policy_and_config(spec: CellSpec) -> tuple[Policy, WarehouseConfig]:
    """The controller of ``spec`` and the warehouse options it plays in: a trained run its
    own (but the fleet and the episode length of the study), a planner the defaults."""
    from agvmarl.experiments.sources import from_planner, from_run

    if spec.source.startswith("planner:"):
        source = from_planner(spec.source.split(":", 1)[1], spec.layout)
    else:
        import torch

        torch.set_num_threads(1)  # one core: the decision time of ms_per_step
        source = from_run(spec.source).on(spec.layout)
    config = replace(source.config, n_agents=None, max_steps=spec.steps)
    return source.policy, config


def run_cell(spec: RunSpec) -> str:
    """Play one cell (a :class:`CellSpec`) into its run directory; returns ``finished``.
    The sweep's ``run_fn``: picklable, so it runs in a worker process or on a Ray node."""
    if not isinstance(spec, CellSpec):
        raise AgvmarlError(f"{spec.name}: not a cell of the fleet-size study")
    out = Path(spec.run_dir)
    with rundir.lock_run(out, "agvmarl scale"):
        if rundir.read_status(out).get("state") == "finished":
            return "finished"
        policy, config = _policy_and_config(spec)
        # One warehouse, built once (its tables take seconds at 500 AGVs) and reset for
        # each episode by evaluate: the same episodes as a fresh warehouse per episode.
        batch = WarehouseBatch(load_layout(spec.layout), num_envs=1, config=config)
        rows = []
        start, cpu = time.perf_counter(), time.process_time()
        for i in range(spec.episodes):
            seed = spec.first_seed + i
            timed = TimedPolicy(policy)
            result = evaluate(timed, lambda _n: batch, 1, seed).with_policy_metrics()
            episode = result.episodes[0]
            calls = max(timed.calls, 1)
            rows.append(
                {
                    "training_step": 0,
                    "env_steps": 0,
                    "episode": i,
                    "seed": seed,
                    **episode,
                    "decisions": timed.calls,
                    "ms_per_step": 1000 * timed.cpu_s / calls,
                    "wall_ms_per_step": 1000 * timed.wall_s / calls,
                }
            )
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        try:
            rundir.write_config(out, {**cell_config(spec), "env": to_mapping(config)})
            rundir.files(out).episodes.unlink(missing_ok=True)
            rundir.append_episodes(out, list(rows[0]), rows)
            status = {
                "state": "finished",
                "controller": spec.algo,
                "episodes": spec.episodes,
                "wall_time_s": round(wall, 3),
                "cpu_time_s": round(cpu, 3),  # the cell's cost, whatever else ran
                "software": software_versions(),
            }
            rundir.write_status(out, status)
        except OSError as exc:
            raise AgvmarlError(f"{out}: cannot write the cell ({exc.strerror})") from exc
    return "finished"


def run_study(
    cells: Sequence[CellSpec],
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    log: Callable[[str], None] | None = print,
) -> SweepReport:
    """Play every unfinished cell through the sweep's backend (finished ones are skipped)."""
    return run_sweep(
        cells, run_fn=run_cell, workers=workers, backend=backend, address=address, log=log
    )


# ------------------------------------------------------------------------------ results
@dataclass
class Group:
    """One row of the study: a controller (and where it was trained) at one fleet size;
    ``values``: metric -> per-episode values over all its cells (runs and cell seeds)."""

    controller: str
    trained_on: str
    layout: str
    agvs: int
    rows: int
    cols: int
    steps: list[int] = field(default_factory=list)
    runs: set[str] = field(default_factory=set)
    values: dict[str, list[float]] = field(default_factory=dict)


def read_cells(out: str | Path) -> list[Group]:
    """The study's rows from the run directories under ``OUT/runs`` (finished cells only),
    in fleet-size, planner-then-learner order, and a :data:`BOUND` row per fleet size."""
    root = Path(out) / "runs"
    if not root.is_dir():
        raise AgvmarlError(f"{out}: no fleet-size study here (no runs/ folder)")
    groups: dict[tuple[str, str, int], Group] = {}
    for cfg_path in sorted(root.glob("fleet*/*/seed*/" + rundir.CONFIG_FILE)):
        cell = cfg_path.parent
        if rundir.read_status(cell).get("state") != "finished":
            continue
        cfg = rundir.read_config(cell)
        if cfg.get("study") != "scale":
            raise AgvmarlError(f"{cell}: not a cell of the fleet-size study")
        episodes = rundir.read_episodes(rundir.files(cell).episodes)
        layout = _layout_of(cfg, cell)
        agvs = int(cfg["agvs"])
        key = (str(cfg["controller"]), str(cfg.get("trained_on", "")), agvs)
        group = groups.setdefault(
            key, Group(key[0], key[1], layout_name(cfg["layout"]), agvs, layout.rows, layout.cols)
        )
        steps = int(cfg["steps"])
        group.steps.append(steps)
        group.runs.add(str(cfg["source"]))
        per_100 = 100.0 * episodes["deliveries"] / steps
        for name, values in (("deliveries_per_100_steps", per_100), *episodes.items()):
            group.values.setdefault(name, []).extend(float(v) for v in values)
    if not groups:
        raise AgvmarlError(f"{out}: no finished cell under runs/")
    for agvs in sorted({g.agvs for g in groups.values()}):
        some = next(g for g in groups.values() if g.agvs == agvs)
        groups[(BOUND, "", agvs)] = _bound_group(some)
    return sorted(groups.values(), key=_order)


def _layout_of(cfg: Mapping[str, Any], cell: Path) -> Layout:
    """The cell's warehouse: its layout file, or generated again from its parameters (the
    study folder moved elsewhere)."""
    path = Path(str(cfg["layout"]))
    if path.is_file():
        return load_layout(path)
    return FLEETS[int(cfg["agvs"])].generate(int(cfg["agvs"]))


def _bound_group(like: Group) -> Group:
    """The throughput bound on ``like``'s warehouse, as a row (one value, no timing)."""
    from agvmarl.planners.bound import throughput_bound

    steps = max(like.steps)  # the study's episode length (a capped cell plays fewer)
    layout = fleet_layout(like.agvs)
    bound = throughput_bound(layout, WarehouseConfig(max_steps=steps)).deliveries
    group = Group(BOUND, "", like.layout, like.agvs, like.rows, like.cols, [steps])
    group.values = {"deliveries": [bound], "deliveries_per_100_steps": [100 * bound / steps]}
    return group


def _order(g: Group) -> tuple:
    kind = 0 if g.controller == BOUND else 1 if g.controller.startswith("planner:") else 2
    return (g.agvs, kind, algo_order(g.controller), g.trained_on)


def label(g: Group) -> str:
    """How a row's controller is named in the tables and figures."""
    if g.controller.startswith("planner:"):
        return g.controller.split(":", 1)[1]
    if g.trained_on:
        return f"{g.controller} (trained on {g.trained_on})"
    return g.controller


def scale_section(groups: Sequence[Group]) -> Section:
    """``scale.md`` (throughput and decision time per controller and fleet size, mean ± 95 %
    Student-t half width over episodes) and ``scale.csv`` (every row: mean, ``_low`` and
    ``_high`` of each metric)."""
    fleets = sorted({g.agvs for g in groups})
    by_label: dict[str, dict[int, Group]] = {}
    for g in groups:
        by_label.setdefault(label(g), {})[g.agvs] = g
    sizes = {g.agvs: f"{g.rows}x{g.cols}" for g in groups}
    head = ("controller", *(f"{n} AGVs ({sizes[n]})" for n in fleets))
    tables = []
    for metric, title, digits in (
        ("deliveries_per_100_steps", "deliveries per 100 steps", 1),
        ("ms_per_step", "decision time (ms per step, one core)", 2),
    ):
        shown: list[tuple[Value, ...]] = []
        for name, by_fleet in by_label.items():
            row: list[Value] = [name]
            for n in fleets:
                found = by_fleet.get(n)
                values = [] if found is None else found.values.get(metric, [])
                s = summarize(values)
                if not s.n:
                    row.append("–")
                elif math.isfinite(s.half_width):
                    row.append(f"{s.mean:.{digits}f} ± {s.half_width:.{digits}f}")
                else:
                    row.append(f"{s.mean:.{digits}f}")
            if any(cell != "–" for cell in row[1:]):
                shown.append(tuple(row))
        tables.append(Table(head, tuple(shown), title=title, left=1))
    capped = sorted(
        {
            (label(g), g.agvs, min(g.steps))
            for g in groups
            if min(g.steps) < max(max(h.steps) for h in groups if h.agvs == g.agvs)
        }
    )
    notes = [
        "Mean ± 95 % Student-t half width over the episodes (every episode its own held-out "
        f"seed from {HELD_OUT_SEED}; a trained row pools its runs). Decision time: CPU time "
        "of the controller's act per step (observations, network or search, masking; not "
        "the simulator's step), one thread. Bound: the throughput bound (no controller "
        "beats it in expectation)."
    ]
    if capped:
        notes.append(
            "Shorter episodes (deliveries per 100 steps of those): "
            + "; ".join(f"{name} at {n} AGVs: {steps} steps" for name, n, steps in capped)
            + "."
        )
    tables[-1] = replace(tables[-1], notes=tuple(notes))
    data_rows = []
    for g in groups:
        row_values: list[Value] = [
            g.controller,
            g.trained_on,
            g.layout,
            g.agvs,
            g.rows,
            g.cols,
            len(g.runs) if g.controller != BOUND else 0,
            len(g.values.get("deliveries", [])) if g.controller != BOUND else 0,
            min(g.steps),
        ]
        for metric in SUMMARY_METRICS:
            s = summarize(g.values.get(metric, []))
            row_values += [s.mean, s.low, s.high] if s.n else [math.nan] * 3
        data_rows.append(tuple(row_values))
    columns = (*CSV_KEYS, CSV_STEPS) + tuple(
        f"{m}{end}" for m in SUMMARY_METRICS for end in ("", "_low", "_high")
    )
    data = Table(columns, tuple(data_rows))
    return Section("scale", "Fleet size: throughput and decision time", tuple(tables), data)


def draw_scale(
    groups: Sequence[Group], out_dir: str | Path, formats: Sequence[str] = ("png", "svg")
) -> list[Path]:
    """``scale_throughput.<fmt>`` (deliveries per 100 steps against fleet size, 95 % CI
    bars; the bound dotted) and ``scale_decision_time.<fmt>`` (ms per step, log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from agvmarl.experiments.plots import STYLE

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    by_label: dict[str, list[Group]] = {}
    for g in groups:
        by_label.setdefault(label(g), []).append(g)
    fleets = sorted({g.agvs for g in groups})
    cmap = plt.get_cmap("tab10")
    written: list[Path] = []
    with plt.rc_context(STYLE):  # type: ignore[arg-type]  # stubs want literal rc keys
        for stem, metric, ylabel, log in (
            ("scale_throughput", "deliveries_per_100_steps", "deliveries per 100 steps", False),
            ("scale_decision_time", "ms_per_step", "decision time (ms per step, one core)", True),
        ):
            fig, ax = plt.subplots(figsize=(6.6, 3.4), layout="constrained")
            colour = 0
            for name, rows in by_label.items():
                stats = [(g.agvs, summarize(g.values.get(metric, []))) for g in rows]
                stats = [(n, s) for n, s in stats if s.n]
                if not stats:
                    continue
                x = np.array([n for n, _ in stats], dtype=float)
                y = np.array([s.mean for _, s in stats])
                err = np.array(
                    [s.half_width if math.isfinite(s.half_width) else 0 for _, s in stats]
                )
                if name == BOUND:
                    ax.plot(x, y, ":", color="black", label="throughput bound")
                    continue
                planner = rows[0].controller.startswith("planner:")
                ax.errorbar(
                    x,
                    y,
                    yerr=err,
                    marker="s" if planner else "o",
                    linestyle="--" if planner else "-",
                    color=cmap(colour % 10),
                    capsize=2,
                    markersize=3.5,
                    label=name,
                )
                colour += 1
            ax.set_xscale("log")
            ax.set_xticks(fleets, [str(n) for n in fleets])
            ax.minorticks_off()
            if log:
                ax.set_yscale("log")
            ax.set_xlabel("AGVs (the warehouse grows with the fleet)")
            ax.set_ylabel(ylabel)
            ax.legend(frameon=False, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
            for fmt in formats:
                path = out_dir / f"{stem}.{fmt}"
                fig.savefig(path, dpi=200, metadata={"Date": None} if fmt == "svg" else {})
                written.append(path)
            plt.close(fig)
    return written


__all__ = [
    "BOUND",
    "FLEETS",
    "STUDY_FLEETS",
    "CellSpec",
    "Fleet",
    "Group",
    "TimedPolicy",
    "build_cells",
    "draw_scale",
    "fleet_layout",
    "learner_sources",
    "parse_caps",
    "parse_fleets",
    "read_cells",
    "run_cell",
    "run_study",
    "scale_section",
    "write_layouts",
]
