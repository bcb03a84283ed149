"""``agvmarl plot`` writes tables/marl_eval.json in marl-eval's raw-data layout."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from agvmarl import rundir
from agvmarl.cli import main
from agvmarl.experiments.marl_eval import run_data
from agvmarl.experiments.runs import read_run

METRICS = rundir.METRIC_COLUMNS[len(rundir.BOOKKEEPING_COLUMNS) :]  # SPEC §7


def add_episodes(run_dir: Path, spread: float = 1.0, from_step: float = 0) -> None:
    """Two episodes per evaluation (at or after ``from_step``), ``±spread`` around the
    evaluation's means, as a learner run keeps them."""
    m = rundir.read_metrics(rundir.files(run_dir).metrics)
    columns = [*rundir.EPISODE_BOOKKEEPING, *METRICS]
    rows = []
    for k, step in enumerate(m["training_step"]):
        if step < from_step:
            continue
        for j, sign in enumerate((-1, 1)):
            where = {"training_step": int(step), "env_steps": int(m["env_steps"][k])}
            values = {key: m[key][k] + sign * spread for key in METRICS}
            rows.append({**where, "episode": j, "seed": 100 * k + j, **values})
    rundir.append_episodes(run_dir, columns, rows)


@pytest.fixture
def results(results_dir: Path, tmp_path: Path) -> Path:
    root = tmp_path / "res"
    shutil.copytree(results_dir, root)
    add_episodes(root / "runs/small/iql/seed1")
    return root


def test_plot_writes_the_runs_in_marl_evals_layout(results: Path, capsys) -> None:
    assert main(["plot", str(results), "--format", "png", "--final-window", "3"]) == 0
    printed = capsys.readouterr().out
    assert "18 learner runs: 1 per episode, 17 from the means of metrics.csv" in printed
    data = json.loads((results / "tables/marl_eval.json").read_text())
    assert list(data) == ["agvmarl"]
    tasks = data["agvmarl"]
    assert sorted(tasks) == ["large", "small"]
    for algos in tasks.values():  # planners are evaluated once: not for marl-eval
        assert sorted(algos) == ["iql", "qmix-local", "vdn"]
        for runs in algos.values():
            assert sorted(runs) == ["run_0", "run_1", "run_2"]
            for run in runs.values():
                assert list(run) == [*(f"step_{k}" for k in range(11)), "absolute_metrics"]
    metrics = rundir.read_metrics(results / "runs/small/vdn/seed2/metrics.csv")
    run = tasks["small"]["vdn"]["run_2"]
    for k in range(11):  # no episodes.csv: the evaluation's mean, a list of one
        assert run[f"step_{k}"]["step_count"] == int(metrics["env_steps"][k])
        assert run[f"step_{k}"]["deliveries"] == [metrics["deliveries"][k]]
    assert run["absolute_metrics"]["deliveries"] == metrics["deliveries"][-3:].tolist()
    metrics = rundir.read_metrics(results / "runs/small/iql/seed1/metrics.csv")
    run = tasks["small"]["iql"]["run_1"]
    for k in range(11):  # the episodes themselves, whose mean is the evaluation's
        values = run[f"step_{k}"]["episode_reward"]
        assert values == pytest.approx(metrics["episode_reward"][k] + np.array([-1, 1]))
    assert len(run["absolute_metrics"]["episode_reward"]) == 3 * 2  # 3 evaluations × 2
    assert set(run["step_0"]) == {"step_count", *METRICS}


def test_an_evaluation_without_episodes_gives_its_mean(results: Path) -> None:
    path = results / "runs/large/vdn/seed0"
    add_episodes(path, from_step=250)  # e.g. kept from a resume on
    data, per_episode = run_data(read_run(path), final_window=2)
    assert not per_episode
    metrics = rundir.read_metrics(path / "metrics.csv")
    assert data["step_0"]["deliveries"] == [metrics["deliveries"][0]]
    assert len(data["step_10"]["deliveries"]) == 2
    add_episodes(path)  # now every evaluation has them (twice over: 4 values each)
    data, per_episode = run_data(read_run(path), final_window=2)
    assert per_episode and len(data["step_0"]["deliveries"]) == 2
    assert len(data["step_10"]["deliveries"]) == 4


def test_undefined_values_are_left_out_and_the_file_is_strict_json(results: Path) -> None:
    path = results / "runs/small/qmix-local/seed0"
    rows = rundir.read_metrics(path / "metrics.csv")
    rows["avg_path_length"][0] = np.nan  # no leg finished in the first evaluation
    rundir.write_metrics(path, list(rows), [{k: v[i] for k, v in rows.items()} for i in range(11)])
    assert main(["plot", str(results), "--format", "png"]) == 0
    text = (results / "tables/marl_eval.json").read_text()
    assert "NaN" not in text
    run = json.loads(text)["agvmarl"]["small"]["qmix-local"]["run_0"]
    assert run["step_0"]["avg_path_length"] == []


def test_marl_eval_reads_it(results: Path) -> None:
    pytest.importorskip("marl_eval", reason="checked with marl-eval where it is installed")
    from marl_eval.utils.data_processing_utils import (
        create_matrices_for_rliable,
        data_process_pipeline,
    )
    from marl_eval.utils.diagnose_data_errors import DiagnoseData

    assert main(["plot", str(results), "--format", "png"]) == 0
    raw = json.loads((results / "tables/marl_eval.json").read_text())
    checks = DiagnoseData(raw).check_data()["agvmarl"]
    assert all(checks.values()), checks
    processed = data_process_pipeline(raw, metrics_to_normalize=["episode_reward"])
    assert "extra" in processed  # marl-eval returns the raw data when it cannot process it
    final, curves = create_matrices_for_rliable(processed, "agvmarl", ["episode_reward"])
    assert final["mean_norm_episode_reward"]["iql"].shape == (3, 2)  # runs × tasks
    assert curves["mean_deliveries"]["vdn"].shape == (3, 2, 11)  # runs × tasks × steps
