"""A trained agent network as a :class:`agvmarl.sim.episodes.Policy`, and loading it from a
learner's run directory."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agvmarl import rundir
from agvmarl.config import from_mapping
from agvmarl.errors import CheckpointError, ConfigError
from agvmarl.learn import checkpoint as ckpt
from agvmarl.learn.config import TrainConfig
from agvmarl.learn.learner import build_agent
from agvmarl.learn.networks import AgentNetwork
from agvmarl.learn.rollout import greedy_q

# A greedy evaluation episode that has not ended after this many steps is cut there (an
# environment that never ends its episodes must not hang a run).
EVAL_MAX_STEPS = 1_000_000


class LearnedPolicy:
    """Greedy Q-values of a shared agent network; the environment picks the actions with
    ``env.choose`` (the warehouse's sequential mask). One GRU state per (env, agent),
    zeroed in :meth:`reset`.

    ``agent`` may be a list of K networks (e.g. snapshots taken at several training steps):
    network k then controls the k-th of K equal slices of the environments, so K
    evaluations share one batched simulation. Each network sees only its own slice and the
    environments are independent, so the results equal K separate evaluations.
    ``net_time`` and ``net_cpu`` accumulate the wall and CPU seconds spent in the networks.
    """

    def __init__(
        self,
        agent: AgentNetwork | Sequence[AgentNetwork],
        name: str = "learned",
        device: str | torch.device = "cpu",
    ) -> None:
        self.agents = [a.eval() for a in ([agent] if isinstance(agent, AgentNetwork) else agent)]
        self.agent = self.agents[0]
        self.name = name
        self.device = torch.device(device)
        self.hidden: list[torch.Tensor] | None = None  # one GRU state per network
        self._batch: tuple[int, int] | None = None  # (environments, agents) of the state
        self.net_time = 0.0
        self.net_cpu = 0.0

    def reset(self, env: Any) -> None:
        if tuple(env.obs_shape) != self.agent.obs_shape:  # e.g. another env.view_size
            raise ConfigError(
                f"{self.name} was trained on observations of shape {self.agent.obs_shape}; "
                f"this environment gives {tuple(env.obs_shape)} (keep its view_size)"
            )
        if env.num_envs % len(self.agents):
            raise ValueError(
                f"{env.num_envs} environments do not split evenly over {len(self.agents)} networks"
            )
        per = env.num_envs // len(self.agents)
        # The env's own agent count: a network trained on one layout may drive another.
        self.hidden = [a.init_hidden(per, self.device, env.n_agents) for a in self.agents]
        self._batch = (env.num_envs, env.n_agents)

    def q_values(self, env: Any) -> np.ndarray:
        """``(B, N, A)`` Q-values for the current observations (advances the GRU state)."""
        if self.hidden is None or self._batch != (env.num_envs, env.n_agents):
            self.reset(env)
        assert self.hidden is not None  # reset() sets it
        obs = env.observations()
        t0, c0 = time.perf_counter(), time.thread_time()
        if len(self.agents) == 1:
            q, self.hidden[0] = greedy_q(self.agent, obs, self.hidden[0], self.device)
        else:
            per = env.num_envs // len(self.agents)
            q = np.empty((env.num_envs, env.n_agents, env.n_actions), dtype=np.float32)
            for k, a in enumerate(self.agents):
                part = slice(k * per, (k + 1) * per)
                q[part], self.hidden[k] = greedy_q(a, obs[part], self.hidden[k], self.device)
        self.net_time += time.perf_counter() - t0
        self.net_cpu += time.thread_time() - c0
        return q

    def act(self, env: Any) -> tuple[np.ndarray, None]:
        actions, _ = env.choose(self.q_values(env))
        return actions, None


def load_model(
    run_dir: str | Path, device: str | torch.device = "cpu"
) -> tuple[TrainConfig, AgentNetwork, dict[str, Any]]:
    """``(config, agent network, checkpoint dict)`` of a run's ``checkpoints/model.pt``."""
    run_dir = Path(run_dir)
    path = rundir.files(run_dir).model
    if not path.is_file():
        _explain_missing_model(run_dir)
    d = ckpt.load(path, device)
    try:
        cfg = from_mapping(TrainConfig, d["config"])
        shapes = d["shapes"]
        agent = build_agent(
            cfg, tuple(shapes["obs_shape"]), int(shapes["n_agents"]), int(shapes["n_actions"])
        )
        weights = d["agent"]
    except KeyError as exc:
        raise CheckpointError(f"{path}: incomplete model checkpoint (no {exc} entry)") from None
    except (TypeError, ValueError) as exc:  # ConfigError is a ValueError
        raise CheckpointError(f"{path}: unusable model checkpoint ({exc})") from None
    ckpt.load_into(agent, weights, path, "agent network")
    return cfg, agent.to(device).eval(), d


def _explain_missing_model(run_dir: Path) -> None:
    """A CheckpointError saying why ``run_dir`` has no model to load, where that is known."""
    if not run_dir.is_dir():
        raise CheckpointError(f"{run_dir}: no such run directory")
    paths = rundir.files(run_dir)
    if paths.config.is_file() and "planner" in rundir.read_config(run_dir):
        raise CheckpointError(
            f"{run_dir}: a planner run; planners are not trained, nothing to load"
        )
    if not paths.checkpoints.is_dir():
        raise CheckpointError(
            f"{run_dir}: no checkpoints/ here (not a learner run, or a collected copy that "
            "keeps only config.yaml, metrics.csv and status.json)"
        )


def load_learned_policy(run_dir: str | Path, device: str = "cpu") -> LearnedPolicy:
    """The greedy policy of a learner's run directory (for heat maps, replays, evaluation).
    Any run directory, learner or planner: :func:`agvmarl.experiments.sources.load_policy`."""
    cfg, agent, _ = load_model(run_dir, device)
    return LearnedPolicy(agent, name=cfg.algo, device=device)
