"""Registry, CLI, run directories and the small helpers of the planners."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from agvmarl.cli import main
from agvmarl.errors import ConfigError
from agvmarl.experiments.sources import load_policy
from agvmarl.planners import (
    PLANNERS,
    GreedyPlanner,
    PIBTPlanner,
    WHCAPlanner,
    make_planner,
    planner_names,
)
from agvmarl.planners.common import ACTION_FOR, actions_to_cells, commit_order
from agvmarl.planners.whca import resolve_first_steps
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import MOVE_DIR, WarehouseBatch
from agvmarl.sim.episodes import Policy, evaluate


def test_registry() -> None:
    assert planner_names() == ("greedy", "whca", "pibt")
    for name in planner_names():
        planner = make_planner(name)
        assert isinstance(planner, Policy) and planner.name == name
    assert make_planner("whca", window=3).window == 3
    with pytest.raises(ConfigError, match="unknown planner 'astar'.*greedy, whca, pibt"):
        make_planner("astar")
    with pytest.raises(ConfigError, match="no option 'windw'"):
        make_planner("whca", windw=3)
    with pytest.raises(ConfigError, match="window"):
        make_planner("whca", window=0)


def test_no_torch() -> None:
    code = "import sys, agvmarl.planners, agvmarl.planners.cli; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_action_table_inverts_move_dir() -> None:
    for h in range(4):
        for d in range(5):
            assert MOVE_DIR[h, ACTION_FOR[h, d]] == d


def test_actions_to_cells() -> None:
    env = WarehouseBatch("small", num_envs=3)
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    choice = rng.integers(0, 5, size=env.pos.shape)
    dest = np.take_along_axis(env.neighbours[env.pos], choice[..., None], axis=2)[..., 0]
    dest = np.where(dest >= env.n_cells, env.pos, dest)
    actions = actions_to_cells(env, dest)
    moved_to = env.neighbours[env.pos, MOVE_DIR[env.heading, actions]]
    assert (moved_to == dest).all()


def test_commit_order_leaders_first_and_rotations_stop() -> None:
    # 0 -> 1's cell -> 2's cell -> empty cell 9: order 2, 1, 0.
    dest = [11, 12, 9]
    assert commit_order([10, 11, 12], dest) == [2, 1, 0]
    # A rotation of three: impossible under SPEC §4, so all stop.
    dest = [11, 12, 10]
    commit_order([10, 11, 12], dest)
    assert dest == [10, 11, 12]


def test_resolve_first_steps() -> None:
    # 0 wants 1's cell, 1 stays: 0 stops. 2 and 3 swap: both stop. 4 follows 5 into a free
    # cell: both move.
    pos = [1, 2, 3, 4, 5, 6]
    dest = [2, 2, 4, 3, 6, 7]
    assert resolve_first_steps(pos, dest) == [1, 2, 3, 4, 6, 7]


@pytest.mark.parametrize("planner", list(PLANNERS))  # every registry entry
def test_same_seeds_same_trajectory(planner: str) -> None:
    config = WarehouseConfig(max_steps=120)
    a = evaluate(make_planner(planner), "small", episodes=3, seed=5, config=config)
    b = evaluate(make_planner(planner), "small", episodes=3, seed=5, config=config)
    assert a.episodes == b.episodes
    assert (a.visits == b.visits).all()


def test_baseline_cli_writes_a_run_directory(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    argv = [
        "baseline",
        "--planner",
        "whca",
        "--layout",
        "small",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--option",
        "window=4",
        "--set",
        "max_steps=60",
        "--json",
        "--out",
        str(out),
    ]
    assert main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    assert len(printed["episodes"]) == 2 and printed["bound"] > printed["mean"]["deliveries"]
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["planner"] == "whca" and cfg["planner_options"] == {"window": 4}
    assert cfg["layout"] == "small" and cfg["seed"] == 3 and cfg["env"]["max_steps"] == 60
    # Run seed 3 of 2-episode runs plays seeds 6 and 7: no episode shared with seeds 2 or 4.
    assert cfg["episode_seeds"] == [6, 7] and printed["episode_seeds"] == [6, 7]
    with (out / "episodes.csv").open() as fh:
        assert [r["seed"] for r in csv.DictReader(fh)] == ["6", "7"]
    config = WarehouseConfig(max_steps=60)
    direct = evaluate(make_planner("whca", window=4), "small", 2, seed=6, config=config)
    # The planner's gridlock counts join the episodes' metrics in what baseline reports.
    assert printed["episodes"] == direct.with_policy_metrics().episodes
    with (out / "metrics.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == [
        "training_step",
        "env_steps",
        "wall_time_s",
        "episode_reward",
        "deliveries",
        "avg_path_length",
        "path_optimality",
        "idle_fraction",
        "overridden_actions",
        "collisions",
        "gridlocks",  # planner runs add the gridlocks their planner noticed
        "frozen_steps",
    ]
    assert len(rows) == 1 and rows[0]["training_step"] == "0"
    assert float(rows[0]["deliveries"]) == pytest.approx(printed["mean"]["deliveries"])
    assert json.loads((out / "status.json").read_text())["state"] == "finished"
    policy = load_policy(out)
    assert policy.name == "whca" and policy.window == 4
    from agvmarl.experiments.runs import read_run, warehouse_config

    run = read_run(out)
    assert run.algo == "planner:whca" and run.layout == "small" and run.seed == 3
    assert warehouse_config(run.config).max_steps == 60


def test_baseline_cli_errors_are_one_line(capsys) -> None:
    assert main(["baseline", "--planner", "astar"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "unknown planner 'astar'" in err
    assert main(["baseline", "--planner", "pibt", "--option", "speed=3"]) == 2
    assert "no option 'speed'" in capsys.readouterr().err


def test_bound_cli(capsys) -> None:
    assert main(["bound", "--layout", "small", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["layout"] == "small" and data["deliveries"] > 0
    assert main(["bound", "--layout", "large", "--set", "n_agents=4"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("throughput bound on large:") and "4 AGVs" in text


def test_baseline_never_overwrites_a_learner_run(tmp_path, capsys) -> None:
    learner = tmp_path / "learner"
    learner.mkdir()
    (learner / "config.yaml").write_text("algo: iql\nlayout: small\nseed: 0\n")
    args = ["baseline", "--planner", "greedy", "--episodes", "1", "--set", "max_steps=5"]
    assert main([*args, "--out", str(learner)]) == 2
    assert "holds a learner run" in capsys.readouterr().err
    assert (learner / "config.yaml").read_text().startswith("algo: iql")
    (tmp_path / "afile").write_text("x")
    assert main([*args, "--out", str(tmp_path / "afile")]) == 2
    assert "a file is there" in capsys.readouterr().err
    planner_run = tmp_path / "planner"
    assert main([*args, "--out", str(planner_run)]) == 0
    capsys.readouterr()
    # A finished planner run is replaced only when asked to (--force).
    assert main([*args, "--out", str(planner_run), "--seed", "1"]) == 2
    assert "already holds a finished planner run" in capsys.readouterr().err
    assert yaml.safe_load((planner_run / "config.yaml").read_text())["seed"] == 0
    assert main([*args, "--out", str(planner_run), "--seed", "1", "--force"]) == 0
    assert yaml.safe_load((planner_run / "config.yaml").read_text())["seed"] == 1
    # An unfinished one of the same config (a sweep stopped it) is simply run again.
    (planner_run / "status.json").unlink()
    assert main([*args, "--out", str(planner_run), "--seed", "1"]) == 0
    assert json.loads((planner_run / "status.json").read_text())["state"] == "finished"
    (planner_run / "status.json").unlink()
    assert main([*args, "--out", str(planner_run), "--seed", "2"]) == 2
    assert "a planner run of another config" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("name", "options", "message"),
    [
        ("whca", {"window": True}, "option window must be an integer, got True"),
        ("pibt", {"max_depth": 2.5}, "option max_depth must be an integer, got 2.5"),
        ("greedy", {"seed": 1.5}, "option seed must be an integer, got 1.5"),
        ("pibt", {"seed": -1}, "option seed must be in 0"),
        ("greedy", {"patience": "none"}, "option patience must be an integer or null"),
    ],
)
def test_planner_options_of_the_wrong_type_are_named(name, options, message) -> None:
    with pytest.raises(ConfigError, match=message):
        make_planner(name, **options)
    make_planner("greedy", patience=None)  # null is a value patience takes


def test_baseline_names_a_run_seed_whose_episodes_overflow(capsys) -> None:
    assert main(["baseline", "--planner", "greedy", "--seed", str(2**63 - 1)]) == 2
    assert "--seed 9223372036854775807: its episodes would play seeds" in capsys.readouterr().err


@pytest.mark.parametrize("cls", [GreedyPlanner, PIBTPlanner, WHCAPlanner])
@pytest.mark.parametrize("seed", [1.5, -1, True])
def test_planner_classes_refuse_seeds_that_are_not_seeds(cls, seed) -> None:
    with pytest.raises(ValueError, match="seed must be"):  # 1.5 used to become seed 1
        cls(seed=seed)
