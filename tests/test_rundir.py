"""The run-directory module: file formats, states and seeds that every layer shares."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agvmarl import rundir
from agvmarl.config import MAX_SEED
from agvmarl.errors import AgvmarlError

KEPT_RUNS = Path(__file__).parents[1] / "docs" / "results" / "runs"


def test_the_kept_results_read_with_the_shared_columns_and_states() -> None:
    run_dirs = sorted(p.parent for p in KEPT_RUNS.rglob(rundir.CONFIG_FILE))
    assert run_dirs, "docs/results/runs holds no run directories"
    for run_dir in run_dirs:
        config = rundir.read_config(run_dir)
        assert ("planner" in config) != ("algo" in config), run_dir
        columns = rundir.read_metrics(rundir.files(run_dir).metrics)
        # Planner runs add the gridlock counts of their planners (issue 17).
        kind = rundir.PLANNER_METRIC_COLUMNS if "planner" in config else rundir.METRIC_COLUMNS
        assert tuple(columns) == kind, run_dir
        assert rundir.read_status(run_dir)["state"] in rundir.STATES, run_dir


def test_metrics_rows_are_appended_under_one_header(tmp_path: Path) -> None:
    columns = ("training_step", "env_steps", "wall_time_s", "deliveries", "avg_path_length")
    rundir.append_metrics(tmp_path, columns, [{"training_step": 0, "deliveries": 1 / 3}])
    rundir.append_metrics(
        tmp_path, columns, [{"training_step": 2, "deliveries": np.float64(2.0)}], digits=6
    )
    rundir.append_metrics(tmp_path, columns, [{"training_step": 1, "deliveries": 1 / 3}], 6)
    lines = rundir.files(tmp_path).metrics.read_text().splitlines()
    assert lines == [
        ",".join(columns),
        "0,nan,nan,0.3333333333333333,nan",  # missing columns are NaN; floats in full
        "2,nan,nan,2.0,nan",
        "1,nan,nan,0.333333,nan",  # or rounded
    ]
    read = rundir.read_metrics(rundir.files(tmp_path).metrics)
    assert read["training_step"].tolist() == [0, 1, 2]  # sorted by step
    rundir.truncate_metrics(tmp_path, 1)
    assert rundir.read_metrics(rundir.files(tmp_path).metrics)["training_step"].tolist() == [0, 1]
    rundir.write_metrics(tmp_path, columns[:2], [{"training_step": 5, "env_steps": 40}])
    assert rundir.files(tmp_path).metrics.read_text().splitlines() == [
        "training_step,env_steps",
        "5,40",
    ]


def test_status_is_written_whole_and_damage_reads_as_unreadable(tmp_path: Path) -> None:
    assert rundir.read_status(tmp_path) == {}
    rundir.write_status(tmp_path, {"state": "interrupted", "training_step": 4})
    assert rundir.read_status(tmp_path) == {"state": "interrupted", "training_step": 4}
    assert sorted(p.name for p in tmp_path.iterdir()) == [rundir.STATUS_FILE]  # no temp file
    with pytest.raises(ValueError, match="state"):
        rundir.write_status(tmp_path, {"state": "done"})
    rundir.files(tmp_path).status.write_text('{"state": "fini')
    status = rundir.read_status(tmp_path)
    assert status["state"] == rundir.UNREADABLE and "not valid JSON" in status["problem"]
    assert rundir.UNREADABLE in rundir.UNFINISHED_STATES
    assert "finished" not in rundir.UNFINISHED_STATES


def test_config_keeps_its_key_order_and_a_missing_one_is_named(tmp_path: Path) -> None:
    rundir.write_config(tmp_path / "r", {"planner": "pibt", "layout": "small", "env": {"a": 1}})
    assert list(rundir.read_config(tmp_path / "r")) == ["planner", "layout", "env"]
    with pytest.raises(AgvmarlError, match="not a run directory"):
        rundir.read_config(tmp_path)


def test_learner_seed_blocks_are_disjoint_and_fit_int64() -> None:
    last_train = rundir.train_seeds(7, rundir.EVAL_OFFSET - 1, 1)[0]
    first_eval = rundir.eval_seeds(7, 0, 1)[0]
    last_eval = rundir.eval_seeds(7, rundir.FINAL_EVAL_EPISODE - 1, 1)[0]
    final = rundir.eval_seeds(7, rundir.FINAL_EVAL_EPISODE, 2)
    next_run = rundir.train_seeds(8, 0, 1)[0]
    assert last_train < first_eval <= last_eval < final[0] < final[1] < next_run
    top = rundir.eval_seeds(rundir.MAX_RUN_SEED, rundir.SEED_STRIDE - rundir.EVAL_OFFSET - 1, 1)
    assert top[0] <= MAX_SEED


def test_planner_runs_play_disjoint_blocks() -> None:
    blocks = [
        set(range(rundir.first_episode_seed(k, 20), rundir.first_episode_seed(k, 20) + 20))
        for k in range(5)
    ]
    assert sum(map(len, blocks)) == len(set().union(*blocks)) == 100
