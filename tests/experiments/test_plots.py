import csv
import sys
import types

import numpy as np
import pytest
from PIL import Image

from agvmarl.experiments import plots
from agvmarl.experiments.runs import find_runs, group_runs, read_run
from agvmarl.experiments.tables import to_markdown

from .conftest import write_run


def test_curves_and_tables_from_run_dirs(results_dir, tmp_path):
    written = plots.plot_results(results_dir, out_dir=tmp_path / "fig", tables_dir=tmp_path / "tab")
    names = sorted(p.name for p in written)
    assert names == sorted(
        [
            "curves_small.png",
            "curves_small.svg",
            "curves_large.png",
            "curves_large.svg",
            "curves.png",
            "curves.svg",
            "final.md",
            "final.csv",
            "compare.md",
            "compare.csv",
            "learning.md",
            "learning.csv",
            "summary.md",
        ]
    )
    with Image.open(tmp_path / "fig" / "curves.png") as im:
        assert im.size[0] > 1500 and im.size[1] > 700  # 200 dpi, 3 panels × 2 layouts
    svg = (tmp_path / "fig" / "curves_small.svg").read_text()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    md = (tmp_path / "tab" / "final.md").read_text()
    assert "| small | qmix-local | 3 | 500 |" in md
    assert "planner:pibt" in md and "±" in md and "IQM" in md
    with (tmp_path / "tab" / "final.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 8
    row = next(r for r in rows if r["layout"] == "large" and r["algo"] == "iql")
    runs = group_runs(find_runs(results_dir))["large"]["iql"]
    finals = [r.metrics["deliveries"][-5:].mean() for r in runs]
    assert float(row["deliveries_mean"]) == pytest.approx(np.mean(finals))
    half = 4.302653 * np.std(finals, ddof=1) / np.sqrt(3)  # t_{0.975,2}
    assert float(row["deliveries_ci95"]) == pytest.approx(half, rel=1e-5)
    assert row["deliveries_n"] == "3"


def test_runs_on_different_eval_grids_align_on_training_step(tmp_path):
    a = write_run(
        tmp_path / "a",
        {"algo": "iql", "layout": "small", "seed": 0},
        [{"training_step": s, "episode_reward": s / 10} for s in (0, 10, 20, 30)],
    )
    b = write_run(
        tmp_path / "b",
        {"algo": "iql", "layout": "small", "seed": 1},
        [{"training_step": s, "episode_reward": 1 + s / 10} for s in (0, 15, 30, 45)],
    )
    curve = plots.aggregate([read_run(a), read_run(b)], "episode_reward")
    assert curve.steps.tolist() == [0, 10, 15, 20, 30, 45]
    assert curve.n.tolist() == [2, 2, 2, 2, 2, 1]  # b alone beyond a's last step
    # At step 15, a is interpolated (1.5) and b measured (2.5).
    assert curve.mean[2] == pytest.approx(2.0)
    assert curve.half_width[2] == pytest.approx(
        12.7062 * np.std([1.5, 2.5], ddof=1) / np.sqrt(2), rel=1e-4
    )
    assert curve.mean[-1] == pytest.approx(5.5) and np.isnan(curve.half_width[-1])


def test_curves_align_on_environment_steps_or_wall_clock_minutes(tmp_path):
    rows = [
        {"training_step": t, "env_steps": 4 * t, "wall_time_s": 30.0 * t, "deliveries": float(t)}
        for t in (0, 1, 2)
    ]
    run = read_run(write_run(tmp_path / "a", {"algo": "iql", "layout": "small"}, rows))
    assert plots.aggregate([run], "deliveries", x_axis="env_steps").steps.tolist() == [0, 4, 8]
    minutes = plots.aggregate([run], "deliveries", x_axis="wall_time")
    assert minutes.steps.tolist() == [0.0, 0.5, 1.0] and minutes.mean.tolist() == [0, 1, 2]
    # A run written without an axis's column has no curve on it, rather than a wrong one.
    bare = [{"training_step": t, "deliveries": float(t)} for t in (0, 1)]
    old = read_run(write_run(tmp_path / "b", {"algo": "iql", "layout": "small"}, bare))
    assert plots.aggregate([old], "deliveries", x_axis="wall_time").steps.size == 0
    with pytest.raises(plots.ConfigError, match="x axis 'epochs': choose from env_steps"):
        plots.draw_curves([run], tmp_path / "fig", {"small": {}}, x_axis="epochs")


def test_every_curve_row_ends_with_deliveries_against_wall_clock_minutes(tmp_path):
    rows = [
        {"training_step": t, "env_steps": 4 * t, "wall_time_s": 60.0 * t, "deliveries": float(t)}
        for t in range(5)
    ]
    write_run(tmp_path / "runs/small/iql/seed0", {"algo": "iql", "layout": "small"}, rows)
    plots.plot_results(tmp_path, formats=("svg",))
    svg = (tmp_path / "figures/curves_small.svg").read_text()
    assert "wall-clock minutes" in svg and "environment steps" in svg
    assert plots._panels(("deliveries",), "env_steps", True) == [
        ("deliveries", "env_steps"),
        ("deliveries", "wall_time"),
    ]


def test_smoothing_is_a_trailing_mean():
    y = np.array([1.0, 3.0, np.nan, 5.0])
    assert plots._smooth(y, 2).tolist() == [1.0, 2.0, 3.0, 5.0]


def test_reference_lines_for_planners_and_the_bound(results_dir, monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fake = types.ModuleType("agvmarl.planners.bound")
    # A BoundResult's one field the figures use: deliveries per episode.
    fake.throughput_bound = lambda layout, config: types.SimpleNamespace(deliveries=77.0)
    monkeypatch.setitem(sys.modules, "agvmarl.planners", types.ModuleType("agvmarl.planners"))
    monkeypatch.setitem(sys.modules, "agvmarl.planners.bound", fake)
    by_algo = group_runs(find_runs(results_dir))["small"]
    bound = plots._bound_for(by_algo["iql"][0])
    assert bound == {"deliveries": 77.0}
    fig, ax = plt.subplots()
    plots._draw_panel(
        ax,
        by_algo,
        "deliveries",
        plots.colour_map(["qmix-local", "vdn", "iql"]),
        bound,
        smooth=1,
        confidence=0.95,
    )
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels == [
        "qmix-local (n=3)",
        "vdn (n=3)",
        "iql (n=3)",
        "pibt (planner)",
        "throughput bound",
    ]
    assert ax.get_lines()[-1].get_ydata()[0] == 77.0
    plt.close(fig)


def test_bands_stay_within_the_metric_range():
    curve = plots.Curve(
        np.array([0.0, 10.0]), np.array([2.0, 0.5]), np.array([5.0, np.nan]), np.array([2, 1])
    )
    lower, upper = plots.band(curve, "deliveries")  # never negative
    np.testing.assert_array_equal(lower, [0.0, 0.5])
    np.testing.assert_array_equal(upper, [7.0, 0.5])  # one run: no band
    lower, upper = plots.band(curve, "idle_fraction")  # a fraction
    np.testing.assert_array_equal(upper, [1.0, 0.5])
    lower, _ = plots.band(curve, "episode_reward")  # unbounded
    np.testing.assert_array_equal(lower, [-3.0, 0.5])


def test_comparison_with_the_reference_uses_welch_on_final_values(results_dir, tmp_path):
    plots.plot_results(
        results_dir, out_dir=tmp_path / "fig", tables_dir=tmp_path / "tab", formats=("png",)
    )
    with (tmp_path / "tab" / "compare.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    # Per layout every algorithm but the reference: vdn, iql and the planner.
    assert sorted((r["layout"], r["algo"]) for r in rows) == sorted(
        (layout, algo) for layout in ("small", "large") for algo in ("vdn", "iql", "planner:pibt")
    )
    assert {r["reference"] for r in rows} == {"qmix-local"}
    by_algo = group_runs(find_runs(results_dir))["large"]
    a = [r.metrics["deliveries"][-5:].mean() for r in by_algo["iql"]]
    b = [r.metrics["deliveries"][-5:].mean() for r in by_algo["qmix-local"]]
    va, vb = np.var(a, ddof=1) / 3, np.var(b, ddof=1) / 3
    df = (va + vb) ** 2 / (va**2 / 2 + vb**2 / 2)
    row = next(r for r in rows if r["layout"] == "large" and r["algo"] == "iql")
    assert float(row["deliveries_diff"]) == pytest.approx(np.mean(a) - np.mean(b))
    assert float(row["deliveries_df"]) == pytest.approx(df)
    half = plots.t_ppf(0.975, df) * np.sqrt(va + vb)
    assert float(row["deliveries_ci95"]) == pytest.approx(half)
    assert (row["n_algo"], row["n_reference"]) == ("3", "3")
    md = (tmp_path / "tab" / "compare.md").read_text()
    assert "| large | iql − qmix-local | 3 vs 3 |" in md
    diff = np.mean(a) - np.mean(b)
    cell = f"{diff:+.2f} [{diff - half:+.2f}, {diff + half:+.2f}]"
    excludes_zero = diff - half > 0 or diff + half < 0
    assert (f"**{cell}**" if excludes_zero else f" {cell} |") in md


def test_no_comparison_without_the_reference(results_dir, tmp_path):
    tables = tmp_path / "tab"
    tables.mkdir()
    (tables / "compare.md").write_text("stale")
    written = plots.plot_results(
        results_dir, out_dir=tmp_path / "fig", tables_dir=tables, formats=("png",), reference="x"
    )
    assert not any(p.name.startswith("compare") for p in written)
    assert not (tables / "compare.md").exists()


def test_unfinished_runs_are_drawn_but_left_out_of_the_tables(tmp_path):
    def rows(level, steps):
        return [{"training_step": s, "deliveries": level} for s in steps]

    for seed, level in enumerate((30.0, 32.0, 34.0)):
        write_run(
            tmp_path / f"runs/small/iql/seed{seed}",
            {"algo": "iql", "layout": "small", "seed": seed},
            rows(level, range(0, 100, 10)),
        )
    write_run(
        tmp_path / "runs/small/iql/seed3",
        {"algo": "iql", "layout": "small", "seed": 3},
        rows(2.0, (0, 10, 20)),  # stopped early: its last evaluations are no final level
        state="interrupted",
    )
    plots.plot_results(tmp_path, formats=("png",))
    with (tmp_path / "tables/final.csv").open() as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["n_runs"] == "3" and float(row["deliveries_mean"]) == pytest.approx(32.0)
    md = (tmp_path / "tables/final.md").read_text()
    assert "Left out, not finished: small/iql seed 3 (interrupted at step 20)." in md
    # The curve still shows it where it got to: 4 seeds at step 10, 3 after step 20.
    curve = plots.aggregate(group_runs(find_runs(tmp_path))["small"]["iql"], "deliveries")
    assert curve.n[1] == 4 and curve.n[-1] == 3


def test_y_axis_follows_the_means_not_the_early_bands(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = []
    for seed, early in enumerate((0.0, 900.0)):  # two seeds far apart while learning starts
        steps = range(0, 200, 10)
        rows = [{"training_step": s, "deliveries": early if s < 30 else 100.0} for s in steps]
        path = write_run(tmp_path / f"s{seed}", {"algo": "iql", "layout": "small"}, rows)
        runs.append(read_run(path))
    fig, ax = plt.subplots()
    seeds = plots._draw_panel(
        ax, {"iql": runs}, "deliveries", {"iql": "C0"}, {}, 1, 0.95, False, "training_step"
    )
    assert seeds == {"iql": 2}
    low, high = ax.get_ylim()
    # The means (450 at the start, then 100) are shown with a 6 % margin; the early band
    # (450 ± 12.7 · 636 / √2, up to ~6200) is not.
    assert (low, high) == pytest.approx((100 - 21, 450 + 21))
    assert ax.get_legend_handles_labels()[1] == ["iql"]  # no "(n=2)": a row title says it
    plt.close(fig)
    assert plots._seeds_text({"a": 2, "b": 2}) == "2 seeds each"
    assert plots._seeds_text({"a": 2, "b": 1}) == "seeds: a 2, b 1"


def test_summary_puts_the_layouts_side_by_side(tmp_path):
    # Hand-computed: deliveries 10, 12, 14 (mean 12, sd 2, t_{0.975,2} 4.302653: ± 4.97).
    for seed, value in enumerate([10.0, 12.0, 14.0]):
        rows = [{"training_step": 0, "deliveries": 0.0, "avg_path_length": 20.0}] + [
            {"training_step": s, "deliveries": value, "avg_path_length": 9.0} for s in range(1, 6)
        ]
        write_run(tmp_path / f"s{seed}", {"algo": "iql", "layout": "small", "seed": seed}, rows)
    write_run(
        tmp_path / "p",
        {"planner": "whca", "layout": "large", "seed": 0},
        [{"training_step": 0, "deliveries": 30.0, "avg_path_length": 7.5}],
    )
    rows = plots.final_table(find_runs(tmp_path))
    md = to_markdown(plots.summary_section(rows, {"small": 99.25}).tables)
    lines = md.strip().splitlines()
    assert lines[0].startswith("| final (mean ± 95 % CI over runs) | small: runs |")
    assert "| large: runs |" in lines[0]
    assert lines[2] == "| iql | 3 | 12.0 ± 5.0 | 9.00 ± 0.00 | – | – | – |"
    assert lines[3] == "| planner:whca | – | – | – | 1 | 30.0 | 7.50 |"  # n = 1: no interval
    assert lines[4] == "| throughput bound |  | 99.2 |  |  |  |  |"
