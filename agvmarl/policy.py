"""Policies over the batched warehouse and the one evaluation loop every layer uses.

A policy maps the current state of a :class:`~agvmarl.sim.core.WarehouseBatch` to a joint
action. Learned policies score actions from observations and let the environment pick under
the sequential mask; planners read the ground truth and may also fix the commit order.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from agvmarl.config import check_count
from agvmarl.errors import AgvmarlError, ConfigError
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import N_ACTIONS, SCALAR_METRICS, WarehouseBatch
from agvmarl.sim.layout import Layout

# Columns of a run directory's metrics.csv (docs/ARCHITECTURE.md): one row per evaluation.
METRIC_COLUMNS = ("training_step", "env_steps", "wall_time_s", *SCALAR_METRICS)


@runtime_checkable
class Policy(Protocol):
    """What evaluation, heat maps, replays and baselines need of a controller."""

    name: str

    def reset(self, env: WarehouseBatch) -> None:
        """Called after ``env.reset()``, before the first ``act`` of an episode."""

    def act(self, env: WarehouseBatch) -> tuple[np.ndarray, np.ndarray | None]:
        """``(actions (B, N) int, order (B, N) or None)`` for the current step."""


class RandomPolicy:
    """Uniformly random valid actions, drawn under the sequential mask."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self._rng = np.random.default_rng(seed)

    def reset(self, env: WarehouseBatch) -> None:
        return None

    def act(self, env: WarehouseBatch) -> tuple[np.ndarray, np.ndarray | None]:
        scores = self._rng.random((env.num_envs, env.n_agents, N_ACTIONS))
        actions, _ = env.choose(scores)
        return actions, None


@dataclass
class EpisodeResults:
    """Per-episode metrics of an evaluation, their means and the summed visit counts.

    ``episodes``: one dict of SPEC §7 scalars per episode; ``visits``: ``(rows, cols)``
    visits summed over the episodes; ``frames``: snapshots of episode 0 (if recorded).
    """

    episodes: list[dict[str, float]]
    visits: np.ndarray
    frames: list[dict[str, object]] = field(default_factory=list)

    def mean(self) -> dict[str, float]:
        keys = self.episodes[0].keys() if self.episodes else []
        return {
            k: float(np.nanmean([e[k] for e in self.episodes]))
            if any(np.isfinite(e[k]) for e in self.episodes)
            else float("nan")
            for k in keys
        }


def run_episodes(
    policy: Policy,
    layout: str | Layout,
    episodes: int = 5,
    seed: int = 0,
    config: WarehouseConfig | Mapping[str, Any] | None = None,
    record: bool = False,
) -> EpisodeResults:
    """Run ``episodes`` full episodes (seeds ``seed … seed+episodes-1``) as one batch."""
    if not (callable(getattr(policy, "reset", None)) and callable(getattr(policy, "act", None))):
        raise ConfigError(
            f"policy must have reset(env) and act(env) (a Policy: make_planner(name), "
            f"load_policy(run), RandomPolicy()), got {type(policy).__name__}"
        )
    episodes = check_count(episodes, "episodes")
    env = WarehouseBatch(layout, num_envs=episodes, config=config)
    env.reset(seed=seed)
    policy.reset(env)
    frames = [env.snapshot(0)] if record else []
    while True:
        actions, order = policy.act(env)
        result = env.step(actions, order=order)
        if record:
            frames.append(env.snapshot(0))
        if result.truncated.all():
            break
    metrics = env.episode_metrics()
    visits = metrics.pop("visits")
    per_episode = [{k: float(v[i]) for k, v in metrics.items()} for i in range(episodes)]
    return EpisodeResults(per_episode, visits.sum(axis=0), frames)


def load_policy(run_dir: str | Path, device: str = "cpu") -> Policy:
    """The policy of a run directory: a trained learner, or a planner's baseline run."""
    import yaml

    run_dir = Path(run_dir)
    cfg_path = run_dir / "config.yaml"
    if not cfg_path.is_file():
        raise AgvmarlError(f"{run_dir}: not a run directory (no config.yaml)")
    try:
        cfg = yaml.safe_load(cfg_path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise AgvmarlError(f"{cfg_path}: not valid YAML ({exc})") from exc
    if "planner" in cfg:
        from agvmarl.planners import make_planner

        return make_planner(cfg["planner"], **cfg.get("planner_options", {}))
    from agvmarl.learn import load_policy as load_learned

    return load_learned(run_dir, device=device)
