"""Every registered observation, global state and reward works, and the options select them.

The loops run over OBSERVATIONS, STATES and REWARDS themselves, so a new entry is tested
the moment it is registered.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from agvmarl import parallel_env
from agvmarl.errors import ConfigError
from agvmarl.sim.config import (
    WarehouseConfig,
    as_warehouse_config,
    warehouse_config_from_overrides,
)
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.grid import DISTANCES
from agvmarl.sim.layout import generate_layout
from agvmarl.sim.observe import OBSERVATIONS, STATES
from agvmarl.sim.order import ORDERS
from agvmarl.sim.rewards import REWARDS, Progress
from agvmarl.sim.tasks import PICKING, TO_PSE

B, SEED, STEPS = 3, 40, 80  # STEPS > max_steps: the episode ends and the next one starts
OPTIONS = {"max_steps": 60, "pick_steps": 1}
# Where each action leads in a view (row, col offsets from its centre): STOP, FORWARD,
# RIGHT, LEFT, BACK, the heading being row 0.
_ACTION_CELLS = ((0, 0), (-1, 0), (0, 1), (0, -1), (1, 0))


def _scores(obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``(B, N, 5)`` scores that favour the actions whose cell is nearer the target by the
    observation's distance channel, with a little noise: enough to deliver in an episode."""
    p = obs.shape[-1] // 2
    near = np.stack([-obs[:, :, 1, p + dr, p + dc] for dr, dc in _ACTION_CELLS], axis=2)
    return near + 0.04 * rng.random(near.shape)


def _batch_and_singles(**options: str) -> tuple[WarehouseBatch, list[WarehouseBatch]]:
    batch = WarehouseBatch("small", num_envs=B, **OPTIONS, **options)
    batch.reset(seed=SEED)
    singles = []
    for b in range(B):
        single = WarehouseBatch("small", num_envs=1, **OPTIONS, **options)
        single.reset(seed=SEED + b)
        singles.append(single)
    return batch, singles


def _run(options: dict[str, str], check) -> WarehouseBatch:
    """Random valid actions in a batch and in single environments of the same seeds, through
    a truncation and into the next episode; ``check(batch, singles, result, results)`` after
    every step (``result`` None before the first)."""
    batch, singles = _batch_and_singles(**options)
    rng = np.random.default_rng(0)
    check(batch, singles, None, None)
    for _ in range(STEPS):
        scores = _scores(batch.observations(), rng)
        actions, _ = batch.choose(scores, return_masks=False)
        result = batch.step(actions)
        results = []
        for b, single in enumerate(singles):
            single_actions, _ = single.choose(scores[b : b + 1], return_masks=False)
            np.testing.assert_array_equal(single_actions[0], actions[b])
            results.append(single.step(single_actions))
        check(batch, singles, result, results)
        if result.truncated.all():
            metrics = batch.episode_metrics()
            assert metrics["deliveries"].sum() > 0, "a whole episode delivers something"
            for key in ("episode_reward", "deliveries", "idle_fraction", "collisions"):
                assert np.isfinite(metrics[key]).all(), key
            batch.reset()
            for single in singles:
                single.reset()
    return batch


@pytest.mark.parametrize("name", sorted(OBSERVATIONS))
def test_every_observation(name: str) -> None:
    assert OBSERVATIONS[name].distance in DISTANCES

    def check(batch, singles, result, results) -> None:
        obs = batch.observations()
        assert obs.shape == (B, batch.n_agents, *batch.obs_shape)
        assert obs.dtype == np.float32 and np.isfinite(obs).all()
        high = batch.observer.high()
        assert high.shape == batch.obs_shape
        assert (obs >= 0).all() and (obs <= high).all()
        out = np.full_like(obs, np.nan)
        assert batch.observations(out=out) is out
        np.testing.assert_array_equal(out, obs)
        for b, single in enumerate(singles):
            np.testing.assert_array_equal(single.observations()[0], obs[b], err_msg=f"env {b}")

    batch = _run({"observation": name}, check)
    # A pickled batch (a checkpoint) goes on with the same observations.
    clone = pickle.loads(pickle.dumps(batch))
    actions, _ = batch.choose(np.ones((B, batch.n_agents, 5)))
    batch.step(actions)
    clone.step(actions)
    np.testing.assert_array_equal(clone.observations(), batch.observations())


@pytest.mark.parametrize("name", sorted(ORDERS))
def test_every_commit_order(name: str) -> None:
    def check(batch, singles, result, results) -> None:
        assert (np.sort(batch.order, axis=1) == np.arange(batch.n_agents)).all()
        if result is not None:
            assert not result.overridden.any()  # choose()'s actions are valid as chosen
            assert batch.episode_metrics()["collisions"].sum() == 0
        for b, single in enumerate(singles):
            np.testing.assert_array_equal(single.pos[0], batch.pos[b], err_msg=f"env {b}")

    _run({"agent_order": name}, check)


