"""WarehouseBatch.state_dict / load_state_dict: the dynamic state as arrays and plain data,
which a batch built with the same layout and options continues from exactly."""

from __future__ import annotations

import numpy as np
import pytest

from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.layout import Layout, load_layout, parse_layout

OPTIONS = [
    {},
    {"observation": "shortest", "reward": "shortest", "state": "rich"},
    {"idle": "return", "station_capacity": 1, "agent_order": "fixed", "reward": "delivery"},
    {"observation": "priority", "agent_order": "leaders-oldest"},
]


def _run(env: WarehouseBatch, steps: int, seed: int) -> list[object]:
    """What the environment shows over ``steps`` random steps (crossing resets)."""
    rng = np.random.default_rng(seed)
    seen: list[object] = []
    for _ in range(steps):
        seen += [env.observations().copy(), env.state(), env.state_mask()]
        actions, _ = env.choose(rng.random((env.num_envs, env.n_agents, 5)), epsilon=0.2, rng=rng)
        result = env.step(actions)
        seen += [result.rewards, result.overridden, env.stalled_steps().copy()]
        if env.t[0] >= env.config.max_steps:
            env.reset()
    # The environment's own exploration generator, and the metrics.
    actions, _ = env.choose(np.zeros((env.num_envs, env.n_agents, 5)), epsilon=0.5)
    seen.append(actions)
    seen += list(env.episode_metrics().values())
    return seen


def _same(a: list[object], b: list[object]) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x, y, equal_nan=True)  # type: ignore[arg-type]
        for x, y in zip(a, b, strict=True)
    )


@pytest.mark.parametrize("layout", ["small", "large"])
@pytest.mark.parametrize("options", OPTIONS)
def test_a_restored_batch_continues_identically_through_resets(
    layout: str, options: dict[str, object]
) -> None:
    env = WarehouseBatch(layout, num_envs=3, max_steps=30, **options)
    env.reset(seed=5)
    _run(env, 20, seed=1)  # shelves lifted, AGVs moved: the planes are not the reset ones
    state = env.state_dict()
    other = WarehouseBatch(layout, num_envs=3, max_steps=30, **options)
    other.reset(seed=77)
    _run(other, 7, seed=3)  # a different state (and caches) before loading
    other.load_state_dict(state)
    expected = _run(env, 50, seed=2)
    assert _same(_run(other, 50, seed=2), expected)


def test_the_state_is_arrays_and_plain_data() -> None:
    env = WarehouseBatch("small", num_envs=2)
    env.reset(seed=2**63 - 1 - 1)  # seeds near the top of uint64's int64 range stay exact

    def plain(value: object) -> bool:
        if isinstance(value, dict):
            return all(isinstance(k, str) and plain(v) for k, v in value.items())
        if isinstance(value, list):
            return all(plain(v) for v in value)
        return isinstance(value, np.ndarray | int | float | str | bool | type(None))

    state = env.state_dict()
    assert plain(state)
    assert state["arrays"]["seeds"].dtype == np.uint64
    assert int(state["arrays"]["seeds"][1]) == 2**63 - 1


def _one_shelf_less() -> Layout:
    """``small`` with one shelf fewer: the same sizes, other cells."""
    text = load_layout("small").to_text()
    return parse_layout(text.replace("s", "o", 1), "small, one shelf less")


def test_a_state_of_another_batch_is_refused_and_changes_nothing() -> None:
    env = WarehouseBatch("small", num_envs=2, max_steps=30)
    env.reset(seed=1)
    _run(env, 5, seed=0)
    for other, key in [
        (WarehouseBatch(_one_shelf_less(), num_envs=2, max_steps=30), "layout_sha256"),
        (WarehouseBatch("small", num_envs=3, max_steps=30), "num_envs"),
        (WarehouseBatch("small", num_envs=2, max_steps=31), "config"),
    ]:
        before = other.state_dict()
        with pytest.raises(ValueError, match=key):
            other.load_state_dict(env.state_dict())
        after = other.state_dict()
        assert all(np.array_equal(before["arrays"][k], v) for k, v in after["arrays"].items())
    same = WarehouseBatch("small", num_envs=2, max_steps=30)
    bad = env.state_dict()
    bad["arrays"]["pos"] = bad["arrays"]["pos"].astype(np.int32)
    with pytest.raises(ValueError, match="pos is not a int64 array"):
        same.load_state_dict(bad)
    del bad["arrays"]["visits"]
    with pytest.raises(ValueError, match="arrays"):
        same.load_state_dict(bad)


def test_stalled_steps_survive_a_state_dict_and_old_dicts_load() -> None:
    env = WarehouseBatch("small", num_envs=2)
    env.reset(seed=3)
    for _ in range(6):
        env.step(np.zeros((2, env.n_agents), dtype=np.int64))  # everybody stops
    assert (env.stalled_steps() == 6).all()  # every AGV has a task: all wait
    saved = env.state_dict()
    other = WarehouseBatch("small", num_envs=2)
    other.load_state_dict(saved)
    np.testing.assert_array_equal(other.stalled_steps(), env.stalled_steps())
    # A dict from before stalled_steps() counted progress: the closest distance is the
    # present one, so the next stop counts 1 more.
    before_progress = {k: v for k, v in saved.items() if k != "closest"}
    other.load_state_dict(before_progress)
    np.testing.assert_array_equal(other.stalled_steps(), env.stalled_steps())
    other.step(np.zeros((2, env.n_agents), dtype=np.int64))
    assert (other.stalled_steps() == 7).all()
    old = {k: v for k, v in saved.items() if k not in ("stalled", "closest")}  # before both
    other.load_state_dict(old)
    assert (other.stalled_steps() == 0).all()
    with pytest.raises(ValueError, match="stalled"):
        other.load_state_dict({**saved, "stalled": np.zeros((3, 3), dtype=np.int64)})
    with pytest.raises(ValueError, match="closest is not a float32"):
        other.load_state_dict({**saved, "closest": np.zeros((2, env.n_agents), dtype=np.int64)})
    with pytest.raises(ValueError):
        env.stalled_steps()[0, 0] = 1  # read-only
