"""A pickled (checkpointed) warehouse must go on exactly like the original."""

from __future__ import annotations

import copy
import pickle

import numpy as np

from agvmarl.sim.core import WarehouseBatch


def _run(env: WarehouseBatch, steps: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    seen = []
    for _ in range(steps):
        seen.append(env.observations().copy())
        actions, _ = env.choose(rng.random((env.num_envs, env.n_agents, 5)), epsilon=0.2, rng=rng)
        env.step(actions)
        if env.t[0] >= env.config.max_steps:
            env.reset()
    seen.append(env.observations().copy())
    return seen


def test_unpickled_env_continues_identically_through_resets() -> None:
    env = WarehouseBatch("small", num_envs=3, max_steps=40)
    env.reset(seed=5)
    _run(env, 25, seed=1)  # shelves lifted, AGVs moved: the planes are not the reset ones
    clone = pickle.loads(pickle.dumps(env))
    deep = copy.deepcopy(env)
    expected = _run(env, 60, seed=2)  # crosses a reset
    for other in (clone, deep):
        got = _run(other, 60, seed=2)
        assert all(np.array_equal(a, b) for a, b in zip(expected, got, strict=True))
        assert np.array_equal(other.pos, env.pos)


def test_pickle_does_not_store_the_overlapping_row_view() -> None:
    env = WarehouseBatch("large", num_envs=16)
    size = len(pickle.dumps(env))
    assert size < 3 * env.observer._src.nbytes + 2_000_000