@pytest.mark.parametrize("name", sorted(STATES))
def test_every_global_state(name: str) -> None:
    def check(batch, singles, result, results) -> None:
        state = batch.state()
        assert state.shape == (B, *batch.state_shape)
        assert batch.state_shape[0] == STATES[name].channels
        assert state.dtype == np.float32 and np.isfinite(state).all()
        assert (state >= 0).all() and (state <= 1).all()
        assert state[:, 0].sum() > 0  # every state has some content
        for b, single in enumerate(singles):
            np.testing.assert_array_equal(single.state()[0], state[b], err_msg=f"env {b}")

    _run({"state": name}, check)


@pytest.mark.parametrize("name", sorted(REWARDS))
def test_every_reward(name: str) -> None:
    assert REWARDS[name].distance in DISTANCES
    total = np.zeros(B)

    def check(batch, singles, result, results) -> None:
        nonlocal total
        if result is None:
            return
        assert result.rewards.shape == (B, batch.n_agents)
        assert result.rewards.dtype == np.float32 and np.isfinite(result.rewards).all()
        assert result.global_reward.shape == (B,) and result.global_reward.dtype == np.float32
        np.testing.assert_allclose(result.global_reward, result.rewards.sum(axis=1), atol=1e-5)
        total += result.global_reward
        np.testing.assert_allclose(batch.episode_metrics()["episode_reward"], total, atol=1e-4)
        for b, r in enumerate(results):
            np.testing.assert_array_equal(r.rewards[0], result.rewards[b], err_msg=f"env {b}")
            np.testing.assert_array_equal(r.global_reward[0], result.global_reward[b])
        if result.truncated.all():
            total[:] = 0.0

    _run({"reward": name}, check)


# ---------------------------------------------------------------------- what each one means
def _same_trajectory(steps: int, **options: str):
    """Yield (env before the step, its StepResult, what it was before) for random valid
    actions on ``small``; rewards never change the trajectory, so any reward gives the same."""
    env = WarehouseBatch("small", num_envs=2, max_steps=steps, pick_steps=1, **options)
    env.reset(seed=7)
    rng = np.random.default_rng(3)
    for _ in range(steps):
        before = {k: getattr(env, k).copy() for k in ("pos", "target", "loaded", "status")}
        actions, _ = env.choose(rng.random((2, env.n_agents, 5)), return_masks=False)
        yield env, env.step(actions), before


def test_delivery_reward_is_the_paper_reward_plus_one_per_delivery() -> None:
    paper = _same_trajectory(200)
    delivery = _same_trajectory(200, reward="delivery")
    delivered_any = False
    for (env, p, before), (_, d, _) in zip(paper, delivery, strict=True):
        delivered = (before["status"] == TO_PSE) & (env.status == PICKING)
        delivered_any |= bool(delivered.any())
        np.testing.assert_allclose(d.rewards - p.rewards, delivered, atol=1e-6)
        np.testing.assert_allclose(
            d.global_reward - p.global_reward, delivered.sum(axis=1), atol=1e-6
        )
    assert delivered_any


def test_shortest_reward_measures_closer_along_shortest_paths() -> None:
    differs = False
    for (env, s, before), (_, p, _) in zip(
        _same_trajectory(150, reward="shortest"), _same_trajectory(150), strict=True
    ):
        N = env.n_agents
        for b in range(2):
            for n in range(N):
                target = int(before["target"][b, n])
                if target < 0:
                    assert s.rewards[b, n] == 0.0
                    continue
                d = env.shortest_distances(target, bool(before["loaded"][b, n]))
                old, new = int(before["pos"][b, n]), int(env.pos[b, n])
                good = new == target or d[new] < d[old]
                assert s.rewards[b, n] == np.float32((1 if good else -1) / N)
        differs |= not np.array_equal(s.rewards, p.rewards)
    assert differs, "on small, shortest-path and Manhattan progress disagree somewhere"


def test_waste_reward_charges_a_stop_one_step_and_a_step_away_two() -> None:
    seen = set()
    for env, w, before in _same_trajectory(150, reward="waste"):
        N = env.n_agents
        for b in range(2):
            for n in range(N):
                target = int(before["target"][b, n])
                if target < 0:
                    assert w.rewards[b, n] == 0.0
                    continue
                d = env.shortest_distances(target, bool(before["loaded"][b, n]))
                old, new = int(before["pos"][b, n]), int(env.pos[b, n])
                wasted = 0 if new == target or d[new] < d[old] else 1 if new == old else 2
                seen.add(wasted)
                assert w.rewards[b, n] == np.float32(-wasted / N)
    assert seen == {0, 1, 2}


