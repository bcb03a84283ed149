"""PettingZoo environments of the warehouse, both built on ``WarehouseBatch(num_envs=1)``.

* :func:`parallel_env` — a :class:`pettingzoo.ParallelEnv`: all AGVs act at once; the joint
  action is executed in the core's commit order and an action that is invalid at its turn
  becomes STOP (``info["overridden"]``).
* :func:`env` — an AEC environment: agents act one at a time in the core's commit order
  (``core.order[0]``, a fresh permutation each step by default) and each agent observes its
  *true sequential mask* given the agents that already committed this step (SPEC §4). When
  the last agent of the order has acted, the step is executed.

Per agent (``"agv_0"``, ``"agv_1"``, …):

* observation: ``Dict({"observation": Box (2, v, v) float32, "action_mask": Box (5,) int8})``.
  The parallel env's ``action_mask`` is the *state mask* (valid by the state alone); the AEC
  env's is the sequential mask of the agent to move.
* action: ``Discrete(5)``: 0 STOP, 1 FORWARD, 2 RIGHT, 3 LEFT, 4 BACK.
* reward: the agent's individual reward (SPEC §6); the global reward is their sum.
* info: numbers only, the same keys at every step, for every agent, so that libraries that
  turn infos into arrays (TorchRL's ``PettingZooWrapper``, BenchMARL; docs/ecosystem.md) can:

  * the agent (:data:`AGENT_INFO_KEYS`): ``position`` (row, col) and ``target`` (row, col),
    ``(-1, -1)`` without a target, as tuples of two ints; ``heading`` an int 0..3 (N, E, S, W:
    ``agvmarl.sim.core.HEADING_NAMES[heading]``); ``status`` an int 0..4 (WAITING, TO_SHELF,
    TO_PSE, PICKING, TO_STORAGE: ``agvmarl.sim.core.STATUS_NAMES[status]``); ``loaded`` and
    ``overridden`` (its last action became STOP; False at reset) bools.
  * the episode so far (:data:`EPISODE_INFO_KEYS`, the same for every agent): the SPEC §7
    metrics as floats (``episode_reward`` — the global reward, summed over agents —,
    ``deliveries``, ``avg_path_length``, ``path_optimality``, ``idle_fraction``,
    ``overridden_actions``, ``collisions``) and ``episode_length`` (steps so far, an int).
    The path metrics are running means over the legs completed so far, and 0.0 until the
    first leg is completed (never NaN, which would break equality-based determinism checks;
    a completed leg takes at least one step, so both are then above 0). At the last step of
    an episode they are its SPEC §7 metrics.
    ``metadata["episode_info_keys"]`` lists them for code that reads episode metrics from
    infos (agvmarl's learner adapter). The visit counts are
    ``env.unwrapped.core.episode_metrics()["visits"][0]``.

Episodes are truncated, never terminated, after ``max_steps`` steps; then, per PettingZoo
convention, the agents list is emptied (parallel) or drained by ``step(None)`` calls (AEC).
``env.unwrapped.core`` is the underlying :class:`~agvmarl.sim.core.WarehouseBatch` for power
users (e.g. ``core.episode_metrics()``, ``core.snapshot()``).

``reset(seed=None)`` uses the constructor's ``seed`` on the first reset and continues with the
next episode of the same seed afterwards. ``reset(options=...)`` has no options: the
warehouse is configured at construction, so a warehouse option there (``max_steps``, ...) is a
ConfigError saying so; any other key is ignored (PettingZoo's API test passes one, and
expects neither an error nor a warning).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils import wrappers

from agvmarl.config import is_integer
from agvmarl.errors import ConfigError
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import N_ACTIONS, SCALAR_METRICS, STOP, WarehouseBatch
from agvmarl.sim.layout import Layout

RENDER_MODES = ("rgb_array", "ansi")
_OPTION_NAMES = tuple(f.name for f in dataclasses.fields(WarehouseConfig))
# The keys of every agent's info at every step (module docstring): its own state, then the
# episode so far.
AGENT_INFO_KEYS = ("position", "heading", "status", "loaded", "target", "overridden")
EPISODE_INFO_KEYS = (*SCALAR_METRICS, "episode_length")


class _WarehouseMixin:
    """What both PettingZoo flavours share: the core, spaces, infos, rendering."""

    metadata: dict[str, Any] = {
        "name": "agvmarl_warehouse_v0",
        "render_modes": list(RENDER_MODES),
        "render_fps": 4,
        "is_parallelizable": True,
        "episode_info_keys": EPISODE_INFO_KEYS,
    }

    def _setup(
        self,
        layout: str | Layout,
        seed: int | None,
        render_mode: str | None,
        options: dict[str, Any],
    ) -> None:
        # Replaced options are left to the core, whose error says what replaced them.
        unknown = sorted(set(options) - set(_OPTION_NAMES) - set(WarehouseConfig.REPLACED_KEYS))
        if unknown:
            raise ConfigError(
                f"unknown warehouse option(s) {', '.join(unknown)}; known options: "
                f"{', '.join(_OPTION_NAMES)}"
            )
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ConfigError(
                f"render_mode must be None or one of {', '.join(RENDER_MODES)}; got {render_mode!r}"
            )
        if seed is not None and not is_integer(seed):
            raise ConfigError(f"seed must be an integer or None, got {seed!r}")
        self.render_mode = render_mode
        self.core = WarehouseBatch(layout, num_envs=1, **options)
        self._seed = None if seed is None else int(seed)
        self._first_reset = True
        core = self.core
        self.possible_agents = [f"agv_{i}" for i in range(core.n_agents)]
        self.agent_name_mapping = {a: i for i, a in enumerate(self.possible_agents)}
        high = core.observer.high()
        # One space object per agent so that seeding one does not seed the others.
        self.observation_spaces = {
            a: spaces.Dict(
                {
                    "observation": spaces.Box(0.0, high, shape=core.obs_shape, dtype=np.float32),
                    "action_mask": spaces.Box(0, 1, shape=(N_ACTIONS,), dtype=np.int8),
                }
            )
            for a in self.possible_agents
        }
        self.action_spaces = {a: spaces.Discrete(N_ACTIONS) for a in self.possible_agents}
        self.state_space = spaces.Box(0.0, 1.0, shape=core.state_shape, dtype=np.float32)

    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    def _reset_core(self, seed: int | None, options: dict[str, Any] | None = None) -> None:
        misplaced = sorted(set(options or {}) & set(_OPTION_NAMES))
        if misplaced:
            raise ConfigError(
                f"reset(options=...) cannot change warehouse option(s) {', '.join(misplaced)}: "
                f"they are set at construction, e.g. parallel_env(layout, {misplaced[0]}=...)"
            )
        if seed is None and self._first_reset:
            seed = self._seed
        self._first_reset = False
        self.core.reset(seed=seed)

    def state(self) -> np.ndarray:
        """Global state ``(C, Hs, Ws)`` float32 (SPEC §5), i.e. ``core.state()[0]``."""
        return self.core.state()[0]

    def _agent_infos(self, overridden: np.ndarray | None = None) -> dict[str, dict[str, Any]]:
        """Every agent's info now (module docstring); ``overridden`` ``(N,)`` bool, or None
        (all False) at reset."""
        core = self.core
        # Python ints and bools (tolist), not NumPy scalars: plain numbers for any consumer.
        # cell_row/cell_col end with the sentinel's -1, which target -1 (none) indexes.
        pos, target = core.pos[0], core.target[0]
        rows, cols = core.cell_row[pos].tolist(), core.cell_col[pos].tolist()
        target_rows, target_cols = core.cell_row[target].tolist(), core.cell_col[target].tolist()
        headings = core.heading[0].tolist()
        statuses = core.status[0].tolist()
        loaded = core.loaded[0].tolist()
        overridden_list = [False] * core.n_agents if overridden is None else overridden.tolist()
        # The metrics without episode_metrics()'s copy of the visit counts.
        metrics = core.metrics.summary(core.t, core.n_agents)
        episode: dict[str, Any] = {key: _finite(metrics[key][0]) for key in SCALAR_METRICS}
        episode["episode_length"] = int(core.t[0])
        return {
            agent: {
                "position": (rows[i], cols[i]),
                "heading": headings[i],
                "status": statuses[i],
                "loaded": loaded[i],
                "target": (target_rows[i], target_cols[i]),
                "overridden": overridden_list[i],
                **episode,
            }
            for i, agent in enumerate(self.possible_agents)
        }

    def render(self) -> np.ndarray | str | None:
        """An ``(H, W, 3)`` uint8 image (``"rgb_array"``) or a text picture (``"ansi"``)."""
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render_mode; pass "
                "render_mode='rgb_array' or 'ansi' to the constructor"
            )
            return None
        from agvmarl.sim.render import render_ansi, render_rgb

        if self.render_mode == "rgb_array":
            return render_rgb(self.core, 0)
        return render_ansi(self.core, 0)

    def close(self) -> None:
        return None


def action_index(agent: str, action: Any) -> int:
    """An agent's action as an int in 0..4: a Python or NumPy integer (also 0-d); anything
    else (a float such as 1.7, a bool, a string) is a ValueError naming the agent."""
    value = action.item() if isinstance(action, np.ndarray) and action.ndim == 0 else action
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise ValueError(f"{agent}: an action is an integer in 0..{N_ACTIONS - 1}, got {action!r}")
    if not 0 <= value < N_ACTIONS:
        raise ValueError(f"{agent}: action must be in 0..{N_ACTIONS - 1}, got {value}")
    return int(value)


def _finite(value: float) -> float:
    """A metric as a float, 0.0 for NaN (the path metrics before the first completed leg)."""
    value = float(value)
    return 0.0 if math.isnan(value) else value


class WarehouseParallelEnv(_WarehouseMixin, ParallelEnv):
    """The warehouse as a PettingZoo ParallelEnv (see the module docstring)."""

    def __init__(
        self,
        layout: str | Layout = "small",
        seed: int | None = None,
        render_mode: str | None = None,
        **options: Any,
    ) -> None:
        self._setup(layout, seed, render_mode, options)
        self.agents: list[str] = []

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, np.ndarray]], dict[str, dict[str, Any]]]:
        self._reset_core(seed, options)
        self.agents = self.possible_agents[:]
        return self._observations(), self._agent_infos()

    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        obs = self.core.observations()[0]
        masks = self.core.state_mask()[0].astype(np.int8)
        return {
            a: {"observation": o, "action_mask": m}
            for a, o, m in zip(self.possible_agents, obs, masks, strict=True)
        }

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Execute one joint action; agents missing from ``actions`` STOP."""
        if not self.agents:
            raise RuntimeError("step() before reset() or after the episode ended; call reset()")
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        unknown = set(actions) - set(self.possible_agents)
        if unknown:
            raise ValueError(f"actions for unknown agents: {', '.join(sorted(map(str, unknown)))}")
        joint = np.full((1, self.core.n_agents), STOP, dtype=np.int64)
        for agent, action in actions.items():
            joint[0, self.agent_name_mapping[agent]] = action_index(agent, action)
        result = self.core.step(joint)
        truncated = bool(result.truncated[0])
        obs = self._observations()
        rewards = dict(zip(self.possible_agents, result.rewards[0].tolist(), strict=True))
        terminations = dict.fromkeys(self.possible_agents, False)
        truncations = dict.fromkeys(self.possible_agents, truncated)
        infos = self._agent_infos(result.overridden[0])
        if truncated:
            self.agents = []
        return obs, rewards, terminations, truncations, infos


