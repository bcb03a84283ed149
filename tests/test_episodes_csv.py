"""episodes.csv: one format for planner and learner runs, read back whatever wrote it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from agvmarl import rundir
from agvmarl.cli import main

KEPT_RUNS = Path(__file__).parents[1] / "docs" / "results" / "runs"


def test_a_planner_run_writes_the_learners_columns(tmp_path: Path, capsys) -> None:
    out = tmp_path / "pibt"
    argv = ["baseline", "--planner", "pibt", "--episodes", "3", "--seed", "2"]
    assert main([*argv, "--set", "max_steps=20", "--out", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    header = rundir.files(out).episodes.read_text().splitlines()[0].split(",")
    # the learners' columns, then what only planners measure (gridlocks)
    assert tuple(header) == (*rundir.EPISODE_COLUMNS, *rundir.PLANNER_METRICS)
    episodes = rundir.read_episodes(rundir.files(out).episodes)
    assert episodes["training_step"].tolist() == [0, 0, 0] == episodes["env_steps"].tolist()
    assert episodes["seed"].tolist() == [6, 7, 8] and episodes["episode"].tolist() == [0, 1, 2]
    assert episodes["deliveries"].tolist() == [e["deliveries"] for e in printed["episodes"]]


def test_the_kept_planner_episodes_read_as_evaluation_zero() -> None:
    # The learner runs kept since issue 14 (the PPO grid) have their own, per evaluation.
    paths = [p for p in sorted(KEPT_RUNS.rglob(rundir.EPISODES_FILE)) if "planner-" in str(p)]
    assert paths, "docs/results keeps planner episodes"
    for path in paths:  # written before the learners kept theirs: no training_step column
        episodes = rundir.read_episodes(path)
        assert list(episodes)[:4] == list(rundir.EPISODE_BOOKKEEPING)
        assert not episodes["training_step"].any() and not episodes["env_steps"].any()
        mean = rundir.read_metrics(path.parent / rundir.METRICS_FILE)["deliveries"][0]
        assert np.mean(episodes["deliveries"]) == pytest.approx(mean)  # its one evaluation


def test_episode_rows_after_a_checkpoint_and_damaged_ones_are_dropped(tmp_path: Path) -> None:
    columns = (*rundir.EPISODE_BOOKKEEPING, "deliveries")
    rows = [
        {"training_step": s, "env_steps": 10 * s, "episode": j, "seed": 2 * s + j, "deliveries": s}
        for s in (0, 2, 4)
        for j in (0, 1)
    ]
    rundir.append_episodes(tmp_path, columns, rows)
    with rundir.files(tmp_path).episodes.open("a") as fh:
        fh.write("6,60,0,12")  # killed mid-row
    warnings = rundir.truncate_episodes(tmp_path, 2)
    assert len(warnings) == 1 and "half-written" in warnings[0]
    episodes = rundir.read_episodes(rundir.files(tmp_path).episodes)
    assert episodes["training_step"].tolist() == [0, 0, 2, 2]
    assert episodes["seed"].tolist() == [0, 1, 4, 5]
