"""How fast and how steadily each learner run learns: the other half of the paper's Fig. 4.

The paper claims its algorithm "learns faster and more consistently" than IQL. The final
table answers "how good in the end"; this table answers the rest, per run, on one metric
(default: shelves delivered):

- **speed**: the first training step at which the trailing mean of ``window`` evaluations
  has covered ``fraction`` of the run's gain, from its first finite evaluation to its final
  performance (:func:`~agvmarl.experiments.runs.final_values`). Measuring the gain rather
  than a fraction of the final value works for metrics that improve by falling (path
  length) or start negative (reward) as well as for deliveries, which start near 0. A run
  whose final value is no better than its first has no gain: NaN, shown as "–";
- **steadiness**: the standard deviation of the metric over the evaluations from
  ``late_from`` of the run's last training step on (its second half by default). Noise
  between evaluations and any late drift both count;
- the final values per seed, for "in every seed" statements.

Over the seeds of one (layout, algorithm), speed and steadiness get a mean with a 95 %
Student-t interval. Planners are not trained and are left out.

Against a reference algorithm (``qmix-local`` by default, as in ``compare.md``), runs are
also paired by seed (a learner run of seed K evaluates on the same episodes whatever its
algorithm): in how many pairs is the reference faster, and steadier, with an exact sign test
over the untied pairs. A run without a speed (no gain) is slower than one with; two such
runs tie. "Faster" compares each run's steps to its *own* gain: a run that learns little,
early, counts as fast; the final table says how much each learnt.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agvmarl.experiments.runs import (
    HIGHER_IS_BETTER,
    METRIC_LABELS,
    Run,
    check_unique,
    final_values,
    group_runs,
)
from agvmarl.experiments.stats import Summary, sign_test_p, summarize
from agvmarl.experiments.tables import Section, Table, Value


@dataclass(frozen=True)
class Measure:
    """How speed and steadiness are measured (see the module docstring).

    Attributes:
        metric: the metrics.csv column.
        fraction: share of the run's gain that counts as learnt.
        window: evaluations in the trailing mean and in the final value.
        late_from: share of the run's last training step from which evaluations are late.
    """

    metric: str = "deliveries"
    fraction: float = 0.9
    window: int = 5
    late_from: float = 0.5


@dataclass(frozen=True)
class RunLearning:
    """Speed and steadiness of one run on one metric.

    Attributes:
        run: the run.
        final: its final performance (mean of its last ``window`` evaluations).
        steps_to_fraction: first training step where the trailing mean has covered
            ``fraction`` of the gain; NaN when the metric has no finite value.
        late_sd: sd (ddof 1) of the late evaluations; NaN with fewer than two.
        late_evals: how many evaluations count as late.
    """

    run: Run
    final: float
    steps_to_fraction: float
    late_sd: float
    late_evals: int


def run_learning(run: Run, measure: Measure = Measure()) -> RunLearning:
    """Speed and steadiness of ``run`` as ``measure`` defines them."""
    metric, fraction, window = measure.metric, measure.fraction, measure.window
    steps = run.metrics.get("training_step", np.empty(0))
    y = run.metrics.get(metric, np.full(steps.shape, math.nan))
    final = final_values(run, metric, window)
    finite = np.isfinite(y)
    if not finite.any() or not math.isfinite(final):
        return RunLearning(run, final, math.nan, math.nan, 0)
    start = float(y[finite][0])
    threshold = start + fraction * (final - start)
    direction = 1.0 if HIGHER_IS_BETTER.get(metric, True) else -1.0
    reached = math.nan
    # A run that did not improve has no gain to cover: "not reached", never "fastest".
    improved = direction * (final - start) > 0
    for i in range(y.size if improved else 0):
        tail = y[max(0, i - window + 1) : i + 1]
        tail = tail[np.isfinite(tail)]
        if tail.size and direction * (float(tail.mean()) - threshold) >= 0.0:
            reached = float(steps[i])
            break
    late = y[(steps >= measure.late_from * steps[-1]) & finite]
    late_sd = float(late.std(ddof=1)) if late.size > 1 else math.nan
    return RunLearning(run, final, reached, late_sd, int(late.size))


@dataclass
class LearningRow:
    """One (layout, algorithm) line: its runs sorted by seed, and summaries over them."""

    layout: str
    algo: str
    runs: list[RunLearning]
    speed: Summary
    steadiness: Summary


def learning_table(
    runs: Sequence[Run], measure: Measure = Measure(), confidence: float = 0.95
) -> list[LearningRow]:
    """Per layout and learner algorithm: each run's :func:`run_learning` and their summary."""
    rows = []
    for layout, by_algo in group_runs(list(runs)).items():
        for algo, group in by_algo.items():
            if group[0].is_planner:
                continue
            ordered = sorted(group, key=lambda r: (r.seed is None, r.seed or 0, str(r.path)))
            per_run = [run_learning(r, measure) for r in ordered]
            rows.append(
                LearningRow(
                    layout,
                    algo,
                    per_run,
                    summarize([p.steps_to_fraction for p in per_run], confidence),
                    summarize([p.late_sd for p in per_run], confidence),
                )
            )
    return rows


