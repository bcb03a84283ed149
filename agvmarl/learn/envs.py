"""The batched multi-agent API the learners see, and how to get one.

Learners only use the members listed in ``docs/ARCHITECTURE.md`` (``num_envs``,
``n_agents``, ``n_actions``, ``obs_shape``, ``state_shape``, ``reset``, ``observations``,
``state``, ``state_mask``, ``choose``, ``step``, ``episode_metrics``). Our
``WarehouseBatch`` has them; :class:`ParallelEnvBatch` gives them to K copies of any
PettingZoo ``ParallelEnv`` whose observations are ``{"observation", "action_mask"}`` dicts
(plain observations mean every action is always valid) and that has ``state()``.

:func:`env_factory` turns what a user passes (a layout name or an env factory) into a
function ``num_envs -> batched env``. It is the only place in ``agvmarl.learn`` that
imports the simulator.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from agvmarl.errors import ConfigError
from agvmarl.limits import check_memory


class BatchedEnv(Protocol):
    """What the learners need of an environment batch (see ``docs/ARCHITECTURE.md``)."""

    @property
    def num_envs(self) -> int: ...
    @property
    def n_agents(self) -> int: ...
    @property
    def n_actions(self) -> int: ...
    @property
    def obs_shape(self) -> tuple[int, ...]: ...
    @property
    def state_shape(self) -> tuple[int, ...]: ...

    def reset(self, seed: int | Sequence[int] | None = None) -> None: ...
    def observations(self) -> np.ndarray: ...
    def state(self) -> np.ndarray: ...
    def state_mask(self) -> np.ndarray: ...
    def choose(
        self,
        scores: np.ndarray,
        epsilon: float | np.ndarray = 0.0,
        rng: np.random.Generator | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]: ...
    def step(self, actions: np.ndarray) -> Any: ...
    def episode_metrics(self) -> dict[str, np.ndarray]: ...


@dataclass
class BatchStep:
    """Result of :meth:`ParallelEnvBatch.step` (same fields as the warehouse's)."""

    rewards: np.ndarray  # (B, N) float32
    global_reward: np.ndarray  # (B,) float32, sum over agents
    terminated: np.ndarray  # (B,) bool, the episode ended by termination at this step
    truncated: np.ndarray  # (B,) bool, the episode ended by a time limit at this step


class ParallelEnvBatch:
    """K copies of a PettingZoo ``ParallelEnv`` behind the batched API.

    Environments step in lockstep; one whose episode ended (all its agents terminated or
    truncated) ignores further actions and yields zero observations and rewards until the
    next :meth:`reset`. Agents that left an ongoing episode likewise get zero observations,
    only action 0 valid and reward 0. ``choose`` takes each agent's best valid action
    independently (ε-greedy: a uniformly random valid action with probability ε).
    ``episode_metrics`` gives ``episode_reward`` (sum of all agents' rewards),
    ``episode_length`` and the numeric entries of an ``info["episode"]`` dict if the env
    reports one at the end of an episode, or those of the last info named by the env's
    ``metadata["episode_info_keys"]`` (agvmarl's PettingZoo env: its SPEC §7 metrics).
    """

    def __init__(self, env_fn: Callable[[], Any], num_envs: int) -> None:
        if num_envs < 1:
            raise ConfigError(f"num_envs must be >= 1, got {num_envs}")
        first = env_fn()
        if not hasattr(first, "possible_agents") or not hasattr(first, "state"):
            raise ConfigError("env_fn must build a PettingZoo ParallelEnv with state()")
        self.num_envs = num_envs
        metadata = getattr(first, "metadata", None)
        self._episode_keys: tuple[str, ...] = (
            tuple(metadata.get("episode_info_keys", ())) if isinstance(metadata, dict) else ()
        )
        self.agents: list[str] = list(first.possible_agents)
        self.n_agents = len(self.agents)
        space = first.observation_space(self.agents[0])
        self._dict_obs = hasattr(space, "spaces") and "observation" in space.spaces
        obs_space = space["observation"] if self._dict_obs else space
        self.obs_shape = tuple(int(s) for s in obs_space.shape)
        action_space = first.action_space(self.agents[0])
        if not hasattr(action_space, "n"):
            raise ConfigError("ParallelEnvBatch needs Discrete action spaces")
        self.n_actions = int(action_space.n)
        # Before the other copies are built: our arrays of them must fit (what each env
        # object holds itself is not known, so not counted).
        obs = self.n_agents * int(np.prod(self.obs_shape))
        state_space = getattr(first, "state_space", None)  # state() may need a reset first
        state = int(np.prod(getattr(state_space, "shape", None) or ()))
        per_env = 2 * (4 * obs + self.n_agents * self.n_actions + 4 * state)
        check_memory(
            {"observation arrays": num_envs * per_env},
            f"{num_envs} copies of {type(first).__name__}",
            "use fewer environments (num_envs)",
        )
        self.envs = [first] + [env_fn() for _ in range(num_envs - 1)]
        self._explore_rng = np.random.default_rng(0)
        self.reset(seed=0)
        self.state_shape = tuple(self._state.shape[1:])

    # ------------------------------------------------------------------ episodes
    def reset(self, seed: int | Sequence[int] | None = None) -> None:
        B, N = self.num_envs, self.n_agents
        if seed is None:
            seeds: list[int | None] = [None] * B
        elif isinstance(seed, int | np.integer):
            seeds = [int(seed) + b for b in range(B)]
            self._explore_rng = np.random.default_rng(int(seed))
        else:
            seeds = [int(s) for s in seed]
        self._obs = np.zeros((B, N, *self.obs_shape), dtype=np.float32)
        self._mask = np.zeros((B, N, self.n_actions), dtype=bool)
        self._active = np.ones(B, dtype=bool)
        self._return = np.zeros(B, dtype=np.float64)
        self._length = np.zeros(B, dtype=np.float64)
        self._extra: list[dict[str, float]] = [{} for _ in range(B)]
        states = []
        for b, env in enumerate(self.envs):
            obs, _ = env.reset(seed=seeds[b])
            self._store_obs(b, obs)
            states.append(np.asarray(env.state(), dtype=np.float32))
        self._state = np.stack(states)
        self.t = np.zeros(B, dtype=np.int64)

    def _store_obs(self, b: int, obs: dict[str, Any]) -> None:
        self._obs[b] = 0.0
        self._mask[b] = False
        self._mask[b, :, 0] = True  # absent agents: only action 0
        for n, agent in enumerate(self.agents):
            if agent not in obs:
                continue
            o = obs[agent]
            if self._dict_obs:
                self._obs[b, n] = np.asarray(o["observation"], dtype=np.float32)
                self._mask[b, n] = np.asarray(o["action_mask"]).astype(bool)
            else:
                self._obs[b, n] = np.asarray(o, dtype=np.float32)
                self._mask[b, n] = True

    def observations(self) -> np.ndarray:
        """``(B, N, *obs_shape)`` float32."""
        return self._obs.copy()

    def state(self) -> np.ndarray:
        """``(B, *state_shape)`` float32."""
        return self._state.copy()

    def state_mask(self) -> np.ndarray:
        """``(B, N, A)`` bool: the agents' ``action_mask`` (all True without one)."""
        return self._mask.copy()

    def choose(
        self,
        scores: np.ndarray,
        epsilon: float | np.ndarray = 0.0,
        rng: np.random.Generator | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per-agent argmax of ``scores (B, N, A)`` over the valid actions, ε-greedy."""
        rng = rng or self._explore_rng
        mask = self._mask
        scores = np.asarray(scores, dtype=np.float64)
        eps = np.asarray(epsilon, dtype=np.float64)
        if np.any(eps > 0):
            explore = rng.random(mask.shape[:2]) < eps
            scores = np.where(explore[..., None], rng.random(mask.shape), scores)
        actions = np.argmax(np.where(mask, scores, -np.inf), axis=2)
        return actions, mask.copy()

    def step(self, actions: np.ndarray, order: np.ndarray | None = None) -> BatchStep:
        B, N = self.num_envs, self.n_agents
        actions = np.asarray(actions)
        rewards = np.zeros((B, N), dtype=np.float32)
        terminated = np.zeros(B, dtype=bool)
        truncated = np.zeros(B, dtype=bool)
        for b, env in enumerate(self.envs):
            if not self._active[b]:
                continue
            live = list(env.agents)
            obs, rew, term, trunc, infos = env.step(
                {a: int(actions[b, self.agents.index(a)]) for a in live}
            )
            for n, agent in enumerate(self.agents):
                rewards[b, n] = float(rew.get(agent, 0.0))
            self._store_obs(b, obs)
            self._state[b] = np.asarray(env.state(), dtype=np.float32)
            self.t[b] += 1
            self._length[b] += 1
            done = not env.agents or all(term.get(a, False) or trunc.get(a, False) for a in live)
            if done:
                self._active[b] = False
                truncated[b] = any(trunc.get(a, False) for a in live) and not any(
                    term.get(a, False) for a in live
                )
                terminated[b] = not truncated[b]
                for info in infos.values():
                    if not isinstance(info, dict):
                        continue
                    episode = (
                        {k: info[k] for k in self._episode_keys if k in info}
                        if self._episode_keys
                        else info.get("episode")
                    )
                    if isinstance(episode, dict):
                        self._extra[b] = {
                            k: float(v)
                            for k, v in episode.items()
                            if isinstance(v, int | float | np.integer | np.floating | np.bool_)
                        }
                        break
        self._return += rewards.sum(axis=1)
        return BatchStep(rewards, rewards.sum(axis=1), terminated, truncated)

    def episode_metrics(self) -> dict[str, np.ndarray]:
        out = {"episode_reward": self._return.copy(), "episode_length": self._length.copy()}
        keys = sorted({k for e in self._extra for k in e} - set(out))
        for k in keys:
            out[k] = np.array([e.get(k, np.nan) for e in self._extra], dtype=np.float64)
        return out


@dataclass(frozen=True)
class EnvSpec:
    """How to build batches of a run's environment; ``name`` goes into ``config.yaml``."""

    name: str
    make: Callable[[int], BatchedEnv]
    warehouse: bool  # our simulator (all SPEC §7 metrics, sequential choose)
    # Estimated bytes of a batch of n, before building it; None where unknown (PettingZoo).
    memory: Callable[[int], int] | None = None


def warehouse_batch(layout: str, num_envs: int, options: dict[str, Any]) -> BatchedEnv:
    """Our simulator: ``WarehouseBatch(layout, num_envs, WarehouseConfig(**options))``."""
    from agvmarl.config import ENV_PREFIX, from_mapping
    from agvmarl.sim.config import WarehouseConfig
    from agvmarl.sim.core import WarehouseBatch

    config = from_mapping(WarehouseConfig, options, prefix=ENV_PREFIX)
    return WarehouseBatch(layout, num_envs=num_envs, config=config)


def _warehouse_memory(probe: Any) -> Callable[[int], int]:
    """``num_envs -> estimated bytes`` of batches like ``probe`` (a WarehouseBatch)."""
    from agvmarl.sim.core import memory_estimate

    layout, config = probe.layout, probe.config  # not the probe: its tables may be large

    def memory(num_envs: int) -> int:
        return sum(memory_estimate(layout, num_envs, config).values())

    return memory


def warehouse_options() -> type:
    """The dataclass of our warehouse's options (the ``env.*`` keys), for help texts."""
    from agvmarl.sim.config import WarehouseConfig

    return WarehouseConfig


def env_factory(env: str | Callable[[], Any], options: dict[str, Any] | None = None) -> EnvSpec:
    """An :class:`EnvSpec` for a layout name / file (our warehouse) or a PettingZoo factory.

    ``options``: warehouse options for a layout; keyword arguments of ``env`` otherwise.
    """
    options = dict(options or {})
    if isinstance(env, str):
        probe = warehouse_batch(env, 1, options)  # fail early on a bad layout or option
        memory = _warehouse_memory(probe)
        return EnvSpec(env, lambda n: warehouse_batch(env, n, options), True, memory)
    if not callable(env):
        raise ConfigError(f"env must be a layout name or a PettingZoo env factory, got {env!r}")
    name = getattr(env, "__qualname__", None) or type(env).__name__
    module = getattr(env, "__module__", None)
    full = f"{module}.{name}" if module else name

    def fn() -> Any:
        return env(**options)

    return EnvSpec(full, lambda n: ParallelEnvBatch(fn, n), False)