class WarehouseAECEnv(_WarehouseMixin, AECEnv):
    """The warehouse as a PettingZoo AEC env: agents act in commit order, one at a time."""

    def __init__(
        self,
        layout: str | Layout = "small",
        seed: int | None = None,
        render_mode: str | None = None,
        **options: Any,
    ) -> None:
        super().__init__()
        self._setup(layout, seed, render_mode, options)
        if self.core.commit_order.follows_intents:
            raise ConfigError(
                f"agent_order={self.core.config.agent_order!r} orders a step by every AGV's "
                "intended move, which the AEC env asks for one agent at a time; use the "
                "parallel env (parallel_env) or agent_order='random' or 'fixed'"
            )
        self.agents: list[str] = []
        self._committed = np.full((1, self.core.n_agents), -1, dtype=np.int64)
        self._turn = 0
        self._obs = np.zeros((self.core.n_agents, *self.core.obs_shape), dtype=np.float32)
        self._masks: np.ndarray | None = None

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> None:
        self._reset_core(seed, options)
        self.agents = self.possible_agents[:]
        self.rewards = dict.fromkeys(self.agents, 0.0)
        self._cumulative_rewards = dict.fromkeys(self.agents, 0.0)
        self.terminations = dict.fromkeys(self.agents, False)
        self.truncations = dict.fromkeys(self.agents, False)
        self.infos = self._agent_infos()
        self._begin_step()

    def _begin_step(self) -> None:
        self._committed[:] = -1
        self._turn = 0
        self._obs = self.core.observations()[0]  # positions only change between steps
        self._masks = None
        self.agent_selection = self.possible_agents[int(self.core.order[0, 0])]

    def observe(self, agent: str) -> dict[str, np.ndarray]:
        """The agent's view and its sequential mask given the agents committed so far."""
        if self._masks is None:
            self._masks = self.core.sequential_masks(self._committed)[0].astype(np.int8)
        i = self.agent_name_mapping[agent]
        return {"observation": self._obs[i], "action_mask": self._masks[i].copy()}

    def step(self, action: Any) -> None:
        agent = self.agent_selection
        if self.terminations[agent] or self.truncations[agent]:
            self._was_dead_step(action)
            return
        if action is None:
            raise ValueError(f"{agent} is alive: its action must be an integer in 0..4, not None")
        action = action_index(agent, action)
        i = self.agent_name_mapping[agent]
        self._cumulative_rewards[agent] = 0.0  # it has seen them through last()
        self._committed[0, i] = action
        self._masks = None
        self._turn += 1
        if self._turn < self.core.n_agents:
            self._clear_rewards()
            self.agent_selection = self.possible_agents[int(self.core.order[0, self._turn])]
        else:
            result = self.core.step(self._committed.copy())
            truncated = bool(result.truncated[0])
            for j, name in enumerate(self.possible_agents):
                self.rewards[name] = float(result.rewards[0, j])
                self.truncations[name] = truncated
            self.infos = self._agent_infos(result.overridden[0])
            self._begin_step()
        self._accumulate_rewards()


