"""Learning curves (the paper's Fig. 4) and the tables of final performance, from run dirs.

The tables (final, summary, compare; learning from :mod:`agvmarl.experiments.learning`) are
built once as :class:`~agvmarl.experiments.tables.Section` rows by :func:`result_sections`;
``agvmarl plot`` writes them as Markdown and CSV, the report renders the same rows.

Per layout and algorithm, each metric is averaged over seeds at every point of an x axis
(:data:`X_AXES`: training steps, environment steps or wall-clock minutes), with a 95 %
Student-t confidence band over seeds. Runs whose evaluation grids differ are aligned on that
axis: each run is linearly interpolated onto the union of all points, inside its own range
only (never extrapolated), so the number of seeds behind a point can vary near the ends; the
band needs at least two. Planner runs and the throughput bound are horizontal lines.

Each figure ends with one more panel, deliveries against wall-clock minutes (time to
quality), so learners of different families (replay-based Q-learning, on-policy PPO) compare
on what they cost to train.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agvmarl.errors import ConfigError
from agvmarl.experiments.learning import Measure, learning_section, learning_table, paired_table
from agvmarl.experiments.runs import (
    HIGHER_IS_BETTER,
    METRIC_LABELS,
    METRIC_RANGE,
    PAPER_LEARNERS,
    PAPER_METRICS,
    Run,
    algo_order,
    check_unique,
    final_values,
    find_runs,
    group_runs,
    warehouse_config,
)
from agvmarl.experiments.stats import (
    IQM_RESAMPLES,
    IQM_SEED,
    Difference,
    Summary,
    summarize,
    t_ppf,
    welch_difference,
)
from agvmarl.experiments.tables import Bold, Section, Table, Value, write_sections
from agvmarl.rundir import METRIC_COLUMNS

# Okabe–Ito colours (colour-blind safe); the paper's algorithm gets the strongest one and
# keeps its colour whatever else is plotted.
FIXED_COLOURS = dict(zip(PAPER_LEARNERS, ("#D55E00", "#0072B2", "#009E73", "#E69F00"), strict=True))
SPARE_COLOURS = ("#CC79A7", "#56B4E9", "#8C564B", "#000000", "#F0E442", "#7F7F7F")
PLANNER_STYLES = ("--", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (3, 1)))
ALL_METRICS = tuple(c for c in METRIC_COLUMNS if c in METRIC_LABELS)


@dataclass(frozen=True)
class XAxis:
    """One x axis of the curves: a metrics.csv column, its label and a unit scale."""

    column: str
    label: str
    scale: float = 1.0


# The x axes a curve can be drawn against; ``agvmarl plot --x-axis`` reads the names.
X_AXES: dict[str, XAxis] = {
    "env_steps": XAxis("env_steps", "environment steps"),
    "training_step": XAxis("training_step", "training steps"),
    "wall_time": XAxis("wall_time_s", "wall-clock minutes", 1 / 60),
}
DEFAULT_X_AXIS = "env_steps"  # the one axis every learner family counts the same way
TIME_AXIS = "wall_time"
TIME_METRIC = "deliveries"  # what the time-to-quality panel draws


@dataclass
class Curve:
    """Mean over seeds of one metric at each training step, with the CI half width."""

    steps: np.ndarray
    mean: np.ndarray
    half_width: np.ndarray
    n: np.ndarray


def _smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over ``window`` evaluations (NaNs ignored)."""
    if window <= 1 or y.size == 0:
        return y
    finite = np.isfinite(y)
    vals = np.where(finite, y, 0.0)
    csum = np.concatenate([[0.0], np.cumsum(vals)])
    ccount = np.concatenate([[0], np.cumsum(finite)])
    idx = np.arange(1, y.size + 1)
    lo = np.maximum(0, idx - window)
    count = ccount[idx] - ccount[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (csum[idx] - csum[lo]) / count, np.nan)


