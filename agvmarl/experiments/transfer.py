"""Zero-shot transfer: trained runs played on layouts they were not trained on.

Every learner run plays the same ``episodes`` greedy episodes (seeds ``seed…``, the run's
warehouse options) on every target layout, its own included, so the in-domain cell and the
transfer cells are measured alike. The agent network is shared by all AGVs and sees only
its 2×9×9 neighbourhood, so it can drive any number of AGVs on any layout. Planners need no
training: they play the same episodes on each target as the reference.

A run's value is the mean over its episodes; an (algorithm, training layout) group is
summarised over its runs (seeds) with the 95 % Student-t interval.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from agvmarl.config import HELD_OUT_SEED
from agvmarl.experiments.runs import (
    METRIC_LABELS,
    Run,
    algo_order,
    find_runs,
    layout_name,
    layout_order,
    read_run,
)
from agvmarl.experiments.sources import Source, from_planner, from_run
from agvmarl.experiments.stats import summarize
from agvmarl.policy import run_episodes
from agvmarl.sim.layout import load_layout

TRANSFER_METRICS = ("deliveries", "avg_path_length")


@dataclass
class Cell:
    """One source on one target layout: means over its episodes."""

    algo: str
    trained_on: str  # "" for planners
    evaluated_on: str
    source: str  # the run directory, or the planner's label
    episodes: int
    metrics: dict[str, float]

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
) -> list[Cell]:
    """Play each run (and each planner) on each layout of ``layouts``; one :class:`Cell`
    per (source, layout). ``steps`` replaces the episode length (default: the run's)."""
    for ref in layouts:
        load_layout(ref)  # a bad layout fails before anything is played
    cells: list[Cell] = []

    def play(source: Source, algo: str, trained_on: str, name: str) -> None:
        config = source.with_steps(steps)
        results = run_episodes(source.policy, source.layout, episodes, seed, config)
        cell = Cell(
            algo, trained_on, layout_name(source.layout_ref), name, episodes, results.mean()
        )
        cells.append(cell)
        if progress is not None:
            progress(cell)

    reference_config = None
    for run in runs:
        run = run if isinstance(run, Run) else read_run(run)
        source = from_run(run.path, device)
        reference_config = reference_config or source.config
        for ref in layouts:
            play(source.on(ref), run.algo, run.layout, str(run.path))
    for name in planners:
        for ref in layouts:
            planner = from_planner(name, ref, reference_config)
            play(planner, f"planner:{name}", "", planner.label)
    return cells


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


def transfer_markdown(cells: Sequence[Cell], metrics: Sequence[str] = TRANSFER_METRICS) -> str:
    """One Markdown table per metric: rows (algorithm, trained on), columns target layouts;
    learners as mean ± 95 % CI over runs, in-domain cells in bold."""
    targets = _targets(cells)
    episodes = sorted({c.episodes for c in cells})
    out: list[str] = []
    for metric in metrics:
        out += [
            f"**{METRIC_LABELS.get(metric, metric)}**",
            "",
            "| algorithm | trained on | runs | " + " | ".join(targets) + " |",
            "|---|---|--:|" + "--:|" * len(targets),
        ]
        for (algo, trained_on), by_target in _groups(cells).items():
            n = max(len(v) for v in by_target.values())
            row = [algo, trained_on or "–", str(n)]
            for target in targets:
                group = by_target.get(target, [])
                s = summarize([c.metrics.get(metric, math.nan) for c in group])
                if not s.n:
                    row.append("–")
                    continue
                text = f"{s.mean:.2f}" + (
                    f" ± {s.half_width:.2f}" if math.isfinite(s.half_width) else ""
                )
                row.append(f"**{text}**" if trained_on == target else text)
            out.append("| " + " | ".join(row) + " |")
        out.append("")
    out.append(
        f"Each run plays the same {'/'.join(map(str, episodes))} seeded greedy episodes on "
        "every layout; a run's value is its mean over them, a row's the mean ± 95 % "
        "Student-t half width over its runs (seeds). Bold: the layout it was trained on. "
        "Planners (no training) play the same episodes."
    )
    return "\n".join(out) + "\n"


def write_transfer_csv(cells: Sequence[Cell], path: str | Path) -> Path:
    """Every (source, target) cell as a CSV row, all metrics (means over episodes)."""
    path = Path(path)
    keys = list(dict.fromkeys(k for c in cells for k in c.metrics))
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["algo", "trained_on", "evaluated_on", "source", "episodes", *keys])
        for c in cells:
            values = [c.metrics.get(k, math.nan) for k in keys]
            writer.writerow(
                [c.algo, c.trained_on, c.evaluated_on, c.source, c.episodes]
                + ["" if not math.isfinite(v) else v for v in values]
            )
    return path
