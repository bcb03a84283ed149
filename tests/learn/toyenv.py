"""A tiny cooperative PettingZoo ParallelEnv with flat-vector observations, for tests.

Each step every agent sees a one-hot cue of size 4 (plus its id); the reward is +1 for
the action equal to the cue, 0 otherwise; action 4 is always masked out. Episodes last
``length`` steps. A learner should reach ~``length`` reward per agent quickly.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv


class CueEnv(ParallelEnv):
    metadata = {"name": "cue_v0"}

    def __init__(self, n_agents: int = 2, length: int = 10) -> None:
        self.possible_agents = [f"a{i}" for i in range(n_agents)]
        self.length = length
        obs = spaces.Dict(
            {
                "observation": spaces.Box(0.0, 1.0, shape=(4 + n_agents,), dtype=np.float32),
                "action_mask": spaces.Box(0, 1, shape=(5,), dtype=np.int8),
            }
        )
        self._obs_space = obs
        self._rng = np.random.default_rng(0)

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space:
        return spaces.Discrete(5)

    def _observe(self) -> dict[str, Any]:
        self._cue = self._rng.integers(0, 4, size=len(self.possible_agents))
        out = {}
        for i, a in enumerate(self.agents):
            o = np.zeros(4 + len(self.possible_agents), dtype=np.float32)
            o[self._cue[i]] = 1.0
            o[4 + i] = 1.0
            out[a] = {"observation": o, "action_mask": np.array([1, 1, 1, 1, 0], np.int8)}
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.agents = list(self.possible_agents)
        self.t = 0
        return self._observe(), {a: {} for a in self.agents}

    def state(self) -> np.ndarray:
        s = np.zeros((len(self.possible_agents), 4), dtype=np.float32)
        s[np.arange(len(self.possible_agents)), self._cue] = 1.0
        return s.ravel()

    def step(self, actions: dict[str, int]):
        assert all(a != 4 for a in actions.values()), "a masked action was sent"
        rew = {a: float(actions[a] == self._cue[i]) for i, a in enumerate(self.agents)}
        self.t += 1
        done = self.t >= self.length
        obs = self._observe()
        term = {a: False for a in self.agents}
        trunc = {a: done for a in self.agents}
        infos = {a: {} for a in self.agents}
        if done:
            self.agents = []
        return obs, rew, term, trunc, infos
