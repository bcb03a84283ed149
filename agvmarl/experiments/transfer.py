"""Zero-shot transfer: trained runs played on layouts they were not trained on.

Every learner run plays the same ``episodes`` greedy episodes (seeds ``seed…``, the run's
warehouse options) on every target layout, its own included, so the in-domain cell and the
transfer cells are measured alike. The agent network is shared by all AGVs and sees only
its 2×9×9 neighbourhood, so it can drive any number of AGVs on any layout. Planners need no
training: they play the same episodes on each target as the reference.

A run's value is the mean over its episodes; an (algorithm, training layout) group is
summarised over its runs (seeds) with the 95 % Student-t interval.

Cells are deterministic (same checkpoint, same episode seeds), so a table interrupted half
way can be completed: the CSV gets each cell as it is played, and :func:`read_transfer_csv`
gives them back to :func:`evaluate_transfer` (``done=``), which plays only the rest.

A table can also grow: the cells of an earlier table (``merge=``, e.g. its CSV read back)
are kept as they are, beside the cells of new runs played on the same layouts and episodes.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from agvmarl.errors import AgvmarlError
from agvmarl.experiments.runs import (
    METRIC_LABELS,
    Run,
    algo_order,
    find_runs,
    layout_name,
    layout_order,
    read_run,
    warehouse_config,
)
from agvmarl.experiments.sources import Source, from_planner, from_run
from agvmarl.experiments.stats import summarize
from agvmarl.experiments.tables import Bold, Section, Table, Value
from agvmarl.rundir import HELD_OUT_SEED
from agvmarl.sim.episodes import evaluate
from agvmarl.sim.layout import load_layout

TRANSFER_METRICS = ("deliveries", "avg_path_length")
# The CSV's first columns; the metrics (means over episodes) follow.
CSV_KEYS = ("algo", "trained_on", "evaluated_on", "source", "episodes", "first_seed", "steps")


@dataclass
class Cell:
    """One source on one target layout: means over its episodes."""

    algo: str
    trained_on: str  # "" for planners
    evaluated_on: str
    source: str  # the run directory, or the planner's label
    episodes: int
    metrics: dict[str, float]
    first_seed: int = HELD_OUT_SEED  # episodes played: seeds first_seed … + episodes - 1
    steps: int | None = None  # the episode length, if not the source's own

    @property
    def in_domain(self) -> bool:
        return self.trained_on == self.evaluated_on


def learner_runs(paths: Sequence[str | Path], finished_only: bool = True) -> list[Run]:
    """The learner runs (not planners) in ``paths``: run directories or results folders,
    each folder's runs in layout, algorithm, seed order; a run named twice is taken once.
    Runs still training or stopped early are left out unless ``finished_only`` is False."""
    found: dict[Path, Run] = {}
    for path in paths:
        for run in find_runs(path):
            if run.is_planner or (finished_only and run.unfinished):
                continue
            found.setdefault(run.path.resolve(), run)
    return list(found.values())


def evaluate_transfer(
    runs: Sequence[Run | str | Path],
    layouts: Sequence[str],
    planners: Sequence[str] = (),
    episodes: int = 10,
    seed: int = HELD_OUT_SEED,
    steps: int | None = None,
    device: str = "cpu",
    progress: Callable[[Cell], None] | None = None,
    done: Sequence[Cell] = (),
    merge: Sequence[Cell] = (),
) -> list[Cell]:
    """Play each run (and each planner) on each layout of ``layouts``; one :class:`Cell`
    per (source, layout). ``steps`` replaces the episode length (default: the run's).

    ``done``: cells of an earlier, interrupted call with the same ``episodes``, ``seed`` and
    ``steps`` (AgvmarlError otherwise); they are kept in place and not played again, and
    ``progress`` is called for the new cells only.

    ``merge``: the cells of an earlier table of other sources, kept as they are: the learner
    cells first, then this call's, then the planners' (see :func:`check_merge`).
    """
    for ref in layouts:
        load_layout(ref)  # a bad layout fails before anything is played
    read = [run if isinstance(run, Run) else read_run(run) for run in runs]
    check_merge(merge, [str(run.path) for run in read], layouts, planners, episodes, seed, steps)
    kept: dict[tuple[str, str], Cell] = {}
    for cell in done:
        if (cell.episodes, cell.first_seed, cell.steps) != (episodes, seed, steps):
            raise AgvmarlError(
                f"the cells to resume were played with --episodes {cell.episodes}, --seed "
                f"{cell.first_seed}, --steps {cell.steps}; this call asks for {episodes}, "
                f"{seed}, {steps}"
            )
        kept[(cell.source, cell.evaluated_on)] = cell
    cells: list[Cell] = []

    def play(source: Source, algo: str, trained_on: str, name: str) -> None:
        config = source.with_steps(steps)
        results = evaluate(source.policy, source.layout, episodes, seed, config)
        target = layout_name(source.layout_ref)
        cell = Cell(algo, trained_on, target, name, episodes, results.mean, seed, steps)
        cells.append(cell)
        if progress is not None:
            progress(cell)

    def keep(name: str, ref: str) -> bool:
        """Put the kept cell of ``name`` on ``ref`` in its place; False if there is none."""
        known = kept.get((name, layout_name(ref)))
        if known is not None:
            cells.append(known)
        return known is not None

    reference_config = None
    for run in read:
        name = str(run.path)
        # The planners play in the first run's warehouse (same options, e.g. max_steps).
        reference_config = reference_config or warehouse_config(run.config)
        if all((name, layout_name(ref)) in kept for ref in layouts):
            for ref in layouts:
                keep(name, ref)
            continue  # not even its checkpoint is loaded
        source = from_run(run.path, device)
        for ref in layouts:
            if not keep(name, ref):
                play(source.on(ref), run.algo, run.layout, name)
    for planner_name in planners:
        for ref in layouts:
            planner = from_planner(planner_name, ref, reference_config)
            if not keep(planner.label, ref):
                play(planner, f"planner:{planner_name}", "", planner.label)
    # Learners before planners, the earlier table's cells first in each (a stable sort).
    return sorted([*merge, *cells], key=lambda c: c.algo.startswith("planner:"))


def check_merge(
    merge: Sequence[Cell],
    sources: Sequence[str],
    layouts: Sequence[str],
    planners: Sequence[str] = (),
    episodes: int = 10,
    seed: int = HELD_OUT_SEED,
    steps: int | None = None,
) -> None:
    """AgvmarlError unless the cells of an earlier table (``merge``) can stand beside new
    ones: the same ``episodes``, ``seed`` and ``steps``, the same target ``layouts`` (as
    names), each of its cells once, and none of the new ``sources`` (run directories) or
    ``planners`` in it already. A run is matched by its path resolved, or by its last three
    parts (``<layout>/<algo>/seed<k>`` in a results folder: a collected copy of a run is the
    same run)."""
    if not merge:
        return
    played = {(c.episodes, c.first_seed, c.steps) for c in merge}
    if played != {(episodes, seed, steps)}:
        was = " and ".join(
            f"--episodes {e} --seed {f} --steps {s}" for e, f, s in sorted(played, key=str)
        )
        raise AgvmarlError(
            f"the table to merge was played with {was}; this call asks for --episodes "
            f"{episodes} --seed {seed} --steps {steps}"
        )
    known = sorted({c.evaluated_on for c in merge})
    asked = sorted({layout_name(ref) for ref in layouts})
    if known != asked:
        raise AgvmarlError(
            f"the table to merge covers the layouts {', '.join(known)}; this call plays "
            f"{', '.join(asked)} (the same targets, or the table would have holes)"
        )
    seen: set[tuple[str, str]] = set()
    for cell in merge:
        if (cell.source, cell.evaluated_on) in seen:
            raise AgvmarlError(f"the table to merge has {cell.source} on {cell.evaluated_on} twice")
        seen.add((cell.source, cell.evaluated_on))

    def identities(source: str) -> list[tuple[str, ...]]:
        path = Path(source)
        return [(str(path.resolve()),)] + ([path.parts[-3:]] if len(path.parts) >= 3 else [])

    known_runs = {
        key: c.source
        for c in merge
        if not c.algo.startswith("planner:")
        for key in identities(c.source)
    }
    for source in sources:
        twice = next((known_runs[k] for k in identities(source) if k in known_runs), None)
        if twice is not None:
            raise AgvmarlError(
                f"{source}: this run is already in the table to merge (as {twice}); leave it "
                "out of this call or out of that table"
            )
    algos = {c.algo for c in merge}
    for name in planners:
        if f"planner:{name}" in algos:
            raise AgvmarlError(
                f"planner {name}: already in the table to merge; leave --planner {name} out "
                "(its cells are kept)"
            )


def _groups(cells: Sequence[Cell]) -> dict[tuple[str, str], dict[str, list[Cell]]]:
    """``(algo, trained_on) -> evaluated_on -> cells``, learners first, in the usual order."""
    groups: dict[tuple[str, str], dict[str, list[Cell]]] = {}
    for cell in cells:
        groups.setdefault((cell.algo, cell.trained_on), {}).setdefault(
            cell.evaluated_on, []
        ).append(cell)

    def key(item: tuple[tuple[str, str], object]) -> tuple:
        algo, trained_on = item[0]
        return (algo.startswith("planner:"), layout_order(trained_on), algo_order(algo))

    return dict(sorted(groups.items(), key=key))


def _targets(cells: Sequence[Cell]) -> list[str]:
    return list(dict.fromkeys(c.evaluated_on for c in cells))


def transfer_section(cells: Sequence[Cell], metrics: Sequence[str] = TRANSFER_METRICS) -> Section:
    """``transfer.md``: one table per metric, rows (algorithm, trained on), columns target
    layouts, learners as mean ± 95 % CI over runs, in-domain cells in bold;
    ``transfer.csv``: every cell, all metrics (means over episodes)."""
    targets = _targets(cells)
    episodes = sorted({c.episodes for c in cells})
    tables = []
    for metric in metrics:
        shown: list[tuple[Value, ...]] = []
        for (algo, trained_on), by_target in _groups(cells).items():
            n = max(len(v) for v in by_target.values())
            row: list[Value] = [algo, trained_on or "–", str(n)]
            for target in targets:
                group = by_target.get(target, [])
                s = summarize([c.metrics.get(metric, math.nan) for c in group])
                if not s.n:
                    row.append("–")
                    continue
                text = f"{s.mean:.2f}" + (
                    f" ± {s.half_width:.2f}" if math.isfinite(s.half_width) else ""
                )
                row.append(Bold(text) if trained_on == target else text)
            shown.append(tuple(row))
        head = ("algorithm", "trained on", "runs", *targets)
        tables.append(Table(head, tuple(shown), title=METRIC_LABELS.get(metric, metric)))
    explained = (
        f"Each run plays the same {'/'.join(map(str, episodes))} seeded greedy episodes on "
        "every layout; a run's value is its mean over them, a row's the mean ± 95 % "
        "Student-t half width over its runs (seeds). Bold: the layout it was trained on. "
        "Planners (no training) play the same episodes."
    )
    if tables:  # the note closes the last table
        tables[-1] = replace(tables[-1], notes=(explained,))
    keys = list(dict.fromkeys(k for c in cells for k in c.metrics))
    data = Table((*CSV_KEYS, *keys), tuple(tuple(_row(c, keys)) for c in cells))
    return Section("transfer", "Transfer to other layouts", tuple(tables), data)


def _row(cell: Cell, keys: Sequence[str]) -> list[Value]:
    """A cell as a CSV line: :data:`CSV_KEYS`, then the metrics ``keys`` (NaN: empty)."""
    values = [cell.metrics.get(k, math.nan) for k in keys]
    steps: Value = "" if cell.steps is None else cell.steps
    head: list[Value] = [cell.algo, cell.trained_on, cell.evaluated_on, cell.source, cell.episodes]
    return [*head, cell.first_seed, steps] + ["" if not math.isfinite(v) else v for v in values]


def append_transfer_csv(cell: Cell, path: str | Path) -> None:
    """Add one cell to the CSV at ``path`` (made, with its header, if missing or empty), so
    that an interrupted table keeps every cell played so far."""
    path = Path(path)
    keys: list[str] = list(cell.metrics)
    fresh = not path.is_file() or path.stat().st_size == 0
    if not fresh:
        with path.open(newline="") as fh:
            header = next(csv.reader(fh), [])
        keys = header[len(CSV_KEYS) :]
    with path.open("a", newline="") as fh:
        writer = csv.writer(fh)
        if fresh:
            writer.writerow([*CSV_KEYS, *keys])
        writer.writerow(_row(cell, keys))


def read_transfer_csv(path: str | Path) -> list[Cell]:
    """The cells of a CSV written from :func:`transfer_section` or by
    :func:`append_transfer_csv`; AgvmarlError naming the file (and line) if it is not one."""
    path = Path(path)
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or tuple(rows[0][: len(CSV_KEYS)]) != CSV_KEYS:
        raise AgvmarlError(
            f"{path}: not a transfer table (its header must start with {', '.join(CSV_KEYS)})"
        )
    keys = rows[0][len(CSV_KEYS) :]
    cells = []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(rows[0]):  # e.g. the last line cut short by a crash
            raise AgvmarlError(
                f"{path}, line {line}: {len(row)} fields, the header has {len(rows[0])}"
            )
        algo, trained_on, evaluated_on, source, episodes, first_seed, steps = row[: len(CSV_KEYS)]
        try:
            metrics = {
                k: float(v) if v else math.nan
                for k, v in zip(keys, row[len(CSV_KEYS) :], strict=True)
            }
            cell = Cell(
                algo,
                trained_on,
                evaluated_on,
                source,
                int(episodes),
                metrics,
                int(first_seed),
                int(steps) if steps else None,
            )
        except ValueError as exc:
            raise AgvmarlError(f"{path}, line {line}: {exc}") from None
        cells.append(cell)
    return cells
