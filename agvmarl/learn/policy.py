"""A trained agent network as a :class:`agvmarl.policy.Policy`, and loading it from a run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from agvmarl.config import from_mapping
from agvmarl.errors import CheckpointError, ConfigError
from agvmarl.learn import checkpoint as ckpt
from agvmarl.learn.config import TrainConfig
from agvmarl.learn.learner import build_agent
from agvmarl.learn.networks import AgentNetwork
from agvmarl.learn.rollout import greedy_q


class LearnedPolicy:
    """Greedy Q-values of a shared agent network; the environment picks the actions with
    ``env.choose`` (the warehouse's sequential mask). One GRU state per (env, agent),
    zeroed in :meth:`reset`."""

    def __init__(
        self, agent: AgentNetwork, name: str = "learned", device: str | torch.device = "cpu"
    ) -> None:
        self.agent = agent.eval()
        self.name = name
        self.device = torch.device(device)
        self.hidden: torch.Tensor | None = None

    def reset(self, env: Any) -> None:
        # The env's own agent count: a network trained on one layout may drive another.
        self.hidden = self.agent.init_hidden(env.num_envs, self.device, env.n_agents)

    def q_values(self, env: Any) -> np.ndarray:
        """``(B, N, A)`` Q-values for the current observations (advances the GRU state)."""
        if self.hidden is None or tuple(self.hidden.shape[:2]) != (env.num_envs, env.n_agents):
            self.reset(env)
        q, self.hidden = greedy_q(self.agent, env.observations(), self.hidden, self.device)
        return q

    def act(self, env: Any) -> tuple[np.ndarray, None]:
        actions, _ = env.choose(self.q_values(env))
        return actions, None


def load_model(
    run_dir: str | Path, device: str | torch.device = "cpu"
) -> tuple[TrainConfig, AgentNetwork, dict[str, Any]]:
    """``(config, agent network, checkpoint dict)`` of a run's ``checkpoints/model.pt``."""
    run_dir = Path(run_dir)
    path = run_dir / "checkpoints" / "model.pt"
    d = ckpt.load(path, device)
    try:
        cfg = from_mapping(TrainConfig, d["config"])
        shapes = d["shapes"]
        agent = build_agent(
            cfg, tuple(shapes["obs_shape"]), int(shapes["n_agents"]), int(shapes["n_actions"])
        )
    except (KeyError, TypeError, ConfigError) as exc:
        raise CheckpointError(f"{path}: incomplete model checkpoint ({exc})") from None
    ckpt.load_into(agent, d["agent"], path, "agent network")
    return cfg, agent.to(device).eval(), d


def load_policy(run_dir: str | Path, device: str = "cpu") -> LearnedPolicy:
    """The greedy policy of a learner's run directory (for heat maps, replays, evaluation)."""
    cfg, agent, _ = load_model(run_dir, device)
    return LearnedPolicy(agent, name=cfg.algo, device=device)
