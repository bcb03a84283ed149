"""WarehouseBatch.stalled_steps(): steps since an AGV last came closer to its target than
ever on its leg, checked against a reference written from the public state alone."""

from __future__ import annotations

import numpy as np
import pytest

from agvmarl.sim.core import WarehouseBatch


def _manhattan(env: WarehouseBatch) -> np.ndarray:
    """``(B, N)`` Manhattan distance of each AGV to its target (-1 without one)."""
    r, c = env.layout.rc(env.pos)
    tr, tc = env.layout.rc(np.maximum(env.target, 0))
    return np.where(env.target >= 0, np.abs(r - tr) + np.abs(c - tc), -1)


@pytest.mark.parametrize("options", [{}, {"idle": "return", "agent_order": "leaders"}])
def test_stalled_steps_count_steps_without_a_new_closest_distance(options: dict) -> None:
    env = WarehouseBatch("small", num_envs=3, **options)
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    count = np.zeros((3, env.n_agents), dtype=np.int64)
    closest = _manhattan(env)
    moved_while_stalled = 0
    for _ in range(300):
        leg = (env.target.copy(), env.status.copy())
        pos = env.pos.copy()
        # Mostly random moves: AGVs wander, wait and go back and forth.
        actions, _ = env.choose(rng.random((3, env.n_agents, 5)), epsilon=0.7, rng=rng)
        env.step(actions)
        d = _manhattan(env)
        # Before the task cycle moved on, the AGV was measured against its old target; the
        # same target on the same leg is measured the same way now.
        same_leg = (env.target == leg[0]) & (env.status == leg[1])
        has_target = leg[0] >= 0
        closer = same_leg & (d < closest)
        count = np.where(~same_leg | ~has_target | closer, 0, count + 1)
        closest = np.where(~same_leg | closer, d, closest)
        np.testing.assert_array_equal(env.stalled_steps(), count)
        moved_while_stalled += int(((env.pos != pos) & (count > 0)).sum())
    assert count.max() >= 5  # the reference saw long stalls ...
    assert moved_while_stalled > 0  # ... and AGVs that moved without getting closer
