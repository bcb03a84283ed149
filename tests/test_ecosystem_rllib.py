"""RLlib's PettingZoo wrapper steps the parallel env (the recipe of docs/ecosystem.md,
"RLlib"). Skipped where RLlib does not import: the dev install has Ray without RLlib's own
dependencies (``ray[rllib]``)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv  # noqa: E402

import agvmarl  # noqa: E402


def test_rllib_wrapper_steps_the_parallel_env() -> None:
    env = ParallelPettingZooEnv(agvmarl.parallel_env("small", max_steps=5, seed=0))
    observations, infos = env.reset(seed=0)
    assert sorted(observations) == sorted(f"agv_{i}" for i in range(8))
    for t in range(1, 6):
        actions = {a: int(np.flatnonzero(o["action_mask"])[0]) for a, o in observations.items()}
        observations, rewards, terminateds, truncateds, infos = env.step(actions)
        assert set(rewards) == set(actions) and not terminateds["__all__"]
        assert truncateds["__all__"] == (t == 5)
    assert infos["agv_0"]["episode_length"] == 5
