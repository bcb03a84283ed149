"""Behaviour cloning start (bc-ppo): demonstrations as data, cloning, the preset end to end."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from agvmarl.demos import (
    check_same_warehouse,
    load_demos,
    pack_masks,
    save_demos,
    unpack_masks,
)
from agvmarl.errors import ConfigError
from agvmarl.learn.bc import BCPPOLearner, DemoSet, discounted_returns
from agvmarl.learn.config import ALGOS, resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.learn.trainer import Trainer
from agvmarl.planners import make_planner
from agvmarl.planners.demos import record_demos
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import WarehouseBatch

from .test_ppo import TINY_PPO

WAREHOUSE = WarehouseConfig(max_steps=20)  # TINY_PPO's env


@pytest.fixture(scope="module")
def demos_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("demos") / "whca.npz"
    demos, _ = record_demos(make_planner("whca"), "small", 3, 0, WAREHOUSE)
    save_demos(path, demos)
    return path


def test_masks_pack_and_unpack() -> None:
    mask = np.random.default_rng(0).random((3, 4, 5)) < 0.5
    assert pack_masks(mask).dtype == np.uint8
    assert np.array_equal(unpack_masks(pack_masks(mask), 5), mask)


@pytest.mark.parametrize("planner", ["whca", "pibt"])
def test_recorded_actions_are_valid_under_the_recorded_masks(planner: str) -> None:
    demos, episodes = record_demos(make_planner(planner), "small", 2, 7, WAREHOUSE)
    taken = np.take_along_axis(demos.mask, demos.action[..., None].astype(np.int64), axis=-1)
    assert taken.all()
    # STOP is always valid; the planner moves; the episodes deliver.
    assert demos.mask[..., 0].all() and demos.state_mask[..., 0].all()
    assert (demos.action != 0).mean() > 0.3
    assert sum(e["deliveries"] for e in episodes) > 0
    assert demos.obs.shape[:3] == (2, 20, WarehouseBatch("small").n_agents)
    assert demos.truncated[:, -1].all() and not demos.truncated[:, :-1].any()


def test_demos_round_trip_and_refuse_another_warehouse(demos_file: Path, tmp_path: Path) -> None:
    demos = load_demos(demos_file)
    again = tmp_path / "again.npz"
    save_demos(again, demos)
    back = load_demos(again)
    for name in ("obs", "state", "mask", "state_mask", "action", "reward", "team", "truncated"):
        assert np.array_equal(getattr(back, name), getattr(demos, name)), name
    assert back.meta["teacher"] == "whca" and back.meta["episode_seeds"] == [0, 2]
    check_same_warehouse(back, WarehouseBatch("small", config=WAREHOUSE), again)
    other = WarehouseBatch("small", config=WarehouseConfig(max_steps=20, observation="shortest"))
    with pytest.raises(ConfigError, match=r"observation='paper' \(run: 'shortest'\)"):
        check_same_warehouse(back, other, again)
    with pytest.raises(ConfigError, match="the layout"):
        check_same_warehouse(back, WarehouseBatch("large", config=WAREHOUSE), again)
    with pytest.raises(ConfigError, match="does not exist"):
        load_demos(tmp_path / "missing.npz")


def test_discounted_returns() -> None:
    r = np.array([[1.0, 0.0, 2.0]])
    assert np.allclose(discounted_returns(r, 0.5), [[1.5, 1.0, 2.0]])


def test_cloning_learns_a_tiny_demo_set(demos_file: Path) -> None:
    cfg = resolve_config(
        "bc-ppo",
        overrides={
            **TINY_PPO,
            "bc_demos": str(demos_file),
            "bc_steps": 300,
            "bc_batch": 32,
            "bc_lr": 3e-3,
            "obs_hidden": 64,
            "rnn_hidden": 64,
            "head_hidden": 64,
        },
    )
    torch.manual_seed(0)
    env = WarehouseBatch("small", config=WAREHOUSE)
    learner = BCPPOLearner(cfg, env.obs_shape, env.state_shape, env.n_agents, env.n_actions)
    data = DemoSet(load_demos(demos_file), cfg.gamma)
    data.train = np.arange(len(data.action))  # memorise all 60 steps
    learner.demos = data
    with torch.no_grad():
        before, acc_before = learner.bc_loss(*_all(learner, data))
    stats = learner.clone(log=False)
    with torch.no_grad():
        after, acc_after = learner.bc_loss(*_all(learner, data))
    assert float(after) < 0.3 * float(before)
    assert float(acc_after) > 0.9 > float(acc_before)
    assert stats["bc_accuracy"] > 0.85 and stats["bc_value_loss"] < 1.0


def _all(learner: BCPPOLearner, data: DemoSet) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    obs, _, mask, action, _ = learner.batch(np.arange(len(data.action)))
    return obs, mask, action


def test_bc_ppo_trains_end_to_end_and_resumes(demos_file: Path, tmp_path: Path) -> None:
    assert ALGOS["bc-ppo"]["family"] == "bc-ppo"
    over = {**TINY_PPO, "bc_demos": str(demos_file), "bc_steps": 20, "bc_batch": 8}
    cfg = resolve_config("bc-ppo", overrides=over)
    out = tmp_path / "run"
    trainer = Trainer(cfg, env_factory(cfg.layout, cfg.env), out, progress=False)
    status = trainer.run(stop_at=3)
    assert status["state"] == "interrupted"
    assert status["bc_seconds"] >= 0 and 0 <= status["bc_held_out_accuracy"] <= 1
    assert "bc_demos" in (out / "config.yaml").read_text()
    resumed = Trainer(cfg, env_factory(cfg.layout, cfg.env), out, resume=True, progress=False)
    resumed.family.before_training = _never  # type: ignore[attr-defined]  # no second cloning
    assert resumed.run()["state"] == "finished"
    with (out / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows[0]["env_steps"] == "0" and int(rows[-1]["env_steps"]) >= 192


def _never() -> None:
    raise AssertionError("a resumed run clones again")


def test_bc_ppo_needs_its_demos_and_the_run_s_warehouse(demos_file: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="bc_demos=FILE"):
        resolve_config("bc-ppo", overrides=TINY_PPO)
    with pytest.raises(ConfigError, match="clones nothing"):
        resolve_config("mappo", overrides={**TINY_PPO, "bc_demos": str(demos_file)})
    over = {**TINY_PPO, "bc_demos": str(demos_file), "env": {"max_steps": 30}}
    cfg = resolve_config("bc-ppo", overrides=over)
    with pytest.raises(ConfigError, match=r"max_steps=20 \(run: 30\)"):
        Trainer(cfg, env_factory(cfg.layout, cfg.env), tmp_path / "x", progress=False)


def test_noise_injection_plays_random_actions_and_keeps_the_planner_s_labels() -> None:
    plain, _ = record_demos(make_planner("pibt"), "small", 2, 3, WAREHOUSE)
    assert np.array_equal(plain.executed, plain.action)
    noisy, _ = record_demos(make_planner("pibt"), "small", 2, 3, WAREHOUSE, noise=0.3)
    taken = np.take_along_axis(noisy.mask, noisy.action[..., None].astype(np.int64), axis=-1)
    assert taken.all()
    differs = (noisy.executed != noisy.action).mean()
    assert 0.05 < differs < 0.3
    with pytest.raises(ConfigError, match="noise"):
        record_demos(make_planner("pibt"), "small", 1, 0, WAREHOUSE, noise=1.0)
