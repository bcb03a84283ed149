"""SuperSuit turns the parallel env into a vector env over its agents (the recipe of
docs/ecosystem.md, "SuperSuit"), Dict observations and all."""

from __future__ import annotations

import numpy as np
import pytest

ss = pytest.importorskip("supersuit")

import agvmarl  # noqa: E402
from agvmarl.pettingzoo_env import AGENT_INFO_KEYS, EPISODE_INFO_KEYS  # noqa: E402


def test_supersuit_vector_env_over_agents_and_copies() -> None:
    # The recipe: one vector entry per AGV, then two copies of the warehouse side by side.
    venv = ss.pettingzoo_env_to_vec_env_v1(agvmarl.parallel_env("small", max_steps=5))
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="gymnasium")
    observations, infos = venv.reset(seed=0)  # the copies play seeds 0 and 1
    assert venv.num_envs == 16
    assert observations["observation"].shape == (16, 2, 9, 9)
    assert observations["action_mask"].shape == (16, 5)
    first = agvmarl.parallel_env("small", seed=1)
    first_obs, _ = first.reset()
    np.testing.assert_array_equal(observations["observation"][8], first_obs["agv_0"]["observation"])
    for t in range(1, 6):
        # Action 0 (STOP) is always valid; the masks come with the observations.
        observations, rewards, terminations, truncations, infos = venv.step(np.zeros(16, int))
        assert rewards.shape == (16,) and not terminations.any()
        assert truncations.all() == (t == 5) and len(infos) == 16
        assert all(set(AGENT_INFO_KEYS + EPISODE_INFO_KEYS) <= set(info) for info in infos)
    # SuperSuit resets a copy whose episode ended and lays the reset's infos over the last
    # step's (docs/ecosystem.md): the episode keys then describe the new episode.
    assert "terminal_observation" in infos[0] and infos[0]["episode_length"] == 0
