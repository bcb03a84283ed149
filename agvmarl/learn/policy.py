"""A trained agent network as a :class:`agvmarl.policy.Policy`, and loading it from a run."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from agvmarl.config import from_mapping, load_yaml_mapping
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
        if tuple(env.obs_shape) != self.agent.obs_shape:  # e.g. another env.view_size
            raise ConfigError(
                f"{self.name} was trained on observations of shape {self.agent.obs_shape}; "
                f"this environment gives {tuple(env.obs_shape)} (keep its view_size)"
            )
        # The env's own agent count: a network trained on one layout may drive another.
        self.hidden = self.agent.init_hidden(env.num_envs, self.device, env.n_agents)

    def q_values(self, env: Any) -> np.ndarray:
        """``(B, N, A)`` Q-values for the current observations (advances the GRU state)."""
        if self.hidden is None or tuple(self.hidden.shape[:2]) != (env.num_envs, env.n_agents):
            self.reset(env)
        assert self.hidden is not None  # reset() sets it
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
    config = run_dir / "config.yaml"
    if config.is_file() and "planner" in load_yaml_mapping(config):
        raise CheckpointError(
            f"{run_dir}: a planner run; planners are not trained, nothing to load"
        )
    if not (run_dir / "checkpoints").is_dir():
        raise CheckpointError(
            f"{run_dir}: no checkpoints/ here (not a learner run, or a collected copy that "
            "keeps only config.yaml, metrics.csv and status.json)"
        )


def load_policy(run_dir: str | Path, device: str = "cpu") -> LearnedPolicy:
    """The greedy policy of a learner's run directory (for heat maps, replays, evaluation)."""
    cfg, agent, _ = load_model(run_dir, device)
    return LearnedPolicy(agent, name=cfg.algo, device=device)
