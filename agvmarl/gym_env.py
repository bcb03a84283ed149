"""The warehouse as a Gymnasium env with one observation, action and reward per AGV, in the
style of rware: what EPyMARL's ``gymma`` environment and other Gymnasium-based MARL code drive
(docs/ecosystem.md).

Ids (:data:`GYM_IDS`), registered as soon as both agvmarl and Gymnasium are imported:

* ``agvmarl/small-v0`` and ``agvmarl/large-v0``: the built-in layouts (8 and 14 AGVs);
* ``agvmarl/warehouse-v0``: ``layout=`` a built-in name, a layout file path or a
  :class:`~agvmarl.sim.layout.Layout` (default ``small``).

``gymnasium.make`` also takes ``render_mode`` (``"rgb_array"``, ``"ansi"``) and any
:class:`~agvmarl.sim.config.WarehouseConfig` field as a keyword (``max_steps=100``…).

For N AGVs seeing v × v cells:

* ``observation_space``: a ``Tuple`` of N ``Box((2·v·v,), float32)``: each AGV's local view
  (SPEC §5, ``(2, v, v)``) flattened in C order.
* ``action_space``: a ``Tuple`` of N ``Discrete(5)`` (0 STOP, 1 FORWARD, 2 RIGHT, 3 LEFT,
  4 BACK).
* ``reset(seed=None, options=None)`` → ``(observations, {})``, a tuple of N arrays. Without a
  seed it continues with the next episode (the first reset without one is random).
* ``step(actions)``, N ints → ``(observations, rewards, terminated, truncated, info)``:
  ``rewards`` a list of N floats (the global reward is their sum), ``terminated`` always
  False, ``truncated`` True after ``max_steps`` steps. The joint action is executed in the
  simulator's commit order; an action invalid at its turn becomes STOP and is counted in
  ``overridden_actions``.
* ``info`` holds numbers only, since EPyMARL adds up and logs every key of an episode's last
  info: ``{}`` until the episode ends, then the episode's metrics (the PettingZoo env's
  ``EPISODE_INFO_KEYS``: the SPEC §7 metrics ``deliveries``, ``episode_reward``, …, with
  ``avg_path_length`` and ``path_optimality`` 0.0 when no leg was completed, and
  ``episode_length``) and ``episode_limit: True`` (cut by the time limit, not ended: EPyMARL
  then does not store the last transition as terminal).
* :meth:`WarehouseGymEnv.action_masks`: ``(N, 5)`` bool, the actions valid in the current
  state (the PettingZoo env's ``action_mask``). EPyMARL's ``gymma`` reads no masks: it offers
  every action.
* ``n_agents``, and :meth:`WarehouseGymEnv.state`, the global state ``(C, Hs, Ws)`` (SPEC §5).

Built on :func:`agvmarl.parallel_env`, so it plays exactly the PettingZoo env's episodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np
from gymnasium import spaces

if TYPE_CHECKING:
    from agvmarl.sim.layout import Layout

ENTRY_POINT = "agvmarl.gym_env:WarehouseGymEnv"

# Gymnasium id -> keyword arguments it gives WarehouseGymEnv (those of make() win).
GYM_IDS: dict[str, dict[str, Any]] = {
    "agvmarl/small-v0": {"layout": "small"},
    "agvmarl/large-v0": {"layout": "large"},
    "agvmarl/warehouse-v0": {},
}


def register_envs() -> None:
    """Register :data:`GYM_IDS` with Gymnasium; ids already registered are left alone.

    ``import agvmarl`` calls it once Gymnasium is imported (agvmarl/__init__.py).
    """
    for env_id, kwargs in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            # Gymnasium's passive checker expects one agent's float reward, so it is off;
            # tests/test_gym_env.py runs gymnasium's check_env on this env instead.
            gymnasium.register(
                env_id, entry_point=ENTRY_POINT, kwargs=dict(kwargs), disable_env_checker=True
            )


class WarehouseGymEnv(gymnasium.Env):
    """The warehouse with tuples of per-AGV observations and actions (module docstring)."""

    # Those of agvmarl.pettingzoo_env (tests/test_gym_env.py checks); gymnasium.make reads
    # them from the class, before PettingZoo is imported.
    metadata: dict[str, Any] = {"render_modes": ["rgb_array", "ansi"], "render_fps": 4}

    def __init__(
        self, layout: str | Layout = "small", render_mode: str | None = None, **options: Any
    ) -> None:
        # PettingZoo takes 200 ms to import: only when an env is made, not at registration.
        from agvmarl.pettingzoo_env import EPISODE_INFO_KEYS, parallel_env

        self._env = parallel_env(layout, render_mode=render_mode, **options)
        self._episode_keys = EPISODE_INFO_KEYS
        self.render_mode = render_mode
        self._agents = list(self._env.possible_agents)
        self.n_agents = len(self._agents)
        flat: list[spaces.Space] = []
        moves: list[spaces.Space] = []
        for agent in self._agents:
            view = self._env.observation_spaces[agent]["observation"]
            action = self._env.action_spaces[agent]
            assert isinstance(view, spaces.Box) and isinstance(action, spaces.Discrete)
            flat.append(spaces.Box(0.0, view.high.reshape(-1), dtype=np.float32))
            moves.append(spaces.Discrete(int(action.n)))
        self.observation_space = spaces.Tuple(flat)
        self.action_space = spaces.Tuple(moves)
        self._masks: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[tuple[np.ndarray, ...], dict[str, Any]]:
        super().reset(seed=seed)
        observations, _ = self._env.reset(seed=seed, options=options)
        return self._unpack(observations), {}

    def step(  # type: ignore[override]  # one reward per agent, not one float
        self, actions: Sequence[int] | np.ndarray
    ) -> tuple[tuple[np.ndarray, ...], list[float], bool, bool, dict[str, Any]]:
        """One joint action: ``actions[i]`` for AGV i (an int in 0..4)."""
        try:
            joint = list(actions)
        except TypeError:
            raise TypeError(
                f"actions must be a sequence of {self.n_agents} ints, one per AGV; "
                f"got {type(actions).__name__}"
            ) from None
        if len(joint) != self.n_agents:
            raise ValueError(f"expected {self.n_agents} actions, one per AGV; got {len(joint)}")
        observations, rewards, _, truncations, infos = self._env.step(
            dict(zip(self._agents, joint, strict=True))
        )
        truncated = truncations[self._agents[0]]  # the same for every agent
        info: dict[str, Any] = {}
        if truncated:
            last = infos[self._agents[0]]  # the episode keys are the same for every agent
            info = {key: last[key] for key in self._episode_keys}
            info["episode_limit"] = True
        rewards_list = [rewards[a] for a in self._agents]
        return self._unpack(observations), rewards_list, False, truncated, info

    def _unpack(self, observations: dict[str, dict[str, np.ndarray]]) -> tuple[np.ndarray, ...]:
        """The PettingZoo observations as a tuple of flat ``(2·v·v,)`` views; keeps the masks."""
        self._masks = np.stack([observations[a]["action_mask"] for a in self._agents]) > 0
        return tuple(observations[a]["observation"].reshape(-1) for a in self._agents)

    def action_masks(self) -> np.ndarray:
        """``(N, 5)`` bool: ``[i, a]`` is True when action ``a`` is valid for AGV i now."""
        if self._masks is None:
            raise RuntimeError("action_masks() before reset(); call reset() first")
        return self._masks.copy()

    def state(self) -> np.ndarray:
        """The global state ``(C, Hs, Ws)`` float32 (SPEC §5)."""
        return self._env.state()

    def render(self) -> np.ndarray | str | None:  # type: ignore[override]
        """An ``(H, W, 3)`` uint8 image (``"rgb_array"``) or a text picture (``"ansi"``)."""
        return self._env.render()

    def close(self) -> None:
        self._env.close()
