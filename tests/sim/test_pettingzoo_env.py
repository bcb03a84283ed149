"""The PettingZoo environments: conformance tests and the behaviour documented in
agvmarl/pettingzoo_env.py."""

from __future__ import annotations

import re
import subprocess
import sys
import warnings
from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, seed_test
from simcheck import STOP, Grid, expected_rewards, reference_masks, snap

import agvmarl
from agvmarl.errors import ConfigError
from agvmarl.pettingzoo_env import (
    AGENT_INFO_KEYS,
    EPISODE_INFO_KEYS,
    WarehouseAECEnv,
    WarehouseParallelEnv,
    env,
    parallel_env,
)
from agvmarl.sim.core import SCALAR_METRICS

# Dict observations with an action mask are PettingZoo's own recommended form; its checker
# still prints these two generic hints for them.
EXPECTED_HINTS = (
    "Observation is not a NumPy array",
    "Observation space for each agent probably should be",
)


def _no_unexpected_warnings(caught: list) -> None:
    other = [str(w.message) for w in caught if not str(w.message).startswith(EXPECTED_HINTS)]
    assert not other, other


@pytest.mark.parametrize("layout", ["small", "large"])
def test_parallel_api(layout: str) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(parallel_env(layout, seed=0, max_steps=60), num_cycles=100)
    _no_unexpected_warnings(caught)


@pytest.mark.parametrize("layout", ["small", "large"])
def test_aec_api(layout: str) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        api_test(env(layout, seed=0, max_steps=30, render_mode="rgb_array"), num_cycles=60)
    _no_unexpected_warnings(caught)


def test_seed_tests() -> None:
    # Long enough to reach truncation, so the end-of-episode infos are compared too.
    parallel_seed_test(lambda: parallel_env("small", max_steps=40), num_cycles=50)
    seed_test(lambda: env("small", max_steps=25), num_cycles=30)


