"""Learning speed and steadiness per run (tables/learning.md|csv), on hand-made runs."""

import csv
import math

import pytest

from agvmarl.errors import AgvmarlError
from agvmarl.experiments import learning, plots
from agvmarl.experiments.runs import find_runs, read_run
from agvmarl.experiments.tables import to_markdown

from .conftest import write_run

STEPS = range(0, 100, 10)
# Final (last 5) = mean(10, 12, 8, 12, 8) = 10, start 0, so 90 % of the gain is 9. Trailing
# 5-means: step 50 -> 6, 60 -> 8, 70 -> 8.8, 80 -> 10: first at or above 9 at step 80.
# Late (steps >= 45): 10, 12, 8, 12, 8 -> deviations 0, ±2 -> var 16/4 = 4, sd 2.
RISING = [0, 2, 4, 6, 8, 10, 12, 8, 12, 8]


def make(tmp_path, name, seed, deliveries, algo="iql", path_length=None, state="finished"):
    rows = []
    for i, step in zip(range(len(deliveries)), STEPS, strict=False):
        row = {"training_step": step, "deliveries": deliveries[i]}
        if path_length is not None:
            row["avg_path_length"] = path_length[i]
        rows.append(row)
    config = {"algo": algo, "layout": "small", "seed": seed}
    if algo.startswith("planner:"):
        config = {"planner": algo.split(":", 1)[1], "layout": "small", "seed": seed}
    return write_run(tmp_path / f"runs/small/{name}/seed{seed}", config, rows, state)


def test_speed_and_steadiness_by_hand(tmp_path):
    run = read_run(make(tmp_path, "iql", 0, RISING))
    got = learning.run_learning(run)
    assert got.final == pytest.approx(10.0)
    assert got.steps_to_fraction == 80.0
    assert got.late_sd == pytest.approx(2.0) and got.late_evals == 5
    # Half the gain (5) is first covered by the trailing mean at step 50 (mean 6; 40 gives 4).
    assert learning.run_learning(run, learning.Measure(fraction=0.5)).steps_to_fraction == 50.0
    # A window of 1 sets both the final (the last value, 8) and the trailing mean (the raw
    # value): 90 % of the gain is 7.2, first passed at step 40 (8).
    one = learning.run_learning(run, learning.Measure(window=1))
    assert one.final == 8.0 and one.steps_to_fraction == 40.0


def test_a_falling_metric_and_a_missing_first_value(tmp_path):
    # Path length undefined at step 0 (nothing delivered yet), then 30 -> 12. Window 2: final
    # 12, start 30 (first finite), threshold 30 - 0.9 * 18 = 13.8; trailing 2-means 27.5,
    # 22.5, 17.5, 13.5 -> reached at step 50.
    falling = [math.nan, 30, 25, 20, 15, 12, 12, 12, 12, 12]
    run = read_run(make(tmp_path, "iql", 0, RISING, path_length=falling))
    got = learning.run_learning(run, learning.Measure("avg_path_length", window=2))
    assert got.final == pytest.approx(12.0) and got.steps_to_fraction == 50.0
    assert got.late_sd == 0.0
    nothing = learning.run_learning(
        run, learning.Measure("episode_reward")
    )  # column empty in this run
    assert math.isnan(nothing.steps_to_fraction) and nothing.late_evals == 0


def test_a_run_that_does_not_improve_has_no_speed(tmp_path):
    flat = read_run(make(tmp_path, "iql", 0, [1] * 10))
    assert math.isnan(learning.run_learning(flat).steps_to_fraction)
    # Deliveries falling from 20 to 1: a decline is no gain, however fast it happens.
    worse = read_run(make(tmp_path, "iql", 1, [20, 5, 3, 2, 2, 1, 1, 1, 1, 1]))
    assert math.isnan(learning.run_learning(worse).steps_to_fraction)
    # Path length rising is getting worse too.
    rising_path = read_run(make(tmp_path, "iql", 2, RISING, path_length=[10 + v for v in RISING]))
    measure = learning.Measure("avg_path_length")
    assert math.isnan(learning.run_learning(rising_path, measure).steps_to_fraction)


def test_the_table_summarises_seeds_and_leaves_out_planners(tmp_path):
    make(tmp_path, "iql", 0, RISING)
    # 10x the first run: reached at step 80 too, late sd 20.
    make(tmp_path, "iql", 1, [10 * v for v in RISING])
    make(tmp_path, "planner-whca", 0, [50] * 10, algo="planner:whca")
    rows = learning.learning_table(find_runs(tmp_path))
    (row,) = rows
    assert (row.layout, row.algo) == ("small", "iql")
    assert [p.run.seed for p in row.runs] == [0, 1]
    assert row.speed.mean == 80.0 and row.speed.half_width == 0.0
    # late sd 2 and 20: mean 11, sd 12.728, half width t(0.975, 1) 12.706 * 12.728 / sqrt 2.
    assert row.steadiness.mean == pytest.approx(11.0)
    assert row.steadiness.half_width == pytest.approx(12.7062 * 12.7279 / math.sqrt(2), rel=1e-4)
    md = to_markdown(learning.learning_section(rows).tables)
    assert (
        "| small | iql | 0, 1 | 80 ± 0 | 80, 80 | 11.00 ± 114.36 | 2.00, 20.00 | 10.0, 100.0 |"
        in md
    )