@pytest.mark.parametrize("name", ["paper", "shortest"])
def test_observation_distance_channel_at_the_agents_cell(name: str) -> None:
    env = WarehouseBatch("small", num_envs=2, observation=name, max_steps=80)
    env.reset(seed=2)
    rng = np.random.default_rng(1)
    p = env.config.view_size // 2
    cols = env.layout.cols
    for _ in range(80):
        obs = env.observations()
        for b in range(2):
            for n in range(env.n_agents):
                target, pos = int(env.target[b, n]), int(env.pos[b, n])
                if target < 0:
                    assert (obs[b, n, 1] == 0).all()
                    continue
                if name == "paper":
                    d = abs(pos // cols - target // cols) + abs(pos % cols - target % cols)
                else:
                    d = int(env.shortest_distances(target, bool(env.loaded[b, n]))[pos])
                np.testing.assert_allclose(obs[b, n, 1, p, p], d / env.norm, rtol=1e-6)
        env.step(env.choose(rng.random((2, env.n_agents, 5)), return_masks=False)[0])


def test_rich_state_adds_planes_to_the_visits_state() -> None:
    visits = WarehouseBatch("small", num_envs=2, state="visits")
    rich = WarehouseBatch("small", num_envs=2, state="rich")
    for env in (visits, rich):
        env.reset(seed=4)
    np.testing.assert_array_equal(rich.state()[:, :1], visits.state())
    assert rich.state().shape[1] == 5


# ---------------------------------------------------------------------- options
@pytest.mark.parametrize(
    ("key", "registry"),
    [
        ("agent_order", ORDERS),
        ("observation", OBSERVATIONS),
        ("reward", REWARDS),
        ("state", STATES),
    ],
)
def test_option_names_a_registry_entry(key: str, registry: dict) -> None:
    assert getattr(WarehouseConfig(), key) in registry  # the default is registered
    for name in registry:
        assert getattr(warehouse_config_from_overrides([f"env.{key}={name}"]), key) == name
    with pytest.raises(ConfigError) as info:
        as_warehouse_config({key: "nonsense"})
    message = str(info.value)
    assert key in message and all(name in message for name in registry)


def test_a_registered_reward_is_an_option_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    class Stand(Progress):
        """+1/N for every AGV, whatever it does."""

        def signs(self, move):
            return np.ones(move.arrived.shape, dtype=np.int64)

    monkeypatch.setitem(REWARDS, "stand", Stand())
    env = WarehouseBatch("small", 2, config=warehouse_config_from_overrides(["env.reward=stand"]))
    env.reset(seed=0)
    result = env.step(np.zeros((2, env.n_agents), dtype=np.int64))
    np.testing.assert_array_equal(result.global_reward, np.ones(2, dtype=np.float32))


@pytest.mark.parametrize(
    "make",
    [
        lambda: WarehouseBatch("small", distance="shortest"),
        lambda: as_warehouse_config({"distance": "manhattan"}),
        lambda: warehouse_config_from_overrides(["env.distance=shortest"]),
        lambda: parallel_env("small", distance="shortest"),
    ],
    ids=["core", "mapping", "override", "pettingzoo"],
)
def test_distance_option_says_what_replaced_it(make) -> None:
    with pytest.raises(ConfigError) as info:
        make()
    message = str(info.value)
    assert "distance" in message and "replaced" in message and "\n" not in message
    assert "observation=shortest" in message and "reward=shortest" in message


@pytest.mark.parametrize(
    "layout", ["small", generate_layout(block_rows=4, block_cols=4, stations=3, seed=5)]
)
def test_relative_distance_channel_is_each_neighbours_step_difference(layout) -> None:
    """Around the AGV, ``relative`` reads ``0.5 + (d(cell) - d(own cell)) / (4p)`` in steps
    of the shortest-path distance, whatever the warehouse's size; walls and cells off the
    grid read 1.0, and a view without a target is all 0."""
    env = WarehouseBatch(layout, num_envs=2, observation="relative", max_steps=60)
    env.reset(seed=3)
    rng = np.random.default_rng(2)
    p = env.config.view_size // 2
    rows, cols = env.layout.rows, env.layout.cols
    seen_target = 0
    for _ in range(60):
        obs = env.observations()
        for b in range(2):
            for n in range(env.n_agents):
                target, pos = int(env.target[b, n]), int(env.pos[b, n])
                if target < 0:
                    assert (obs[b, n, 1] == 0).all()
                    continue
                seen_target += 1
                d = env.shortest_distances(target, bool(env.loaded[b, n])).astype(np.int64)
                assert obs[b, n, 1, p, p] == 0.5
                expected = []
                r, c = divmod(pos, cols)
                for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    rr, cc = r + dr, c + dc
                    inside = 0 <= rr < rows and 0 <= cc < cols
                    far = not inside or d[rr * cols + cc] >= rows * cols
                    step = 0 if far else d[rr * cols + cc] - d[pos]
                    expected.append(1.0 if far else min(1.0, max(0.0, 0.5 + step / (4 * p))))
                got = [obs[b, n, 1, p + dr, p + dc] for dr, dc in _ACTION_CELLS[1:]]
                np.testing.assert_allclose(sorted(got), sorted(expected), rtol=1e-6)
        env.step(env.choose(rng.random((2, env.n_agents, 5)), return_masks=False)[0])
    assert seen_target > 100
