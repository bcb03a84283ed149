"""Gridlocks: the planners notice them, report them, and greedy and WHCA* recover.

``layouts/tight12.txt`` (``generate_layout(block_rows=1, block_cols=1, block_height=1,
block_width=2, stations=2, chargers=12, seed=11)``: 12 AGVs on a 7x4 grid) was found by
running greedy and WHCA* on crowded generated layouts until every AGV froze: greedy without
recovery never moves an AGV in most of its episodes (0 deliveries), WHCA* freezes for good
in some. PIBT never froze there.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from agvmarl import rundir
from agvmarl.cli import main
from agvmarl.errors import ConfigError
from agvmarl.planners import make_planner
from agvmarl.planners.common import GridlockWatch
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import PICKING, WAITING
from agvmarl.sim.episodes import evaluate

from .checking import checked_run

TIGHT = str(Path(__file__).with_name("layouts") / "tight12.txt")
CONFIG = WarehouseConfig(max_steps=300)
# Episode seeds on TIGHT that freeze without recovery: greedy from the first step, WHCA*
# after some deliveries.
FROZEN = {"greedy": [11, 12, 13, 14], "whca": [4, 5]}


def play(planner: str, seeds: list[int] | int, episodes: int = 0, **options: object) -> list:
    """Every episode's metrics, the planner's gridlock counts included."""
    n = episodes or len(seeds)  # type: ignore[arg-type]
    result = evaluate(make_planner(planner, **options), TIGHT, n, seeds, CONFIG)
    return result.with_policy_metrics().episodes


def _state(pos: list[int], target: int = 5, status: int = WAITING) -> SimpleNamespace:
    """A one-environment stand-in for the warehouse: what GridlockWatch reads."""
    n = len(pos)
    return SimpleNamespace(
        num_envs=1,
        pos=np.array([pos]),
        target=np.full((1, n), target),
        status=np.full((1, n), status),
    )


def test_watch_counts_still_spells_of_at_least_its_steps() -> None:
    watch = GridlockWatch(3)
    watch.reset(_state([0, 1]))
    seen = []
    # Still for 2 steps (no gridlock), a move, still for 5 steps, a move.
    for pos in ([0, 1], [0, 1], [0, 1], [0, 2], [0, 2], [0, 2], [0, 2], [0, 2], [0, 2], [3, 2]):
        seen.append(bool(watch.update(_state(pos))[0]))
    assert seen == [False, False, False, False, False, False, True, True, True, False]
    counts = watch.metrics(_state([3, 2]))
    assert counts == {"gridlocks": np.array([1.0]), "frozen_steps": np.array([5.0])}
    assert set(counts) == set(rundir.PLANNER_METRICS)  # the columns of planner runs


def test_watch_ignores_stillness_without_a_task_to_drive_to() -> None:
    for still in (_state([0, 1], target=-1), _state([0, 1], status=PICKING)):
        watch = GridlockWatch(2)
        watch.reset(still)
        assert not any(watch.update(still)[0] for _ in range(6))
        assert watch.metrics(still)["gridlocks"][0] == 0


def test_the_last_step_counts_and_metrics_change_nothing() -> None:
    watch = GridlockWatch(2)
    watch.reset(_state([0]))
    for _ in range(3):  # two still steps seen by act
        watch.update(_state([0]))
    # The state after the last step (no act sees it) makes the spell 3 steps long.
    assert watch.metrics(_state([0]))["frozen_steps"][0] == 3
    assert watch.metrics(_state([0]))["frozen_steps"][0] == 3


@pytest.mark.parametrize("planner", ["greedy", "whca"])
def test_without_recovery_the_tight_layout_freezes(planner: str) -> None:
    seeds = FROZEN[planner]
    frozen = play(planner, seeds, recover=False)
    for episode in frozen:
        assert episode["gridlocks"] >= 1
        assert episode["frozen_steps"] >= 130  # frozen for much of the episode, up to its end
    if planner == "greedy":
        assert [e["deliveries"] for e in frozen] == [0.0] * len(seeds)


@pytest.mark.parametrize("planner", ["greedy", "whca"])
def test_with_recovery_deliveries_continue(planner: str) -> None:
    seeds = FROZEN[planner]
    frozen, recovered = play(planner, seeds, recover=False), play(planner, seeds)
    for before, after in zip(frozen, recovered, strict=True):
        assert after["gridlocks"] >= 1  # still noticed and reported...
        # ...but each lasts its 20 steps only: PIBT moves AGVs at once.
        assert after["frozen_steps"] == 20 * after["gridlocks"]
        assert after["deliveries"] >= before["deliveries"] + 4
    # PIBT's steps obey the rules like the planner's own (an independent check).
    checked = checked_run(make_planner(planner), TIGHT, len(seeds), seeds, CONFIG)
    assert checked.violations == dict.fromkeys(checked.violations, 0)
    assert checked.overridden == 0
    assert (checked.deliveries > 0).all()
    if planner == "whca":
        assert (checked.second_half > 0).all()


def test_pibt_does_not_freeze_there() -> None:
    episodes = play("pibt", 0, episodes=6)
    assert [e["gridlocks"] for e in episodes] == [0.0] * 6
    assert min(e["deliveries"] for e in episodes) >= 25


def test_gridlock_options_are_checked() -> None:
    assert make_planner("whca", gridlock_steps=5).gridlock_steps == 5
    with pytest.raises(ConfigError, match="gridlock_steps must be a positive integer"):
        make_planner("greedy", gridlock_steps=0)
    with pytest.raises(ConfigError, match="option recover must be true or false, got 1"):
        make_planner("whca", recover=1)
    with pytest.raises(ConfigError, match="no option 'recover'"):
        make_planner("pibt", recover=False)


def test_baseline_warns_once_per_episode_and_records_gridlocks(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    argv = ["baseline", "--planner", "greedy", "--layout", TIGHT, "--episodes", "3"]
    argv += ["--seed", "4", "--set", "max_steps=300", "--option", "recover=false"]
    assert main([*argv, "--json", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    printed = json.loads(captured.out)
    assert printed["episode_seeds"] == [12, 14]
    lines = captured.err.strip().splitlines()
    assert len(lines) == 3
    for line, seed in zip(lines, (12, 13, 14), strict=True):
        assert line.startswith(f"agvmarl: warning: greedy, episode seed {seed}: gridlock")
        assert "PIBT" not in line  # recovery was off
    assert [e["gridlocks"] for e in printed["episodes"]] == [1.0, 1.0, 1.0]
    assert printed["mean"]["frozen_steps"] == 300.0
    with (out / "metrics.csv").open() as fh:
        (row,) = list(csv.DictReader(fh))
    assert list(row) == list(rundir.PLANNER_METRIC_COLUMNS)
    assert float(row["gridlocks"]) == 1.0
    with (out / "episodes.csv").open() as fh:
        assert [r["frozen_steps"] for r in csv.DictReader(fh)] == ["300.0"] * 3
    # With recovery, the same episodes warn and say what was done.
    assert main([*argv[:-2], "--json"]) == 0
    err = capsys.readouterr().err
    assert err.count("PIBT planned for 20 steps each time") == 3


def test_a_planner_run_from_before_the_gridlock_columns_still_reads(tmp_path) -> None:
    from agvmarl.experiments.runs import final_values, read_run

    out = tmp_path / "run"
    argv = ["baseline", "--planner", "pibt", "--episodes", "1", "--set", "max_steps=30"]
    assert main([*argv, "--out", str(out)]) == 0
    new = read_run(out)
    assert final_values(new, "gridlocks") == 0.0
    # The metrics.csv of an older planner run: the SPEC §7 columns only.
    path = rundir.files(out).metrics
    with path.open() as fh:
        (row,) = list(csv.DictReader(fh))
    rundir.write_metrics(out, rundir.METRIC_COLUMNS, [row])
    old = read_run(out)
    assert "gridlocks" not in old.metrics
    assert final_values(old, "deliveries") == final_values(new, "deliveries")