def aggregate(
    runs: Sequence[Run],
    metric: str,
    confidence: float = 0.95,
    smooth: int = 1,
    x_axis: str = "training_step",
) -> Curve:
    """Align ``runs`` on ``x_axis`` (a name in :data:`X_AXES`) and compute the mean and the
    t-interval half width at each point; ``Curve.steps`` is in the axis's unit."""
    axis = X_AXES[x_axis]
    series = []
    for run in runs:
        if metric not in run.metrics or axis.column not in run.metrics or run.n_evals == 0:
            continue
        x = run.metrics[axis.column] * axis.scale
        y = _smooth(run.metrics[metric], smooth)
        ok = np.isfinite(y) & np.isfinite(x)  # a run written without the axis's column
        if ok.any():
            series.append((x[ok], y[ok]))
    if not series:
        empty = np.zeros(0)
        return Curve(empty, empty, empty, np.zeros(0, dtype=int))
    grid = np.unique(np.concatenate([x for x, _ in series]))
    table = np.full((len(series), grid.size), np.nan)
    for i, (x, y) in enumerate(series):
        inside = (grid >= x[0]) & (grid <= x[-1])
        table[i, inside] = np.interp(grid[inside], x, y)
    n = np.isfinite(table).sum(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(table, axis=0)
        sd = np.nanstd(table, axis=0, ddof=1)
    tq = {k: t_ppf(0.5 + confidence / 2, k - 1) for k in np.unique(n) if k >= 2}
    tvals = np.array([tq.get(k, np.nan) for k in n])
    half = np.where(n >= 2, tvals * sd / np.sqrt(np.maximum(n, 1)), np.nan)
    return Curve(grid, mean, half, n)


@dataclass
class FinalRow:
    """One (layout, algo) line of the final-performance table."""

    layout: str
    algo: str
    n_runs: int
    final_step: float
    stats: dict[str, Summary]


def final_table(
    runs: Sequence[Run],
    metrics: Sequence[str] = ALL_METRICS,
    window: int = 5,
    confidence: float = 0.95,
) -> list[FinalRow]:
    """Summaries over runs of each run's final performance, per layout and algorithm."""
    rows = []
    for layout, by_algo in group_runs(list(runs)).items():
        for algo, group in by_algo.items():
            # Planners are not trained: no final step to show.
            last = [
                float(r.metrics["training_step"][-1])
                for r in group
                if r.n_evals and not r.is_planner
            ]
            stats = {
                m: summarize([final_values(r, m, window) for r in group], confidence)
                for m in metrics
                if any(m in r.metrics for r in group)
            }
            rows.append(
                FinalRow(
                    layout, algo, len(group), float(np.median(last)) if last else math.nan, stats
                )
            )
    return rows


def _fmt(value: float, digits: int = 2) -> str:
    if not math.isfinite(value):
        return "–"
    return f"{value:.{digits}f}" if abs(value) < 10_000 else f"{value:.0f}"


def _run_name(r: Run) -> str:
    return f"{r.layout}/{r.algo}" + (f" seed {r.seed}" if r.seed is not None else "")


def left_out_note(runs: Sequence[Run]) -> str:
    """A line naming the runs the tables leave out: unfinished ones and ones with no
    evaluation rows ("" when there are none)."""
    unfinished = [
        _run_name(r)
        + f" ({r.state}"
        + (f" at step {r.metrics['training_step'][-1]:.0f})" if r.n_evals else ")")
        for r in runs
        if r.unfinished and r.state != "unreadable"
    ]
    damaged = [f"{_run_name(r)} ({r.status['problem']})" for r in runs if r.state == "unreadable"]
    empty = [f"{_run_name(r)} ({r.path / 'metrics.csv'})" for r in runs if _is_empty(r)]
    parts = []
    if unfinished:
        parts.append("Left out, not finished: " + "; ".join(unfinished) + ".")
    if empty:
        parts.append("Left out, no evaluations in metrics.csv: " + "; ".join(empty) + ".")
    if damaged:
        parts.append("Left out, status.json unreadable: " + "; ".join(damaged) + ".")
    return " ".join(parts)


def _is_empty(r: Run) -> bool:
    return not r.unfinished and r.n_evals == 0


def _mean_ci(s: Summary, digits: int) -> str:
    """``mean ± half width`` (no "± …" where there is no interval)."""
    ci = f" ± {_fmt(s.half_width, digits)}" if math.isfinite(s.half_width) else ""
    return _fmt(s.mean, digits) + ci


def final_section(
    rows: Sequence[FinalRow],
    metrics: Sequence[str] = PAPER_METRICS,
    window: int = 5,
    note: str = "",
) -> Section:
    """``final.md``: ``metrics`` as mean ± 95 % CI and IQM, the best mean per layout and
    metric in bold; ``final.csv``: every metric (:data:`ALL_METRICS`) with its sd and n."""
    head = ["layout", "algorithm", "runs", "final step"]
    for m in metrics:
        head += [f"{METRIC_LABELS.get(m, m)} (mean ± 95 % CI)", "IQM"]
    best: dict[tuple[str, str], float] = {}
    for m in metrics:
        for r in rows:
            s = r.stats.get(m)
            if s is None or not math.isfinite(s.mean):
                continue
            key = (r.layout, m)
            if key not in best:
                best[key] = s.mean
            elif HIGHER_IS_BETTER.get(m, True):
                best[key] = max(best[key], s.mean)
            else:
                best[key] = min(best[key], s.mean)
    shown: list[tuple[Value, ...]] = []
    for r in rows:
        cells: list[Value] = [r.layout, r.algo, str(r.n_runs), _fmt(r.final_step, 0)]
        for m in metrics:
            s = r.stats.get(m)
            if s is None:
                cells += ["–", "–"]
                continue
            text = _mean_ci(s, 2)
            cells += [Bold(text) if best.get((r.layout, m)) == s.mean else text, _fmt(s.iqm)]
        shown.append(tuple(cells))
    explained = (
        f"Final performance of a run: mean of its last {window} evaluations (planners: "
        "all). Over runs: mean ± half width of the 95 % Student-t interval, and the "
        "interquartile mean (⌊n/4⌋ cut at each end; final.csv has its 95 % percentile "
        f"bootstrap interval over the runs, {IQM_RESAMPLES} resamples, seed {IQM_SEED})."
        + (f" {note}" if note else "")
    )
    cols = ["layout", "algo", "n_runs", "final_step"]
    for m in ALL_METRICS:
        cols += [f"{m}_mean", f"{m}_ci95", f"{m}_iqm", f"{m}_sd", f"{m}_n"]
        cols += [f"{m}_iqm_low", f"{m}_iqm_high"]
    data: list[tuple[Value, ...]] = []
    for r in rows:
        line: list[Value] = [r.layout, r.algo, r.n_runs, r.final_step]
        for m in ALL_METRICS:
            s = r.stats.get(m)
            line += (
                [s.mean, s.half_width, s.iqm, s.sd, s.n, s.iqm_low, s.iqm_high] if s else [""] * 7
            )
        data.append(tuple(line))
    return Section(
        "final",
        "Final performance",
        (Table(tuple(head), tuple(shown), notes=(explained,)),),
        Table(tuple(cols), tuple(data)),
    )


SUMMARY_METRICS = ("deliveries", "avg_path_length")


def summary_section(
    rows: Sequence[FinalRow],
    bounds: Mapping[str, float] | None = None,
    note: str = "",
    metrics: Sequence[str] = SUMMARY_METRICS,
) -> Section:
    """``summary.md``, the final table at a glance: one line per algorithm, the layouts side
    by side, mean ± 95 % CI of ``metrics`` (and the throughput bound of each layout in
    ``bounds``, if any). No CSV: ``final.csv`` has its numbers."""
    layouts = list(dict.fromkeys(r.layout for r in rows))
    algos = list(dict.fromkeys(r.algo for r in rows))
    by_key = {(r.layout, r.algo): r for r in rows}
    head = ["final (mean ± 95 % CI over runs)"]
    for layout in layouts:
        head += [f"{layout}: runs"] + [METRIC_LABELS.get(m, m) for m in metrics]
    shown: list[tuple[Value, ...]] = []
    for algo in algos:
        cells: list[Value] = [algo]
        for layout in layouts:
            r = by_key.get((layout, algo))
            cells.append(str(r.n_runs) if r else "–")
            for m in metrics:
                s = r.stats.get(m) if r else None
                if s is None or not math.isfinite(s.mean):
                    cells.append("–")
                    continue
                digits = 1 if m == "deliveries" else 2  # shelves: tenths are plenty
                cells.append(_mean_ci(s, digits))
        shown.append(tuple(cells))
    if bounds and "deliveries" in metrics:
        cells = ["throughput bound"]
        for layout in layouts:
            cells.append("")
            for m in metrics:
                value = bounds.get(layout) if m == "deliveries" else None
                cells.append("" if value is None else _fmt(value, 1))
        shown.append(tuple(cells))
    table = Table(tuple(head), tuple(shown), notes=(note,) if note else (), left=1)
    return Section("summary", "At a glance", (table,))


@dataclass
class ComparisonRow:
    """One algorithm against the reference algorithm on one layout, per metric."""

    layout: str
    algo: str
    reference: str
    diffs: dict[str, Difference]


def comparison_table(
    runs: Sequence[Run],
    reference: str = "qmix-local",
    metrics: Sequence[str] = PAPER_METRICS,
    window: int = 5,
    confidence: float = 0.95,
) -> list[ComparisonRow]:
    """Each algorithm's final performance minus the reference's, with Welch's t-interval.

    Per layout that has ``reference`` runs, every other algorithm (planners included) is
    compared on the per-run final values of :func:`final_values`; layouts without the
    reference are left out.
    """
    rows = []
    for layout, by_algo in group_runs(list(runs)).items():
        base = by_algo.get(reference)
        if not base:
            continue
        for algo, group in by_algo.items():
            if algo == reference:
                continue
            diffs = {
                m: welch_difference(
                    [final_values(r, m, window) for r in group],
                    [final_values(r, m, window) for r in base],
                    confidence,
                )
                for m in metrics
                if any(m in r.metrics for r in group) and any(m in r.metrics for r in base)
            }
            rows.append(ComparisonRow(layout, algo, reference, diffs))
    return rows


def _signed(value: float, digits: int = 2) -> str:
    return (
        _fmt(value, digits) if not math.isfinite(value) or value < 0 else "+" + _fmt(value, digits)
    )


def _p_text(p: float) -> str:
    if not math.isfinite(p):
        return "–"
    return "< 0.001" if p < 0.001 else f"{p:.3f}"


def compare_section(
    rows: Sequence[ComparisonRow],
    reference: str = "qmix-local",
    metrics: Sequence[str] = PAPER_METRICS,
    window: int = 5,
    note: str = "",
) -> Section:
    """``compare.md``: difference [95 % CI] and Welch p per metric, bold where the interval
    excludes 0; ``compare.csv``: per metric the difference, CI half width, df, t and p.
    Empty (no files) without rows: no layout has ``reference`` runs."""
    heading = f"Against {reference}"
    if not rows:
        return Section("compare", heading, ())
    head = ["layout", "algorithm", "runs"]
    for m in metrics:
        head += [f"Δ {METRIC_LABELS.get(m, m)} [95 % CI]", "p"]
    shown: list[tuple[Value, ...]] = []
    for r in rows:
        some = next(iter(r.diffs.values()), None)
        cells: list[Value] = [
            r.layout,
            f"{r.algo} − {r.reference}",
            f"{some.n_a} vs {some.n_b}" if some else "–",
        ]
        for m in metrics:
            d = r.diffs.get(m)
            if d is None or not math.isfinite(d.diff):
                cells += ["–", "–"]
                continue
            text = _signed(d.diff)
            if math.isfinite(d.half_width):
                text += f" [{_signed(d.low)}, {_signed(d.high)}]"
            excludes_zero = math.isfinite(d.half_width) and (d.low > 0 or d.high < 0)
            cells += [Bold(text) if excludes_zero else text, _p_text(d.p_value)]
        shown.append(tuple(cells))
    explained = (
        f"Final performance of a run: mean of its last {window} evaluations (planners: all). "
        "Δ: the algorithm's mean over runs minus the reference's, with Welch's 95 % "
        "t-interval (unequal variances) and the two-sided p; bold where the interval "
        "excludes 0. The p values are not corrected for the several comparisons per layout "
        "and metric: with 5 seeds a lone p near 0.05 is weak evidence."
        + (f" {note}" if note else "")
    )
    cols = ["layout", "algo", "reference", "n_algo", "n_reference"]
    for m in metrics:
        cols += [f"{m}_diff", f"{m}_ci95", f"{m}_df", f"{m}_t", f"{m}_p"]
    data: list[tuple[Value, ...]] = []
    for r in rows:
        some = next(iter(r.diffs.values()), None)
        line: list[Value] = [r.layout, r.algo, r.reference]
        line += [some.n_a, some.n_b] if some else ["", ""]
        for m in metrics:
            d = r.diffs.get(m)
            line += [d.diff, d.half_width, d.df, d.t, d.p_value] if d else [""] * 5
        data.append(tuple(line))
    return Section(
        "compare",
        heading,
        (Table(tuple(head), tuple(shown), notes=(explained,)),),
        Table(tuple(cols), tuple(data)),
    )


def result_sections(
    runs: Sequence[Run],
    bounds: Mapping[str, Mapping[str, float]],
    metrics: Sequence[str] = PAPER_METRICS,
    final_window: int = 5,
    confidence: float = 0.95,
    reference: str = "qmix-local",
) -> list[Section]:
    """The tables of a results directory, in the order ``agvmarl plot`` writes them: final,
    summary, compare and learning (the last two empty where there is nothing to compare).

    ``bounds``: per layout, the reference lines of :func:`layout_bounds` (the summary shows
    the throughput bound). Unfinished runs and runs without evaluations are left out, and
    each table's note names them.
    """
    complete = [r for r in runs if not r.unfinished and not _is_empty(r)]
    note = left_out_note(runs)
    rows = final_table(complete, window=final_window, confidence=confidence)
    shelves = {k: b["deliveries"] for k, b in bounds.items() if "deliveries" in b}
    comparisons = comparison_table(complete, reference, metrics, final_window, confidence)
    measure = Measure(window=final_window)
    learning = learning_table(complete, measure, confidence)
    return [
        final_section(rows, metrics, final_window, note),
        summary_section(rows, shelves, note),
        compare_section(comparisons, reference, metrics, final_window, note),
        learning_section(learning, measure, note, paired_table(learning, reference)),
    ]


def colour_map(algos: Iterable[str]) -> dict[str, str]:
    """A fixed colour per learner algorithm; unknown names take spare colours in order."""
    out, spare = {}, iter(SPARE_COLOURS * 4)
    for algo in algos:
        out[algo] = FIXED_COLOURS.get(algo) or next(spare)
    return out


def _bound_for(run: Run) -> dict[str, float]:
    """``{"deliveries": bound}``: the throughput bound of a run's layout and settings."""
    from agvmarl.planners.bound import throughput_bound

    try:
        value = throughput_bound(run.config.get("layout", run.layout), warehouse_config(run.config))
    except Exception as exc:  # a bug there must not cost the figures; say so
        warnings.warn(f"throughput bound unavailable for {run.layout}: {exc}", stacklevel=2)
        return {}
    return {"deliveries": float(value.deliveries)}


def _step_formatter(value: float, _pos: int) -> str:
    for div, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(value) >= div:
            text = f"{value / div:.2f}".rstrip("0").rstrip(".")
            return text + suffix
    return f"{value:.0f}"


STYLE: dict[str, Any] = {
    "font.size": 9,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9,
    "legend.fontsize": 8.5,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.linewidth": 0.8,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.25,
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.6,
    "svg.hashsalt": "agvmarl",
    "savefig.bbox": "tight",
    "savefig.pad_inches": 0.03,
}


def band(curve: Curve, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper edge of a curve's confidence band, within the metric's range.

    With few seeds the t-interval can leave that range (negative deliveries); the band is
    drawn within it, while the tables keep the interval as computed. A NaN half width
    (one run) gives the mean itself.
    """
    half = np.nan_to_num(curve.half_width)
    lower, upper = curve.mean - half, curve.mean + half
    lo_lim, hi_lim = METRIC_RANGE.get(metric, (None, None))
    if lo_lim is not None:
        lower, upper = np.maximum(lower, lo_lim), np.maximum(upper, lo_lim)
    if hi_lim is not None:
        lower, upper = np.minimum(lower, hi_lim), np.minimum(upper, hi_lim)
    return lower, upper


def _draw_panel(
    ax: Any,
    by_algo: Mapping[str, list[Run]],
    metric: str,
    colours: Mapping[str, str],
    bound: Mapping[str, float],
    smooth: int,
    confidence: float,
    label_n: bool = True,
    x_axis: str = DEFAULT_X_AXIS,
) -> dict[str, int]:
    """Draw one metric of one layout against ``x_axis`` (:data:`X_AXES`); returns the number
    of seeds of each learner.

    ``label_n`` puts that number into the legend labels (one layout per figure); a figure
    of several layouts names it in each row's title instead, so the legend stays one
    entry per algorithm.
    """
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    learners = {a: rs for a, rs in by_algo.items() if not rs[0].is_planner}
    planners = {a: rs for a, rs in by_algo.items() if rs[0].is_planner}
    xmax = 0.0
    seeds: dict[str, int] = {}
    limit_vals: list[
        np.ndarray
    ] = []  # what the y-axis must show: means, late bands, reference lines
    for algo, group in learners.items():
        curve = aggregate(group, metric, confidence, smooth, x_axis)
        if curve.steps.size == 0:
            continue
        colour = colours[algo]
        seeds[algo] = int(curve.n.max())
        label = f"{algo} (n={seeds[algo]})" if label_n else algo
        ax.plot(curve.steps, curve.mean, color=colour, label=label, zorder=3)
        lower, upper = band(curve, metric)
        ax.fill_between(curve.steps, lower, upper, color=colour, alpha=0.2, linewidth=0, zorder=2)
        xmax = max(xmax, float(curve.steps[-1]))
        # The bands of the first quarter (learning onset, few seeds: t is large) may leave
        # the axes; the means never do. The paper's path-length panels omit that part.
        late = curve.steps >= 0.25 * curve.steps[-1]
        if metric != "avg_path_length":
            limit_vals.append(curve.mean)
        limit_vals.append(np.concatenate([lower[late], upper[late]]))
    for i, (algo, group) in enumerate(planners.items()):
        vals = [final_values(r, metric) for r in group]
        vals = [v for v in vals if math.isfinite(v)]
        if not vals:
            continue
        level = float(np.mean(vals))
        ax.axhline(
            level,
            color="#444444",
            linestyle=PLANNER_STYLES[i % len(PLANNER_STYLES)],
            linewidth=1.1,
            label=f"{algo.split(':', 1)[1]} (planner)",
            zorder=1,
        )
        limit_vals.append(np.array([level]))
    if metric in bound:
        ax.axhline(
            bound[metric],
            color="black",
            linestyle=":",
            linewidth=1.2,
            label="throughput bound",
            zorder=1,
        )
        limit_vals.append(np.array([bound[metric]]))
    if limit_vals:
        shown = np.concatenate(limit_vals)
        shown = shown[np.isfinite(shown)]
        if shown.size:
            lo, hi = float(shown.min()), float(shown.max())
            pad = 0.06 * (hi - lo or abs(hi) or 1.0)
            lo_lim, hi_lim = METRIC_RANGE.get(metric, (None, None))
            lo, hi = lo - pad, hi + pad
            ax.set_ylim(
                lo if lo_lim is None else max(lo_lim, lo), hi if hi_lim is None else min(hi_lim, hi)
            )
    if xmax > 0:
        ax.set_xlim(0, xmax)
    ax.xaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    ax.xaxis.set_major_formatter(FuncFormatter(_step_formatter))
    ax.set_xlabel(X_AXES[x_axis].label)
    ax.set_ylabel(METRIC_LABELS.get(metric, metric))
    return seeds


def _seeds_text(seeds: Mapping[str, int]) -> str:
    """``"2 seeds"`` when every learner has the same number, else each one's."""
    if not seeds:
        return ""
    if len(set(seeds.values())) == 1:
        n = next(iter(seeds.values()))
        return f"{n} seed{'s' if n != 1 else ''} each"
    return "seeds: " + ", ".join(f"{a} {n}" for a, n in seeds.items())


def _legend(fig: Any, axes: Iterable[Any]) -> None:
    handles, labels = [], []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(
            handles,
            labels,
            loc="lower center",
            bbox_to_anchor=(0.5, 1.0),
            ncol=min(len(labels), 6),
            frameon=False,
        )


def layout_bounds(runs: Sequence[Run]) -> dict[str, dict[str, float]]:
    """Per layout, the reference lines of its figures (``{"deliveries": throughput bound}``,
    or ``{}`` where unavailable), from the settings of its first run."""
    return {
        layout: _bound_for(next(iter(by_algo.values()))[0])
        for layout, by_algo in group_runs(list(runs)).items()
    }


def _panels(metrics: Sequence[str], x_axis: str, time_panel: bool) -> list[tuple[str, str]]:
    """(metric, x axis) of each panel of a row: ``metrics`` against ``x_axis``, then the
    time-to-quality panel."""
    if x_axis not in X_AXES:
        raise ConfigError(f"x axis {x_axis!r}: choose from {', '.join(X_AXES)}")
    panels = [(metric, x_axis) for metric in metrics]
    if time_panel:
        panels.append((TIME_METRIC, TIME_AXIS))
    return panels


def _panel_title(metric: str, x_axis: str) -> str:
    label = METRIC_LABELS.get(metric, metric)
    return f"{label} vs wall-clock time" if x_axis == TIME_AXIS else label


def draw_curves(
    runs: Sequence[Run],
    out_dir: str | Path,
    bounds: Mapping[str, Mapping[str, float]],
    metrics: Sequence[str] = PAPER_METRICS,
    formats: Sequence[str] = ("png", "svg"),
    smooth: int = 1,
    confidence: float = 0.95,
    x_axis: str = DEFAULT_X_AXIS,
    time_panel: bool = True,
) -> list[Path]:
    """``curves_<layout>.<fmt>`` per layout, and ``curves.<fmt>`` (all layouts, one row
    each) where there are several, in ``out_dir``; ``bounds`` from :func:`layout_bounds`.
    Each row draws ``metrics`` against ``x_axis`` (:data:`X_AXES`), then, with
    ``time_panel``, deliveries against wall-clock minutes. Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = _panels(metrics, x_axis, time_panel)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    grouped = group_runs(list(runs))
    colours = colour_map(sorted({r.algo for r in runs if not r.is_planner}, key=algo_order))
    written: list[Path] = []

    def save(fig: Any, stem: str) -> None:
        for fmt in formats:
            path = out_dir / f"{stem}.{fmt}"
            meta = {"Date": None} if fmt == "svg" else {}
            fig.savefig(path, dpi=200, metadata=meta)
            written.append(path)
        plt.close(fig)

    with plt.rc_context(STYLE):  # type: ignore[arg-type]  # stubs want literal rc keys
        for layout, by_algo in grouped.items():
            fig, axes = plt.subplots(
                1,
                len(panels),
                figsize=(3.3 * len(panels), 2.7),
                squeeze=False,
                layout="constrained",
            )
            for ax, (metric, axis) in zip(axes[0], panels, strict=True):
                _draw_panel(
                    ax, by_algo, metric, colours, bounds[layout], smooth, confidence, True, axis
                )
                ax.set_title(f"{layout}: {_panel_title(metric, axis)}")
            _legend(fig, axes[0])
            save(fig, f"curves_{layout}")
        if len(grouped) > 1:
            fig, axes = plt.subplots(
                len(grouped),
                len(panels),
                figsize=(3.3 * len(panels), 2.5 * len(grouped)),
                squeeze=False,
                layout="constrained",
            )
            for row, (layout, by_algo) in enumerate(grouped.items()):
                for col, (metric, axis) in enumerate(panels):
                    ax = axes[row, col]
                    seeds = _draw_panel(
                        ax,
                        by_algo,
                        metric,
                        colours,
                        bounds[layout],
                        smooth,
                        confidence,
                        label_n=False,
                        x_axis=axis,
                    )
                    if col == 0:
                        note = _seeds_text(seeds)
                        ax.set_title(
                            f"({chr(97 + row)}) {layout} layout" + (f" ({note})" if note else ""),
                            loc="left",
                            fontweight="bold",
                        )
                    elif axis == TIME_AXIS:
                        ax.set_title("time to quality", loc="left")
            _legend(fig, axes.ravel())
            save(fig, "curves")
    return written


def plot_results(
    root: str | Path,
    out_dir: str | Path | None = None,
    metrics: Sequence[str] = PAPER_METRICS,
    formats: Sequence[str] = ("png", "svg"),
    smooth: int = 1,
    confidence: float = 0.95,
    final_window: int = 5,
    tables_dir: str | Path | None = None,
    reference: str = "qmix-local",
    x_axis: str = DEFAULT_X_AXIS,
) -> list[Path]:
    """Curves per layout (and all layouts in one figure) plus the final-performance tables.

    Writes ``curves_<layout>.<fmt>`` and ``curves.<fmt>`` to ``out_dir`` (default
    ``ROOT/figures``) and ``final.md``/``final.csv`` to ``tables_dir`` (``ROOT/tables``), with
    ``summary.md`` (the final table at a glance), ``compare.md``/``compare.csv`` (every
    algorithm against ``reference``) where a layout has ``reference`` runs, and
    ``learning.md``/``learning.csv`` (how fast and how steadily each learner run learns,
    :mod:`agvmarl.experiments.learning`) where there are learner runs; see
    :func:`result_sections`. Returns the files written.
    """
    root = Path(root)
    written, _ = draw_and_tabulate(
        find_runs(root),
        out_dir or root / "figures",
        tables_dir or root / "tables",
        metrics,
        formats,
        smooth,
        confidence,
        final_window,
        reference,
        x_axis,
    )
    return written


def draw_and_tabulate(
    runs: Sequence[Run],
    figures_dir: str | Path,
    tables_dir: str | Path,
    metrics: Sequence[str] = PAPER_METRICS,
    formats: Sequence[str] = ("png", "svg"),
    smooth: int = 1,
    confidence: float = 0.95,
    final_window: int = 5,
    reference: str = "qmix-local",
    x_axis: str = DEFAULT_X_AXIS,
) -> tuple[list[Path], list[Section]]:
    """What :func:`plot_results` writes, from runs already read: the files written, and the
    sections the tables were written from (for a page to render, instead of reading the
    files back). AgvmarlError if two runs share a layout, algorithm and seed."""
    check_unique(runs)
    bounds = layout_bounds(runs)
    written = draw_curves(runs, figures_dir, bounds, metrics, formats, smooth, confidence, x_axis)
    sections = result_sections(runs, bounds, metrics, final_window, confidence, reference)
    return written + write_sections(sections, tables_dir), sections
