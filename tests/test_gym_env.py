"""The Gymnasium ids (agvmarl.gym_env): registration, the rware-style multi-agent API, the
episodes of the PettingZoo env, and the way EPyMARL's ``gymma`` environment drives it."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import TimeLimit

import agvmarl
from agvmarl.errors import ConfigError
from agvmarl.gym_env import GYM_IDS, WarehouseGymEnv
from agvmarl.pettingzoo_env import EPISODE_INFO_KEYS, parallel_env

LAYOUTS = Path(agvmarl.__file__).parent / "layouts"


def _run(code: str) -> str:
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=False, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


@pytest.mark.parametrize(
    "imports",
    ["import agvmarl; import gymnasium", "import gymnasium; import agvmarl", "import gymnasium"],
)
def test_the_ids_are_registered_in_either_import_order(imports: str) -> None:
    # Plain ids after both imports; "agvmarl:<id>" has gymnasium.make import agvmarl itself.
    key = "agvmarl:agvmarl/small-v0" if imports == "import gymnasium" else "agvmarl/large-v0"
    code = (
        f"{imports}; import sys\n"
        "ids = sorted(i for i in gymnasium.registry if i.startswith('agvmarl'))\n"
        "heavy = sorted({'pettingzoo', 'torch', 'agvmarl.sim.core'} & set(sys.modules))\n"
        f"env = gymnasium.make({key!r}); print(ids, heavy, env.unwrapped.n_agents)"
    )
    ids = sorted(GYM_IDS) if imports != "import gymnasium" else []
    n = 8 if "small" in key else 14
    # Registering imports neither PettingZoo nor the simulator; making an env does.
    assert _run(code) == f"{ids} [] {n}"


def test_importing_gymnasium_after_agvmarl_leaves_it_untouched() -> None:
    code = (
        "import agvmarl, sys; n = len(sys.meta_path); import gymnasium, gymnasium.spaces\n"
        "print(type(gymnasium.__loader__).__name__, type(gymnasium.__spec__.loader).__name__,"
        " len(sys.meta_path) == n - 1)"
    )
    assert _run(code) == "SourceFileLoader SourceFileLoader True"


def test_spaces_and_reset() -> None:
    env = gymnasium.make("agvmarl/small-v0")
    n = env.unwrapped.n_agents
    assert n == 8
    assert isinstance(env.observation_space, spaces.Tuple) and len(env.observation_space) == n
    for space in env.observation_space:
        assert isinstance(space, spaces.Box)
        assert space.shape == (2 * 9 * 9,) and space.dtype == np.float32
    assert env.action_space == spaces.Tuple([spaces.Discrete(5)] * n)
    obs, info = env.reset(seed=0)
    assert isinstance(obs, tuple) and len(obs) == n and info == {}
    assert all(o.dtype == np.float32 and o.shape == (162,) for o in obs)
    assert obs in env.observation_space
    masks = env.unwrapped.action_masks()
    assert masks.shape == (n, 5) and masks.dtype == bool and masks[:, 0].all()  # STOP is valid
    assert env.unwrapped.state().shape == parallel_env("small").state_space.shape


def test_layout_file_and_options_reach_the_warehouse() -> None:
    env = gymnasium.make(
        "agvmarl/warehouse-v0", layout=str(LAYOUTS / "large.txt"), max_steps=3, view_size=7
    )
    assert env.unwrapped.n_agents == 14
    assert env.observation_space[0].shape == (2 * 7 * 7,)
    env.reset(seed=1)
    truncated = [env.step([0] * 14)[3] for _ in range(3)]
    assert truncated == [False, False, True]
    assert gymnasium.make("agvmarl/warehouse-v0").unwrapped.n_agents == 8  # small by default
    with pytest.raises(ConfigError, match="unknown warehouse option"):
        gymnasium.make("agvmarl/small-v0", max_step=3)


def test_it_plays_the_pettingzoo_envs_episodes() -> None:
    gym_env = WarehouseGymEnv("small", max_steps=30)
    pz_env = parallel_env("small", max_steps=30)
    obs, _ = gym_env.reset(seed=5)
    pz_obs, _ = pz_env.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(30):
        for i, agent in enumerate(pz_env.possible_agents):
            np.testing.assert_array_equal(obs[i], pz_obs[agent]["observation"].reshape(-1))
            np.testing.assert_array_equal(
                gym_env.action_masks()[i], pz_obs[agent]["action_mask"] > 0
            )
        actions = rng.integers(0, 5, size=gym_env.n_agents)  # invalid ones become STOP
        obs, rewards, terminated, truncated, info = gym_env.step(actions)
        pz_obs, pz_rewards, _, pz_trunc, pz_infos = pz_env.step(
            {a: int(actions[i]) for i, a in enumerate(pz_env.possible_agents)}
        )
        assert rewards == [pz_rewards[a] for a in pz_env.possible_agents]
        assert terminated is False and truncated == pz_trunc["agv_0"]
    episode = {k: pz_infos["agv_0"][k] for k in EPISODE_INFO_KEYS}
    assert info == {**episode, "episode_limit": True}
    assert all(type(v) in (int, float, bool) for v in info.values())


def test_reset_seeds_like_gymnasium() -> None:
    env = gymnasium.make("agvmarl/small-v0", max_steps=5)

    def episode(seed: int | None) -> list[np.ndarray]:
        obs, _ = env.reset(seed=seed)
        out = [np.concatenate(obs)]
        for t in range(5):
            out.append(np.concatenate(env.step([(t + i) % 5 for i in range(8)])[0]))
        return out

    first, second = episode(3), episode(None)
    again = episode(3)
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    assert not all(np.array_equal(a, b) for a, b in zip(first, second, strict=True))


def test_bad_actions_and_order() -> None:
    env = WarehouseGymEnv("small", max_steps=1)
    with pytest.raises(RuntimeError, match="reset"):
        env.action_masks()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="expected 8 actions"):
        env.step([0] * 7)
    with pytest.raises(TypeError, match="sequence of 8 ints"):
        env.step(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="agv_2"):
        env.step([0, 0, 7, 0, 0, 0, 0, 0])
    assert env.step(np.zeros(8, dtype=np.int64))[3] is True
    with pytest.raises(RuntimeError, match="reset"):
        env.step([0] * 8)  # the episode is over


def test_gymnasium_check_env() -> None:
    env = gymnasium.make("agvmarl/small-v0", max_steps=20)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    # A list of rewards, one per agent, is the multi-agent convention (rware's too).
    other = [str(w.message) for w in caught if "reward returned by `step()`" not in str(w.message)]
    assert other == []


def test_render_and_metadata_are_the_pettingzoo_envs() -> None:
    pz_metadata = parallel_env("small").metadata
    for key in ("render_modes", "render_fps"):
        assert list(np.atleast_1d(WarehouseGymEnv.metadata[key])) == list(
            np.atleast_1d(pz_metadata[key])
        )
    env = gymnasium.make("agvmarl/small-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.ndim == 3 and frame.dtype == np.uint8
    text = gymnasium.make("agvmarl/small-v0", render_mode="ansi")
    text.reset(seed=0)
    assert isinstance(text.render(), str)


# ------------------------------------------------------------------- EPyMARL's gymma
class Gymma:
    """What EPyMARL's ``src/envs/gymma.py`` (uoe-agents/epymarl) does with a Gymnasium id,
    restated for the test: ``gym.make(key, **kwargs)`` under a TimeLimit, each agent's
    observation flattened and zero-padded to the longest, the state the concatenated
    observations (or ``unwrapped.state_size`` if the env has one), every action available,
    rewards summed when ``common_reward``, a list of dones reduced with ``all``."""

    def __init__(self, key: str, time_limit: int, seed: int, **kwargs: Any) -> None:
        env = gymnasium.make(key, **kwargs)
        self.env = TimeLimit(env, max_episode_steps=time_limit)
        self.n_agents = self.env.unwrapped.n_agents
        self.episode_limit = time_limit
        self.obs_size = max(spaces.flatdim(s) for s in self.env.observation_space)
        self.n_actions = max(s.n for s in self.env.action_space)
        try:
            self.env.unwrapped.seed(seed)
        except AttributeError:
            self.env.reset(seed=seed)

    def _flat(self, obs: tuple) -> list[np.ndarray]:
        flat = [spaces.flatten(s, o) for s, o in zip(self.env.observation_space, obs, strict=True)]
        return [np.pad(o, (0, self.obs_size - len(o))) for o in flat]

    def reset(self) -> None:
        obs, _ = self.env.reset()
        self.obs = self._flat(obs)

    def state_size(self) -> int:
        return getattr(self.env.unwrapped, "state_size", self.n_agents * self.obs_size)

    def state(self) -> np.ndarray:
        return np.concatenate(self.obs).astype(np.float32)

    def avail_actions(self) -> list[list[int]]:
        return [[1] * s.n + [0] * (self.n_actions - s.n) for s in self.env.action_space]

    def step(self, actions: np.ndarray) -> tuple[float, bool, bool, dict]:
        obs, reward, done, truncated, info = self.env.step([int(a) for a in actions])
        self.obs = self._flat(obs)
        if isinstance(done, list | tuple):
            done = all(done)
        return float(sum(reward)), done, truncated, info


@pytest.mark.parametrize("key", ["agvmarl:agvmarl/small-v0", "agvmarl:agvmarl/large-v0"])
def test_epymarl_gymma_drives_it(key: str) -> None:
    max_steps = 40
    env = Gymma(key, time_limit=max_steps, seed=7, max_steps=max_steps)
    info_shape = {"n_agents": env.n_agents, "obs_shape": env.obs_size, "n_actions": 5}
    assert info_shape == {"n_agents": 8 if "small" in key else 14, "obs_shape": 162, "n_actions": 5}
    rng = np.random.default_rng(1)
    stats: dict[str, float] = {}
    for _ in range(2):
        env.reset()
        t, episode_return, terminated = 0, 0.0, False
        while not terminated:
            assert env.state().shape == (env.state_size(),)
            assert env.avail_actions() == [[1] * 5] * env.n_agents
            # A policy that uses the env's own masks (EPyMARL's gymma offers every action).
            masks = env.env.unwrapped.action_masks()
            actions = np.array([rng.choice(np.flatnonzero(m)) for m in masks])
            reward, done, truncated, info = env.step(actions)
            terminated = done or truncated
            t += 1
            episode_return += reward
            # The runner stores "terminated" as this: never True here, as the warehouse has no
            # terminal state (the time limit ends every episode).
            assert (terminated != info.get("episode_limit", False)) is False
        assert t == max_steps and info["episode_limit"] is True
        assert episode_return == pytest.approx(info["episode_reward"])
        # The runner adds up the last info of each episode and logs each key's mean: numbers.
        stats = {k: stats.get(k, 0) + info.get(k, 0) for k in set(stats) | set(info)}
    assert {"deliveries", "episode_reward", "episode_length", "episode_limit"} <= set(stats)
    assert all(isinstance(v, int | float) for v in stats.values())
    assert stats["episode_length"] == 2 * max_steps


def test_epymarl_time_limit_shorter_than_the_episode() -> None:
    # gymma's time_limit below max_steps: the TimeLimit ends the episode, which the runner
    # then stores as terminal (no episode_limit in the info); docs/ecosystem.md says to set
    # time_limit to max_steps.
    env = Gymma("agvmarl/small-v0", time_limit=5, seed=0, max_steps=50)
    env.reset()
    for _ in range(5):
        _, done, truncated, info = env.step(np.zeros(8, dtype=np.int64))
    assert (done, truncated, info) == (False, True, {})