def test_plot_writes_the_learning_table_only_with_learner_runs(tmp_path):
    make(tmp_path, "planner-whca", 0, [50] * 10, algo="planner:whca")
    tables = tmp_path / "tables"
    tables.mkdir()
    (tables / "learning.md").write_text("stale")
    plots.plot_results(tmp_path, formats=("png",))
    assert not (tables / "learning.md").exists()  # planners only: nothing learnt
    make(tmp_path, "iql", 0, RISING)
    make(tmp_path, "iql", 1, RISING[:4], state="interrupted")
    plots.plot_results(tmp_path, formats=("png",))
    md = (tables / "learning.md").read_text()
    assert "| small | iql | 0 | 80 | 80 | 2.00 | 2.00 | 10.0 |" in md
    assert "Left out, not finished: small/iql seed 1" in md
    with (tables / "learning.csv").open() as fh:
        (line,) = list(csv.DictReader(fh))
    assert line["seed"] == "0" and float(line["steps_to_fraction"]) == 80.0
    assert float(line["late_sd"]) == pytest.approx(2.0) and line["metric"] == "deliveries"


# Covers 90 % of its gain (0 -> 10) at step 50, when the trailing 5-mean first reaches 10
# (steps 10-40 give 5, 6.67, 7.5, 8); late sd 0.
FAST = [0, 10, 10, 10, 10, 10, 10, 10, 10, 10]


def test_runs_paired_by_seed_against_the_reference(tmp_path):
    make(tmp_path, "qmix-local", 0, FAST, algo="qmix-local")
    make(tmp_path, "qmix-local", 1, RISING, algo="qmix-local")
    make(tmp_path, "iql", 0, RISING)  # seed 0: the reference is faster (50 < 80), steadier (0 < 2)
    make(tmp_path, "iql", 1, RISING)  # seed 1: the same curve, a tie both ways
    make(tmp_path, "iql", 2, FAST)  # no reference run of seed 2: unpaired
    make(tmp_path, "vdn", 0, [5] * 10, algo="vdn")  # never gains: slower; late sd 0 ties
    rows = learning.learning_table(find_runs(tmp_path))
    paired = {r.algo: r for r in learning.paired_table(rows, "qmix-local")}
    assert set(paired) == {"iql", "vdn"}
    iql, vdn = paired["iql"], paired["vdn"]
    assert (iql.faster.pairs, iql.faster.reference_better, iql.faster.other_better) == (2, 1, 0)
    assert (iql.steadier.reference_better, iql.steadier.other_better) == (1, 0)
    assert iql.faster.p_value == 1.0  # one untied pair: p = 2 * 1/2
    assert (vdn.faster.pairs, vdn.faster.reference_better, vdn.faster.other_better) == (1, 1, 0)
    assert (vdn.steadier.reference_better, vdn.steadier.other_better) == (0, 0)
    assert math.isnan(vdn.steadier.p_value)
    assert learning.paired_table(rows, "qmix") == []  # no runs of the reference
    md = to_markdown(learning.learning_section(rows, paired=learning.paired_table(rows)).tables)
    assert "| small | iql | 2 | 1 : 0 | 1 | 1 : 0 | 1 |" in md
    assert "| small | vdn | 1 | 1 : 0 | 1 | 0 : 0 | – |" in md


def test_plot_writes_the_paired_counts_against_its_reference(tmp_path):
    for seed in range(3):
        make(tmp_path, "qmix-local", seed, FAST, algo="qmix-local")
        make(tmp_path, "iql", seed, RISING)
    plots.plot_results(tmp_path, formats=("png",), reference="qmix-local")
    md = (tmp_path / "tables" / "learning.md").read_text()
    # 3 : 0 untied pairs: p = 2 / 2**3.
    assert "| small | iql | 3 | 3 : 0 | 0.25 | 3 : 0 | 0.25 |" in md
    plots.plot_results(tmp_path, formats=("png",), reference="iql")
    md = (tmp_path / "tables" / "learning.md").read_text()
    assert "| layout | iql against |" in md and "| small | qmix-local | 3 | 0 : 3 |" in md


def test_pairs_without_a_late_sd_drop_out_and_runs_without_a_gain_tie(tmp_path):
    make(tmp_path, "qmix-local", 0, FAST, algo="qmix-local")
    make(tmp_path, "iql", 0, RISING)  # the reference faster and steadier
    # Two evaluations (steps 0, 10): one late evaluation, no late sd; both reach 90 % of
    # their gain (0 -> 5) at step 10: a speed tie.
    make(tmp_path, "qmix-local", 3, [0, 10], algo="qmix-local")
    make(tmp_path, "iql", 3, [0, 10])
    make(tmp_path, "qmix-local", 4, [5] * 10, algo="qmix-local")  # no gain either side: a tie
    make(tmp_path, "iql", 4, [5] * 10)
    rows = learning.learning_table(find_runs(tmp_path))
    (iql,) = learning.paired_table(rows)
    assert (iql.faster.pairs, iql.faster.reference_better, iql.faster.other_better) == (3, 1, 0)
    assert (iql.steadier.pairs, iql.steadier.reference_better) == (2, 1)
    assert iql.steadier.other_better == 0
    md = to_markdown(learning.learning_section(rows, paired=[iql]).tables)
    assert "| small | iql | 3 | 1 : 0 | 1 | 1 : 0 (of 2) | 1 |" in md


def test_two_runs_of_one_seed_are_not_two_pairs(tmp_path):
    make(tmp_path, "qmix-local", 0, FAST, algo="qmix-local")
    first = make(tmp_path, "iql", 0, RISING)
    again = write_run(
        tmp_path / "other/runs/small/iql/seed0",
        {"algo": "iql", "layout": "small", "seed": 0},
        [{"training_step": s, "deliveries": d} for s, d in zip(STEPS, RISING, strict=True)],
    )
    runs = [read_run(p) for p in (tmp_path / "runs/small/qmix-local/seed0", first, again)]
    with pytest.raises(AgvmarlError, match="two runs of small/iql seed 0"):
        learning.paired_table(learning.learning_table(runs))