@dataclass(frozen=True)
class PairCount:
    """Seed pairs (reference run, other run) of one layout, counted one way.

    Attributes:
        pairs: seeds both algorithms have a finished run of (for steadiness, less those
            where either run has no late sd).
        reference_better: pairs where the reference is better (faster, or steadier).
        other_better: pairs where the other algorithm is.
        p_value: exact two-sided sign test over the untied pairs (NaN if all tie).
    """

    pairs: int
    reference_better: int
    other_better: int
    p_value: float


@dataclass
class PairedRow:
    """One algorithm against the reference on one layout, its runs paired by seed."""

    layout: str
    algo: str
    reference: str
    faster: PairCount
    steadier: PairCount


def _count(pairs: list[tuple[float, float]]) -> PairCount:
    """``(reference, other)`` values where lower is better; NaN loses to any number."""
    ref_better = other_better = 0
    for ref, other in pairs:
        ref_key = math.inf if math.isnan(ref) else ref
        other_key = math.inf if math.isnan(other) else other
        ref_better += ref_key < other_key
        other_better += other_key < ref_key
    return PairCount(len(pairs), ref_better, other_better, sign_test_p(ref_better, other_better))


def paired_table(rows: Sequence[LearningRow], reference: str = "qmix-local") -> list[PairedRow]:
    """Per layout with ``reference`` runs: every other learner against it, paired by seed.

    Faster: fewer steps to the fraction of the gain. Steadier: a lower late sd (pairs where
    either run has none are left out). Runs without a seed, and seeds only one of the two
    algorithms has, are left out; two runs of one seed are an AgvmarlError (they are not
    independent pairs).
    """
    check_unique([p.run for row in rows for p in row.runs])
    out = []
    by_layout: dict[str, dict[str, LearningRow]] = {}
    for row in rows:
        by_layout.setdefault(row.layout, {})[row.algo] = row
    for layout, by_algo in by_layout.items():
        base = by_algo.get(reference)
        if base is None:
            continue
        ref_runs = {p.run.seed: p for p in base.runs if p.run.seed is not None}
        for algo, row in by_algo.items():
            if algo == reference:
                continue
            matched = [(ref_runs[p.run.seed], p) for p in row.runs if p.run.seed in ref_runs]
            if not matched:
                continue
            faster = _count([(a.steps_to_fraction, b.steps_to_fraction) for a, b in matched])
            # A late sd of NaN (fewer than two late evaluations) says nothing: left out.
            steady = [(a.late_sd, b.late_sd) for a, b in matched]
            steadier = _count([(a, b) for a, b in steady if not (math.isnan(a) or math.isnan(b))])
            out.append(PairedRow(layout, algo, reference, faster, steadier))
    return out


def _num(value: float, digits: int) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else "–"


def _mean_ci(s: Summary, digits: int) -> str:
    if not math.isfinite(s.mean):
        return "–"
    return _num(s.mean, digits) + (
        f" ± {_num(s.half_width, digits)}" if math.isfinite(s.half_width) else ""
    )


