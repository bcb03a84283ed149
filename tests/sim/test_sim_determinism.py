"""Same seed and same actions give the same trajectory, batched or single (SPEC §7)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import layouts
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.layout import Layout


def _picture(core: WarehouseBatch, b: int) -> dict[str, np.ndarray]:
    return {
        "pos": core.pos[b].copy(),
        "heading": core.heading[b].copy(),
        "status": core.status[b].copy(),
        "target": core.target[b].copy(),
        "loaded": core.loaded[b].copy(),
        "order": core.order[b].copy(),
        "shelves": core.shelf_cells(b).copy(),
        "t": np.array(core.t[b]),
        "obs": core.observations()[b],
        "state": core.state()[b],
        "mask": core.state_mask()[b],
    }


def _assert_same(a: dict, b: dict, where: str) -> None:
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=f"{where}: {key} differs")


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layout=layouts(), seed=st.integers(0, 2**31 - 8))
def test_batch_equals_single_environments(layout: Layout, seed: int) -> None:
    """B=5 with seeds s..s+4 and five single environments, under the same actions, including
    a truncation and the next episode (reset() without a seed)."""
    B = 5
    batch = WarehouseBatch(layout, num_envs=B, max_steps=12, pick_steps=1)
    singles = [WarehouseBatch(layout, num_envs=1, max_steps=12, pick_steps=1) for _ in range(B)]
    batch.reset(seed=seed)
    for b, single in enumerate(singles):
        single.reset(seed=seed + b)
    rng = np.random.default_rng(seed)
    for step in range(30):
        for b, single in enumerate(singles):
            _assert_same(_picture(batch, b), _picture(single, 0), f"step {step}, env {b}")
        actions = rng.integers(0, 5, size=(B, batch.n_agents))
        result = batch.step(actions)
        for b, single in enumerate(singles):
            r = single.step(actions[b : b + 1])
            np.testing.assert_array_equal(result.rewards[b], r.rewards[0])
            np.testing.assert_array_equal(result.overridden[b], r.overridden[0])
            assert result.truncated[b] == r.truncated[0]
        if result.truncated.all():
            m = batch.episode_metrics()
            for b, single in enumerate(singles):
                ms = single.episode_metrics()
                for key in m:
                    np.testing.assert_array_equal(m[key][b], ms[key][0], err_msg=key)
            batch.reset()
            for single in singles:
                single.reset()


@pytest.mark.parametrize("layout", ["small", "large"])
def test_same_seed_same_trajectory(layout: str) -> None:
    def trajectory(seed: int) -> list[tuple]:
        core = WarehouseBatch(layout, num_envs=2, max_steps=40)
        core.reset(seed=seed)
        rng = np.random.default_rng(123)
        out = []
        for _ in range(40):
            actions, _ = core.choose(rng.random((2, core.n_agents, 5)))
            r = core.step(actions)
            out.append(
                (
                    core.pos.tobytes(),
                    core.heading.tobytes(),
                    core.target.tobytes(),
                    r.rewards.tobytes(),
                )
            )
        return out

    assert trajectory(7) == trajectory(7)
    assert trajectory(7) != trajectory(8)


def test_epsilon_exploration_is_reproducible() -> None:
    def actions(seed: int) -> list[bytes]:
        core = WarehouseBatch("small", num_envs=1, max_steps=20)
        core.reset(seed=seed)
        out = []
        for _ in range(20):
            a, _ = core.choose(np.zeros((1, core.n_agents, 5)), epsilon=0.5)
            core.step(a)
            out.append(a.tobytes())
        return out

    assert actions(3) == actions(3)
    assert actions(3) != actions(4)


def test_epsilon_exploration_of_a_batch_equals_single_environments() -> None:
    # Without a generator, exploration is counter-based: environment b of a batch explores
    # exactly as a single environment of its seed, wherever it stands in the batch.
    B, steps = 3, 30
    batch = WarehouseBatch("small", num_envs=B, max_steps=steps)
    batch.reset(seed=11)
    singles = [WarehouseBatch("small", num_envs=1, max_steps=steps) for _ in range(B)]
    for b, single in enumerate(singles):
        single.reset(seed=11 + b)
    scores = np.zeros((B, batch.n_agents, 5))
    explored = 0
    for _ in range(steps):
        a, _ = batch.choose(scores, epsilon=0.5)
        explored += int((a != 0).sum())  # all-zero scores pick STOP unless exploring
        for b, single in enumerate(singles):
            s, _ = single.choose(scores[b : b + 1], epsilon=0.5)
            np.testing.assert_array_equal(s[0], a[b])
            single.step(s)
        batch.step(a)
    assert explored > 0


def test_reset_seed_forms() -> None:
    core = WarehouseBatch("small", num_envs=3)
    core.reset(seed=[10, 11, 12])
    a = core.pos.copy()
    core.reset(seed=10)
    np.testing.assert_array_equal(core.pos, a)
    single = WarehouseBatch("small", num_envs=1)
    single.reset(seed=11)
    np.testing.assert_array_equal(single.pos[0], a[1])
    with pytest.raises(ValueError):
        core.reset(seed=[1, 2])
