"""An episode is a function of its own seed: played alone or at any place in a batch, the
same seed gives the same trajectory, for every planner and the random policy."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agvmarl.planners import make_planner, planner_names
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.episodes import Policy, RandomPolicy, evaluate

TIGHT = str(Path(__file__).with_name("layouts") / "tight12.txt")
SEED = 5


def _policy(name: str) -> Policy:
    return RandomPolicy() if name == "random" else make_planner(name)


def trajectory(name: str, layout: str, seeds: list[int], steps: int) -> np.ndarray:
    """``(B, steps, 4, N)``: every step's positions, headings, statuses and actions."""
    env = WarehouseBatch(layout, num_envs=len(seeds), config=WarehouseConfig(max_steps=steps))
    env.reset(seed=seeds)
    policy = _policy(name)
    policy.reset(env)
    frames = []
    for _ in range(steps):
        actions, order = policy.act(env)
        frames.append(np.stack([env.pos, env.heading, env.status, actions], axis=1))
        env.step(actions, order=order)
    return np.stack(frames, axis=1)


@pytest.mark.parametrize(
    "name, layout, steps, others",
    [(name, "small", 120, [11, 12]) for name in ("random", *planner_names())]
    # On the tight layout greedy and WHCA* hand gridlocked episodes to PIBT (seed 5 is one
    # of them, seeds 0 and 1 are not, for WHCA*): the rescue is per episode too.
    + [(name, TIGHT, 160, [0, 1]) for name in ("greedy", "whca")],
)
def test_an_episode_depends_on_its_own_seed_only(
    name: str, layout: str, steps: int, others: list[int]
) -> None:
    alone = trajectory(name, layout, [SEED], steps)[0]
    for place in range(3):
        seeds = list(others)
        seeds.insert(place, SEED)
        batch = trajectory(name, layout, seeds, steps)
        np.testing.assert_array_equal(batch[place], alone, err_msg=f"place {place}")


@pytest.mark.parametrize("name", ["random", *planner_names()])
def test_an_episode_has_the_same_metrics_whatever_the_batch(name: str) -> None:
    config = WarehouseConfig(max_steps=80)
    alone = evaluate(_policy(name), "small", 1, [SEED], config).with_policy_metrics().episodes[0]
    for episodes in (2, 3):
        first = SEED - episodes + 1  # seed SEED comes last
        batch = evaluate(_policy(name), "small", episodes, first, config)
        np.testing.assert_equal(batch.with_policy_metrics().episodes[-1], alone)


def test_the_policy_seed_changes_the_draws() -> None:
    a = trajectory("random", "small", [SEED], 30)
    env = WarehouseBatch("small", config=WarehouseConfig(max_steps=30))
    env.reset(seed=SEED)
    other = RandomPolicy(1)
    actions = []
    for _ in range(30):
        act, _ = other.act(env)
        actions.append(act)
        env.step(act)
    assert not np.array_equal(np.stack(actions, axis=1)[0], a[0, :, 3])