def learning_section(
    rows: Sequence[LearningRow],
    measure: Measure = Measure(),
    note: str = "",
    paired: Sequence[PairedRow] = (),
) -> Section:
    """``learning.md``: speed and steadiness (mean ± 95 % CI, then per seed) and the finals,
    then, if given, the seed-paired counts of :func:`paired_table`; ``learning.csv``: one
    line per run. Empty (no files) without rows: no learner runs."""
    heading = "Learning speed and steadiness"
    if not rows:
        return Section("learning", heading, ())
    pct = f"{100 * measure.fraction:g} %"
    late_pct = f"{100 * measure.late_from:g} %"
    window = measure.window
    head = (
        "layout",
        "algorithm",
        "seeds",
        f"steps to {pct} (mean ± 95 % CI)",
        "per seed",
        "late sd (mean ± 95 % CI)",
        "per seed",
        "final, per seed",
    )
    shown: list[tuple[Value, ...]] = []
    for r in rows:
        shown.append(
            (
                r.layout,
                r.algo,
                ", ".join("?" if p.run.seed is None else str(p.run.seed) for p in r.runs),
                _mean_ci(r.speed, 0),
                ", ".join(_num(p.steps_to_fraction, 0) for p in r.runs),
                _mean_ci(r.steadiness, 2),
                ", ".join(_num(p.late_sd, 2) for p in r.runs),
                ", ".join(_num(p.final, 1) for p in r.runs),
            )
        )
    label = METRIC_LABELS.get(measure.metric, measure.metric)
    explained = (
        f"On {label}. Steps to {pct}: the first training step at which the mean of the last "
        f"{window} evaluations has covered {pct} of the run's gain, from its first evaluation "
        f"to its final performance (mean of its last {window} evaluations). Late sd: the "
        f"standard deviation of the evaluations from {late_pct} of the run's training on. "
        "A run that ends no better than it started has no gain to cover (–). "
        "Mean ± half width of the 95 % Student-t interval over seeds; the per-seed values "
        "are in the order of the seeds column." + (f" {note}" if note else "")
    )
    tables = [Table(head, tuple(shown), notes=(explained,), left=3)]
    if paired:
        tables.append(_paired_table(paired, measure))
    cols = (
        "layout",
        "algo",
        "seed",
        "metric",
        "final",
        "fraction",
        "steps_to_fraction",
        "late_from",
        "late_sd",
        "late_evals",
    )
    data = tuple(
        (
            r.layout,
            r.algo,
            "" if p.run.seed is None else p.run.seed,
            measure.metric,
            p.final,
            measure.fraction,
            p.steps_to_fraction,
            measure.late_from,
            p.late_sd,
            p.late_evals,
        )
        for r in rows
        for p in r.runs
    )
    return Section("learning", heading, tuple(tables), Table(cols, data))


def _paired_table(paired: Sequence[PairedRow], measure: Measure) -> Table:
    """The seed-paired counts of :func:`paired_table` (all against one reference)."""

    def p_text(c: PairCount) -> str:
        return f"{c.p_value:.3g}" if math.isfinite(c.p_value) else "–"

    pct = f"{100 * measure.fraction:g} %"
    reference = paired[0].reference
    head = (
        "layout",
        f"{reference} against",
        "seed pairs",
        "faster (ref : other)",
        "sign p",
        "steadier (ref : other)",
        "sign p",
    )
    shown: list[tuple[Value, ...]] = []
    for r in paired:
        fast, steady = r.faster, r.steadier
        steady_text = f"{steady.reference_better} : {steady.other_better}"
        if steady.pairs != fast.pairs:
            steady_text += f" (of {steady.pairs})"
        shown.append(
            (
                r.layout,
                r.algo,
                str(fast.pairs),
                f"{fast.reference_better} : {fast.other_better}",
                p_text(fast),
                steady_text,
                p_text(steady),
            )
        )
    explained = (
        f"Runs paired by seed: in how many pairs {reference} is faster (fewer steps to {pct} "
        "of its own gain; a run that ends no better than it started, – above, is the slower, "
        "and two such runs tie) or steadier (lower late sd; pairs where a run has none are "
        "left out) than the other algorithm, and the other way round; ties count for "
        "neither. Sign p: exact two-sided sign test over the untied pairs, not corrected for "
        "multiple comparisons; with n untied pairs it is at least 2/2ⁿ (0.0625 for 5)."
    )
    return Table(head, tuple(shown), notes=(explained,))
