"""The learners' greedy policy in the shared evaluation loop."""

from __future__ import annotations

import numpy as np
import torch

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
