"""Acting in batched environments: ε-greedy collection into the replay buffer, and the
agent network's greedy step (:func:`greedy_q`) that evaluation uses too.

Both keep one GRU state per (environment, agent), zeroed exactly when an episode starts, and
let the environment turn Q-values into actions with ``env.choose`` (the warehouse applies its
sequential mask there, the PettingZoo adapter a per-agent argmax over the action mask).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from agvmarl.learn.buffer import Episodes
from agvmarl.learn.envs import BatchedEnv
from agvmarl.learn.networks import AgentNetwork
from agvmarl.rundir import train_seeds


@torch.inference_mode()
def greedy_q(
    agent: AgentNetwork, obs: np.ndarray, hidden: torch.Tensor, device: torch.device
) -> tuple[np.ndarray, torch.Tensor]:
    """One step of the agent network: ``obs (B, N, *obs_shape)`` -> ``q (B, N, A)``, h'."""
    x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)).to(device)
    q, hidden = agent(x, hidden)
    return q.cpu().numpy(), hidden


class Collector:
    """Steps ``env`` with ε-greedy actions and hands complete episodes to ``sink``.

    All environments of the batch start their episodes together (seeds from
    :func:`train_seeds`); an environment whose episode ended waits for the others.
    ``sim_time`` accumulates the seconds spent inside the environment.
    """

    def __init__(
        self,
        env: BatchedEnv,
        agent: AgentNetwork,
        device: torch.device,
        run_seed: int,
        rng: np.random.Generator,
    ) -> None:
        self.env, self.agent, self.device = env, agent, device
        self.run_seed, self.rng = run_seed, rng
        self.episodes_started = 0
        self.env_steps = 0
        self.sim_time = 0.0
        self.sim_cpu = 0.0  # CPU seconds of this thread inside the environment
        self.act_time = 0.0
        self.returns: list[float] = []  # team return of each finished training episode
        self._start()

    def _start(self) -> None:
        env = self.env
        t0, c0 = time.perf_counter(), time.thread_time()
        env.reset(seed=train_seeds(self.run_seed, self.episodes_started, env.num_envs))
        obs, state, mask = env.observations(), env.state(), env.state_mask()
        self.sim_time += time.perf_counter() - t0
        self.sim_cpu += time.thread_time() - c0
        self.episodes_started += env.num_envs
        self.hidden = self.agent.init_hidden(env.num_envs, self.device)
        self.active = np.ones(env.num_envs, dtype=bool)
        self.length = np.zeros(env.num_envs, dtype=np.int64)
        self.steps: dict[str, list[np.ndarray]] = {
            "obs": [obs],
            "state": [state],
            "mask": [mask],
            "action": [],
            "reward": [],
            "global_reward": [],
            "terminated": [],
        }

    def collect(self, n_steps: int, epsilon: float) -> list[Episodes]:
        """Take ``n_steps`` batched steps; returns the batches of episodes completed."""
        env, done = self.env, []
        for _ in range(n_steps):
            t0 = time.perf_counter()
            q, self.hidden = greedy_q(self.agent, self.steps["obs"][-1], self.hidden, self.device)
            t1, c1 = time.perf_counter(), time.thread_time()
            actions, _ = env.choose(q, epsilon, self.rng)
            result = env.step(actions)
            obs, state, mask = env.observations(), env.state(), env.state_mask()
            t2 = time.perf_counter()
            self.sim_cpu += time.thread_time() - c1
            self.act_time += t1 - t0
            self.sim_time += t2 - t1
            s = self.steps
            s["action"].append(actions)
            s["reward"].append(np.asarray(result.rewards, dtype=np.float32))
            s["global_reward"].append(np.asarray(result.global_reward, dtype=np.float32))
            s["terminated"].append(np.asarray(result.terminated, dtype=bool))
            s["obs"].append(obs)
            s["state"].append(state)
            s["mask"].append(mask)
            self.env_steps += int(self.active.sum())
            self.length += self.active
            self.active &= ~(np.asarray(result.terminated) | np.asarray(result.truncated))
            if not self.active.any():
                done.append(self._finish())
                self._start()
        return done

    def _finish(self) -> Episodes:
        s = self.steps

        def stack(name: str, pad: bool) -> np.ndarray:
            rows = s[name]
            if pad:  # transitions have one row less than steps
                rows = rows + [np.zeros_like(rows[0])]
            return np.stack(rows, axis=1)

        episodes = Episodes(
            obs=stack("obs", False),
            state=stack("state", False),
            mask=stack("mask", False),
            action=stack("action", True),
            reward=stack("reward", True),
            global_reward=stack("global_reward", True),
            terminated=stack("terminated", True),
            length=self.length.copy(),
        )
        self.returns.extend(episodes.global_reward.sum(axis=1).tolist())
        return episodes

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly, as tensors, arrays and plain data: the
        environments too when they can say their state as such (``env.state_dict()``, as
        our warehouse does), else None (a PettingZoo env: its episodes restart on load)."""
        return {**collector_state(self), "length": self.length, "steps": self.steps}

    def load_state_dict(self, d: dict[str, Any]) -> bool:
        """Restore; returns False when the environments could not be restored (their
        episodes restart from fresh resets, so the continuation is not bit-identical)."""
        if not load_collector_state(self, d):
            return False
        self.length = np.asarray(d["length"])
        self.steps = {key: list(rows) for key, rows in d["steps"].items()}
        return True


def collector_state(c: Any) -> dict[str, Any]:
    """What every collector keeps in a checkpoint: the environments (``env.state_dict()``,
    None where they cannot say it), the agents' hidden states, which envs are active, the
    exploration rng, and the counters and clocks."""
    state_dict = getattr(c.env, "state_dict", None)
    return {
        "env": state_dict() if callable(state_dict) else None,
        "hidden": c.hidden.cpu(),
        "active": c.active,
        "rng": c.rng.bit_generator.state,
        "episodes_started": c.episodes_started,
        "env_steps": c.env_steps,
        "sim_time": c.sim_time,
        "sim_cpu": c.sim_cpu,
        "act_time": c.act_time,
        "returns": c.returns,
    }


def load_collector_state(c: Any, d: dict[str, Any]) -> bool:
    """Restore what :func:`collector_state` kept; False (after fresh resets through
    ``c._start()``) when the environments cannot be restored."""
    c.rng.bit_generator.state = d["rng"]
    c.env_steps, c.sim_time = int(d["env_steps"]), float(d["sim_time"])
    c.sim_cpu = float(d.get("sim_cpu", 0.0))  # checkpoints from before it was kept
    c.act_time, c.returns = float(d["act_time"]), list(d["returns"])
    c.episodes_started = int(d["episodes_started"])
    load = getattr(c.env, "load_state_dict", None)
    if d["env"] is None or not callable(load):
        c.episodes_started -= c.env.num_envs
        c._start()
        return False
    load(d["env"])
    c.hidden = d["hidden"].to(c.device)
    c.active = np.asarray(d["active"])
    return True