def parallel_env(
    layout: str | Layout = "small",
    seed: int | None = None,
    render_mode: str | None = None,
    **options: Any,
) -> WarehouseParallelEnv:
    """A PettingZoo ParallelEnv of the warehouse.

    Args:
        layout: ``"small"``, ``"large"``, a layout file path or a :class:`Layout`.
        seed: seed of the first ``reset()`` that is given none.
        render_mode: None, ``"rgb_array"`` or ``"ansi"``.
        **options: :class:`~agvmarl.sim.config.WarehouseConfig` fields (``max_steps=100``…);
            unknown ones raise :class:`~agvmarl.errors.ConfigError`.
    """
    return WarehouseParallelEnv(layout, seed=seed, render_mode=render_mode, **options)


def raw_env(
    layout: str | Layout = "small",
    seed: int | None = None,
    render_mode: str | None = None,
    **options: Any,
) -> WarehouseAECEnv:
    """The AEC environment without PettingZoo's order-enforcing wrapper."""
    return WarehouseAECEnv(layout, seed=seed, render_mode=render_mode, **options)


def env(
    layout: str | Layout = "small",
    seed: int | None = None,
    render_mode: str | None = None,
    **options: Any,
) -> AECEnv:
    """A PettingZoo AEC env of the warehouse (arguments as :func:`parallel_env`), wrapped in
    PettingZoo's OrderEnforcingWrapper; ``env.unwrapped`` is the :class:`WarehouseAECEnv`."""
    return wrappers.OrderEnforcingWrapper(raw_env(layout, seed, render_mode, **options))