def test_import_agvmarl_is_cheap_and_exports_factories() -> None:
    assert agvmarl.parallel_env is parallel_env
    assert agvmarl.env is env
    code = (
        "import sys, agvmarl; heavy = {'torch', 'pettingzoo', 'gymnasium'} & set(sys.modules);"
        " assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------------- parallel
def test_parallel_spaces_and_reset() -> None:
    e = parallel_env("large", seed=3)
    assert e.possible_agents == [f"agv_{i}" for i in range(14)]
    space = e.observation_space("agv_0")
    assert isinstance(space, spaces.Dict)
    assert space["observation"].shape == (2, 9, 9) and space["observation"].dtype == np.float32
    assert space["action_mask"].shape == (5,) and space["action_mask"].dtype == np.int8
    assert e.action_space("agv_3") == spaces.Discrete(5)
    assert e.state_space.shape == (1, 20, 20)
    obs, infos = e.reset()
    assert e.agents == e.possible_agents
    core = e.unwrapped.core
    np.testing.assert_array_equal(obs["agv_5"]["observation"], core.observations()[0, 5])
    np.testing.assert_array_equal(obs["agv_5"]["action_mask"], core.state_mask()[0, 5])
    np.testing.assert_array_equal(e.state(), core.state()[0])
    assert list(infos["agv_0"]) == [
        "position",
        "heading",
        "status",
        "loaded",
        "target",
        "overridden",
        "episode_reward",
        "deliveries",
        "avg_path_length",
        "path_optimality",
        "idle_fraction",
        "overridden_actions",
        "collisions",
        "episode_length",
    ]
    # seed in the factory = seed of the first reset
    core2 = parallel_env("large", seed=3)
    core2.reset()
    np.testing.assert_array_equal(core2.unwrapped.core.pos, core.pos)


def test_parallel_step_rewards_infos_and_truncation() -> None:
    e = parallel_env("small", seed=1, max_steps=30, pick_steps=1)
    obs, infos = e.reset()
    core = e.unwrapped.core
    grid = Grid(core)
    rng = np.random.default_rng(0)
    total = dict.fromkeys(e.possible_agents, 0.0)
    for t in range(1, 31):
        before = snap(core)
        actions = {a: int(rng.integers(0, 5)) for a in e.agents}  # masks ignored on purpose
        acts = [actions[a] for a in e.possible_agents]
        masks, final = reference_masks(grid, before, acts)
        obs, rewards, terms, truncs, infos = e.step(actions)
        after = snap(core)
        assert after.pos == final
        np.testing.assert_allclose(
            [rewards[a] for a in e.possible_agents], expected_rewards(before, after), atol=1e-6
        )
        for i, a in enumerate(e.possible_agents):
            total[a] += rewards[a]
            assert infos[a]["overridden"] == (acts[i] != STOP and not masks[i][acts[i]])
            assert infos[a]["position"] == after.pos[i]
            assert not terms[a]
            assert truncs[a] == (t == 30)
        if t < 30:
            assert e.agents == e.possible_agents
    assert e.agents == []
    ep = infos["agv_0"]
    m = core.episode_metrics()
    assert ep["episode_length"] == 30 and ep["deliveries"] == m["deliveries"][0]
    assert ep["episode_reward"] == pytest.approx(sum(total.values()), abs=1e-5)
    assert ep["collisions"] == 0
    with pytest.raises(RuntimeError):
        e.step({})
    e.reset()
    assert e.agents == e.possible_agents


def _check_infos(infos: dict[str, dict], core: Any) -> None:
    """Every agent's info: the fixed keys, numbers only, equal to the core's state and to its
    episode metrics so far (NaN path metrics as 0.0)."""
    rows, cols = core.rc(core.pos[0])
    target_rows, target_cols = core.rc(core.target[0])
    metrics = core.episode_metrics()
    assert infos
    for agent, info in infos.items():
        i = int(agent.removeprefix("agv_"))
        assert tuple(info) == AGENT_INFO_KEYS + EPISODE_INFO_KEYS
        assert info["position"] == (rows[i], cols[i])
        assert info["target"] == (target_rows[i], target_cols[i])
        assert type(info["heading"]) is int and info["heading"] == core.heading[0, i]
        assert type(info["status"]) is int and info["status"] == core.status[0, i]
        assert type(info["loaded"]) is bool and info["loaded"] == core.loaded[0, i]
        assert type(info["overridden"]) is bool
        for key in SCALAR_METRICS:
            expected = float(np.nan_to_num(metrics[key][0], nan=0.0))
            assert type(info[key]) is float and info[key] == expected, key
        assert type(info["episode_length"]) is int and info["episode_length"] == core.t[0]
        numbers = np.array([np.asarray(v, dtype=np.float64).sum() for v in info.values()])
        assert np.isfinite(numbers).all()


def test_infos_are_numbers_with_the_same_keys_at_every_step() -> None:
    # What TorchRL's PettingZooWrapper needs (tests/test_ecosystem_torchrl.py). With one task
    # slot per station some AGVs wait without a target, and the first leg ends after a while.
    e = parallel_env("small", seed=4, max_steps=40, station_capacity=1)
    obs, infos = e.reset()
    core = e.unwrapped.core
    rng = np.random.default_rng(0)
    seen = {"no target": False, "no leg yet": False, "a leg": False}
    while True:
        _check_infos(infos, core)
        first = infos["agv_0"]
        seen["no target"] |= any(info["target"] == (-1, -1) for info in infos.values())
        seen["no leg yet"] |= first["path_optimality"] == 0.0 and core.t[0] > 0
        seen["a leg"] |= first["path_optimality"] > 0.0
        if not e.agents:
            break
        actions = {a: int(rng.choice(np.flatnonzero(obs[a]["action_mask"]))) for a in e.agents}
        obs, _, _, _, infos = e.step(actions)
    assert all(seen.values()), seen
    assert first["episode_length"] == 40
    aec = env("small", seed=4, max_steps=6)
    aec.reset()
    for _ in aec.agent_iter():
        _check_infos(aec.infos, aec.unwrapped.core)
        obs, _, _, trunc, _ = aec.last()
        aec.step(None if trunc else int(np.flatnonzero(obs["action_mask"])[0]))


def test_parallel_missing_agents_stop_and_unknown_agents_fail() -> None:
    e = parallel_env("small", seed=0)
    e.reset()
    before = snap(e.unwrapped.core)
    e.step({})
    assert snap(e.unwrapped.core).pos == before.pos
    with pytest.raises(ValueError, match="unknown"):
        e.step({"robot_9": 1})


@pytest.mark.parametrize("action", [1.7, True, "1", None])
def test_parallel_and_aec_refuse_actions_that_are_not_integers(action: object) -> None:
    e = parallel_env("small", seed=0)
    e.reset()
    with pytest.raises(ValueError, match=f"agv_0: .*{re.escape(repr(action))}"):
        e.step({"agv_0": action})  # 1.7 used to play action 1
    aec = env("small", seed=0)
    aec.reset()
    with pytest.raises(ValueError, match="agv_"):
        aec.step(action)


def test_numpy_integer_actions_are_actions() -> None:
    e = parallel_env("small", seed=0)
    e.reset()
    e.step({"agv_0": np.int64(1), "agv_1": np.array(2)})  # what Discrete.sample() gives
    with pytest.raises(ValueError, match="agv_0: action must be in 0..4, got 7"):
        e.step({"agv_0": 7})


def test_factories_reject_bad_options() -> None:
    for factory in (parallel_env, env):
        with pytest.raises(ConfigError, match="bogus") as info:
            factory("small", bogus=3)
        assert "\n" not in str(info.value)
        with pytest.raises(ConfigError, match="pick_steps"):
            factory("small", pick_steps=-2)
        with pytest.raises(ConfigError, match="render_mode"):
            factory("small", render_mode="human")


def test_options_reach_the_core() -> None:
    e = parallel_env(
        "small",
        n_agents=3,
        agent_order="fixed",
        view_size=5,
        observation="shortest",
        reward="shortest",
    )
    core = e.unwrapped.core
    assert core.n_agents == 3 and core.config.agent_order == "fixed"
    assert e.observation_space("agv_0")["observation"].shape == (2, 5, 5)
    obs, _ = e.reset(seed=0)
    assert e.observation_space("agv_0").contains(obs["agv_0"])


# ---------------------------------------------------------------------- AEC
def test_aec_follows_commit_order_with_true_sequential_masks() -> None:
    aec = env("large", seed=5, max_steps=12)
    aec.reset()
    raw = aec.unwrapped
    assert isinstance(raw, WarehouseAECEnv)
    core = raw.core
    grid = Grid(core)
    rng = np.random.default_rng(0)
    names = raw.possible_agents
    for _ in range(12):
        before = snap(core)
        committed = [STOP] * core.n_agents
        for k, i in enumerate(before.order):
            assert aec.agent_selection == names[i], "AEC must follow core.order"
            obs, reward, term, trunc, info = aec.last()
            ref, _ = reference_masks(grid, before, committed)
            np.testing.assert_array_equal(obs["action_mask"], np.array(ref[i], dtype=np.int8))
            valid = np.flatnonzero(obs["action_mask"])
            # Mostly follow the mask, sometimes push an invalid action (becomes STOP).
            a = int(rng.choice(valid)) if rng.random() < 0.8 else int(rng.integers(0, 5))
            committed[i] = a
            aec.step(a)
            if k < core.n_agents - 1:
                assert core.t[0] == before.t, "no step before the last agent acted"
        masks, final = reference_masks(grid, before, committed)
        after = snap(core)
        assert after.t == before.t + 1 and after.pos == final
        expected = expected_rewards(before, after)
        for i, name in enumerate(names):
            assert aec.rewards[name] == pytest.approx(expected[i], abs=1e-6)
            a = committed[i]
            assert aec.infos[name]["overridden"] == (a != STOP and not masks[i][a])
    # Truncated: every agent is drained with step(None).
    assert all(aec.truncations.values())
    assert aec.infos[names[0]]["episode_length"] == 12
    for _agent in aec.agent_iter():
        assert aec.last()[3]
        aec.step(None)
    assert aec.agents == []


def test_aec_agents_following_their_masks_are_never_overridden() -> None:
    aec = env("small", seed=2, max_steps=40)
    aec.reset()
    for agent in aec.agent_iter():
        obs, reward, term, trunc, info = aec.last()
        if term or trunc:
            aec.step(None)
            continue
        assert not info["overridden"]
        aec.step(aec.action_space(agent).sample(obs["action_mask"]))
    m = aec.unwrapped.core.episode_metrics()
    assert m["overridden_actions"][0] == 0 and m["collisions"][0] == 0


def test_aec_cumulative_rewards() -> None:
    aec = env("small", seed=0, max_steps=5)
    aec.reset()
    raw = aec.unwrapped
    last_rewards = dict.fromkeys(raw.possible_agents, 0.0)
    for agent in aec.agent_iter():
        _, reward, _, trunc, _ = aec.last()
        assert reward == pytest.approx(last_rewards[agent])
        last_rewards[agent] = 0.0
        aec.step(None if trunc else 0)
        for a, r in aec.rewards.items():
            last_rewards[a] += r


def test_aec_rejects_none_for_live_agent_and_bad_actions() -> None:
    aec = env("small", seed=0)
    aec.reset()
    with pytest.raises(ValueError):
        aec.step(None)
    with pytest.raises(ValueError):
        aec.step(7)


def test_render_modes() -> None:
    for cls in (WarehouseParallelEnv, WarehouseAECEnv):
        e = cls("small", seed=0, render_mode="rgb_array")
        e.reset()
        img = e.render()
        assert isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3
        e = cls("small", seed=0, render_mode="ansi")
        e.reset()
        text = e.render()
        assert isinstance(text, str) and "deliveries" in text
        e = cls("small", seed=0)
        e.reset()
        with pytest.warns(UserWarning, match="render_mode"):
            assert e.render() is None
        e.close()
