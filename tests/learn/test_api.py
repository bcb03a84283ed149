"""The Python API on any PettingZoo env and on ours."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import agvmarl
from agvmarl.errors import ConfigError
from agvmarl.learn.api import load_run, train

from .conftest import TINY
from .toyenv import CueEnv


def test_lazy_export_keeps_import_light() -> None:
    assert callable(agvmarl.train)


def test_train_on_a_flat_vector_pettingzoo_env_learns(tmp_path: Path) -> None:
    cfg = {
        **{k: v for k, v in TINY.items() if k != "env"},
        "total_steps": 150,
        "eval_every": 50,
        "batch_size": 16,
        "chunk_len": 10,
        "burn_in": 0,
        "lr": 3e-3,
        "num_envs": 4,
        "rollout_steps": 5,
        "learning_starts": 4,
        "epsilon_anneal_steps": 400,
        "target_update_interval": 20,
    }
    run = train(
        lambda: CueEnv(n_agents=2, length=10), algo="qmix-local", config=cfg, out=tmp_path / "cue"
    )
    assert run.agent.encoder.image is None  # flat vectors: MLP encoder
    result = run.evaluate(episodes=4)
    assert len(result.episodes) == 4
    assert set(result.episodes[0]) >= {"episode_reward", "episode_length"}
    # Random valid actions earn 2 agents x 10 steps / 4 = 5; the cue is easy to learn.
    assert result.mean["episode_reward"] > 12
    with pytest.raises(ConfigError, match="custom environment"):
        load_run(tmp_path / "cue")
    again = load_run(tmp_path / "cue", env_fn=lambda: CueEnv(n_agents=2, length=10))
    assert again.evaluate(episodes=2).mean["episode_length"] == 10


def test_train_on_our_env_returns_a_run_with_spec_metrics(tmp_path: Path) -> None:
    run = train(
        "small",
        algo="iql",
        config={**TINY, "preset": "quick", "total_steps": 4},
        out=tmp_path / "r",
    )
    assert run.config.algo == "iql" and run.config.total_steps == 4
    assert [m["training_step"] for m in run.metrics] == [0, 2, 4]
    result = run.evaluate(episodes=2)
    assert {
        "episode_reward",
        "deliveries",
        "avg_path_length",
        "path_optimality",
        "idle_fraction",
        "overridden_actions",
        "collisions",
    } <= set(result.mean)
    assert result.mean["collisions"] == 0
    assert load_run(tmp_path / "r").config.mixer == "none"
    # Sampling where an AGV stood still changes the episodes, and only when asked for.
    same = run.evaluate(episodes=2, seed=50)
    np.testing.assert_equal(run.evaluate(2, seed=50, unstick_after=0).episodes, same.episodes)
    unstuck = run.evaluate(episodes=2, seed=50, unstick_after=1)
    assert unstuck.mean["collisions"] == 0
    assert [e["episode_reward"] for e in unstuck.episodes] != [
        e["episode_reward"] for e in same.episodes
    ]
    # And through agvmarl.experiments.sources.load_policy (what heat maps and replays use).
    from agvmarl.experiments.sources import load_policy
    from agvmarl.sim.episodes import evaluate

    res = evaluate(load_policy(tmp_path / "r"), "small", episodes=2, config=None)
    assert len(res.episodes) == 2


def test_train_with_our_pettingzoo_env(tmp_path: Path) -> None:
    run = train(
        lambda: agvmarl.parallel_env("small", max_steps=20),
        algo="vdn",
        config={k: v for k, v in TINY.items() if k != "env"},
        out=tmp_path / "pz",
    )
    result = run.evaluate(episodes=2)
    assert "deliveries" in result.mean and "episode_reward" in result.mean
