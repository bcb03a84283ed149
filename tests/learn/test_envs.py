"""The batched API: our warehouse and the PettingZoo adapter; action selection masks."""

from __future__ import annotations

import numpy as np
import pytest

import agvmarl
from agvmarl.learn.envs import ParallelEnvBatch, env_factory

from .toyenv import CueEnv


@pytest.mark.parametrize("epsilon", [0.0, 0.3, 1.0])
def test_warehouse_selectors_never_choose_masked_actions(epsilon: float) -> None:
    env = env_factory("small").make(6)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(60):
        # Scores that prefer moves, so masks are exercised, not just STOP.
        scores = rng.random((6, env.n_agents, 5)) + np.array([0, 1, 1, 1, 1])
        actions, masks = env.choose(scores, epsilon, rng)
        chosen_valid = np.take_along_axis(masks, actions[..., None], axis=2)[..., 0]
        assert chosen_valid.all()
        assert masks[..., 0].all()  # STOP is always valid
        result = env.step(actions)
        assert not result.overridden.any()


@pytest.mark.parametrize("epsilon", [0.0, 0.5, 1.0])
def test_adapter_selectors_never_choose_masked_actions(epsilon: float) -> None:
    env = ParallelEnvBatch(lambda: CueEnv(n_agents=3), num_envs=4)
    assert (env.n_agents, env.n_actions, env.obs_shape, env.state_shape) == (3, 5, (7,), (12,))
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(10):
        scores = rng.random((4, 3, 5))
        scores[..., 4] = 100.0  # the masked action has the best score
        actions, masks = env.choose(scores, epsilon, rng)
        assert (actions != 4).all() and not masks[..., 4].any()
        env.step(actions)  # CueEnv asserts that no masked action arrives


def test_adapter_episodes_rewards_and_reset() -> None:
    env = ParallelEnvBatch(lambda: CueEnv(n_agents=2, length=4), num_envs=3)
    env.reset(seed=0)
    total = np.zeros(3)
    for t in range(4):
        cue = env.observations()[:, :, :4].argmax(-1)
        result = env.step(cue)
        total += result.global_reward
        assert result.truncated.all() == (t == 3) and not result.terminated.any()
    np.testing.assert_allclose(total, 8.0)  # 2 agents x 4 steps
    m = env.episode_metrics()
    np.testing.assert_allclose(m["episode_reward"], 8.0)
    np.testing.assert_allclose(m["episode_length"], 4)
    # Seeds: the same seed gives the same cues.
    env.reset(seed=[5, 5, 6])
    obs = env.observations()
    np.testing.assert_array_equal(obs[0], obs[1])


def test_adapter_on_our_pettingzoo_env_reports_spec_metrics() -> None:
    env = ParallelEnvBatch(lambda: agvmarl.parallel_env("small", max_steps=6), num_envs=2)
    assert env.obs_shape == (2, 9, 9) and env.state_shape == (1, 20, 20)
    env.reset(seed=0)
    for _ in range(6):
        result = env.step(env.choose(np.random.default_rng(0).random((2, 8, 5)))[0])
    assert result.truncated.all()
    m = env.episode_metrics()
    assert {"episode_reward", "deliveries", "collisions"} <= set(m)
