"""The learners' greedy policy in the shared evaluation loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agvmarl.errors import ConfigError
from agvmarl.learn.config import resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.learn.learner import build_agent
from agvmarl.learn.policy import LearnedPolicy
from agvmarl.sim.episodes import evaluate

from .conftest import TINY


def test_snapshots_sharing_one_batch_score_like_separate_evaluations() -> None:
    """The trainer evaluates K snapshots in one batch; each must get its own results."""
    cfg = resolve_config("iql", overrides={**TINY, "env": {"max_steps": 25}})
    spec = env_factory(cfg.layout, cfg.env)
    probe = spec.make(1)
    agents = []
    for seed in (1, 2):
        torch.manual_seed(seed)
        agents.append(build_agent(cfg, tuple(probe.obs_shape), probe.n_agents, probe.n_actions))
    together = evaluate(LearnedPolicy(agents), spec.make, 4, [10, 11, 10, 11])
    alone = [evaluate(LearnedPolicy(a), spec.make, 2, [10, 11]).episodes for a in agents]
    np.testing.assert_equal(together.episodes, alone[0] + alone[1])
    # Same episodes, other network: the slices really are played by different networks.
    assert [e["episode_reward"] for e in alone[0]] != [e["episode_reward"] for e in alone[1]]


def _indifferent_agent(cfg, probe):  # type: ignore[no-untyped-def]
    """A network whose scores are all 0: its argmax is STOP (the first action) for ever."""
    agent = build_agent(cfg, tuple(probe.obs_shape), probe.n_agents, probe.n_actions)
    with torch.no_grad():
        for parameter in agent.parameters():
            parameter.zero_()
    return agent


def _play(policy: LearnedPolicy, env, steps: int) -> int:  # type: ignore[no-untyped-def]
    """Moves made in ``steps`` steps of ``env`` (reset with seed 10)."""
    env.reset(seed=10)
    policy.reset(env)
    moves = 0
    for _ in range(steps):
        before = env.pos.copy()
        actions, _ = policy.act(env)
        env.step(actions)
        moves += int((env.pos != before).sum())
    return moves


def test_unstick_samples_for_agents_that_stood_still() -> None:
    cfg = resolve_config("iql", overrides={**TINY, "env": {"max_steps": 40}})
    spec = env_factory(cfg.layout, cfg.env)
    env = spec.make(2)
    agent = _indifferent_agent(cfg, env)
    assert _play(LearnedPolicy(agent), env, 12) == 0  # greedy: STOP for ever
    unstuck = _play(LearnedPolicy(agent, unstick_after=2), env, 12)
    assert unstuck > 0
    # Reproducible, and environment b plays as it would alone (counter-based noise).
    assert _play(LearnedPolicy(agent, unstick_after=2), env, 12) == unstuck
    alone = evaluate(LearnedPolicy(agent, unstick_after=2), spec.make, 1, [11])
    batch = evaluate(LearnedPolicy(agent, unstick_after=2), spec.make, 3, [10, 11, 12])
    np.testing.assert_equal(alone.episodes[0], batch.episodes[1])
    with pytest.raises(ConfigError, match="unstick_after"):
        LearnedPolicy(agent, unstick_after=True)  # type: ignore[arg-type]
    assert LearnedPolicy(agent, unstick_after=np.int64(3)).unstick_after == 3


def test_unstick_needs_an_environment_that_reports_stalled_agents() -> None:
    from agvmarl.learn.envs import ParallelEnvBatch

    from .toyenv import CueEnv

    env = ParallelEnvBatch(lambda: CueEnv(n_agents=2), num_envs=2)
    cfg = resolve_config("iql", overrides=TINY)
    agent = build_agent(cfg, tuple(env.obs_shape), env.n_agents, env.n_actions)
    LearnedPolicy(agent).reset(env)  # greedy needs nothing more
    with pytest.raises(ConfigError, match="stalled_steps"):
        LearnedPolicy(agent, unstick_after=2).reset(env)
    with pytest.raises(ConfigError, match="unstick_after"):
        LearnedPolicy(agent, unstick_after=-1)
