"""Policies over the batched warehouse and the one evaluation loop every layer uses.

A policy maps the current state of a :class:`~agvmarl.sim.core.WarehouseBatch` to a joint
action. Learned policies score actions from observations and let the environment pick under
the sequential mask; planners read the ground truth and may also fix the commit order.

:func:`evaluate` plays full episodes of a policy in one batch and returns an
:class:`EvalResult`; ``agvmarl simulate``, ``baseline``, ``eval``, the learners' periodic
evaluation, heat maps, replays and transfer tables all go through it.
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from agvmarl.config import check_count, check_seed
from agvmarl.errors import ConfigError
from agvmarl.limits import MAX_EPISODES, check_at_most
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import N_ACTIONS, SCALAR_METRICS, WarehouseBatch
from agvmarl.sim.layout import Layout
from agvmarl.sim.rng import GOLDEN, keys, mix64, uniform


@runtime_checkable
class Policy(Protocol):
    """What evaluation, heat maps, replays and baselines need of a controller.

    A policy may also have ``episode_metrics(env) -> {name: (B,) array}``, metrics of its
    own (the planners' ``gridlocks`` and ``frozen_steps``) that :func:`evaluate` asks for
    once the episodes have ended (:attr:`EvalResult.policy_metrics`).
    """

    name: str

    def reset(self, env: WarehouseBatch) -> None:
        """Called after ``env.reset()``, before the first ``act`` of an episode."""

    def act(self, env: WarehouseBatch) -> tuple[np.ndarray, np.ndarray | None]:
        """``(actions (B, N) int, order (B, N) or None)`` for the current step."""


def policy_keys(
    env: WarehouseBatch, seed: int, stream: str, shape: tuple[int, ...] = ()
) -> np.ndarray:
    """``(B, *shape)`` uint64 random keys of a policy's draw named ``stream`` for the current
    step of every environment.

    Counter-based like the simulator's own draws (:mod:`agvmarl.sim.rng`): a hash of the
    policy's ``seed``, the environment's seed, episode and step, the stream and the index.
    So environment b's draws depend on its own episode only, not on the other environments
    of the batch nor on its place in it, and a policy needs no generator state. The stream
    name is hashed to a purpose id with the top bit set, apart from the simulator's
    :class:`~agvmarl.sim.rng.Draw` ids, so a policy's draws never repeat the simulator's.
    """
    purpose = zlib.crc32(stream.encode()) | 0x80000000
    salt = mix64(np.array(int(seed) & 0xFFFFFFFFFFFFFFFF, dtype=np.uint64) + GOLDEN)
    seeds = mix64(np.asarray(env.seeds, dtype=np.uint64) ^ salt)
    return keys(seeds, env.episode, env.t, purpose, shape)


def policy_uniform(
    env: WarehouseBatch, seed: int, stream: str, shape: tuple[int, ...] = ()
) -> np.ndarray:
    """``(B, *shape)`` floats in [0, 1) from :func:`policy_keys` (53 random bits each)."""
    return uniform(policy_keys(env, seed, stream, shape))


class RandomPolicy:
    """Uniformly random valid actions, drawn under the sequential mask.

    The scores come from :func:`policy_uniform`, so each environment's episode depends on
    its own seed (and ``seed``) only, whatever the batch it plays in.
    """

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.seed = check_seed(seed)

    def reset(self, env: WarehouseBatch) -> None:
        return None

    def act(self, env: WarehouseBatch) -> tuple[np.ndarray, np.ndarray | None]:
        scores = policy_uniform(env, self.seed, "random.scores", (env.n_agents, N_ACTIONS))
        actions, _ = env.choose(scores)
        return actions, None


@dataclass
class EvalResult:
    """Per-episode metrics of an evaluation, their means and the summed visit counts.

    ``episodes``: one dict of metrics per episode (the SPEC §7 scalars for our warehouse,
    what the environment reports otherwise); ``visits``: ``(rows, cols)`` visits summed over
    the episodes (None for an environment without them); ``frames``: snapshots of episode 0
    (if recorded); ``policy_metrics``: one dict per episode of the policy's own metrics (the
    planners' ``gridlocks`` and ``frozen_steps``), empty for a policy without any. They stay
    apart so that every policy's ``episodes`` have the same keys (tables compare them);
    :meth:`with_policy_metrics` joins them.
    """

    episodes: list[dict[str, float]]
    visits: np.ndarray | None = None
    frames: list[dict[str, object]] = field(default_factory=list)
    policy_metrics: list[dict[str, float]] = field(default_factory=list)

    def with_policy_metrics(self) -> EvalResult:
        """This result with each episode's policy metrics added to its ``episodes`` entry
        (and so to :attr:`mean`), as ``agvmarl baseline`` reports them."""
        if not self.policy_metrics:
            return self
        joined = [{**e, **p} for e, p in zip(self.episodes, self.policy_metrics, strict=True)]
        return EvalResult(joined, self.visits, self.frames)

    @property
    def mean(self) -> dict[str, float]:
        """The mean of every metric over the episodes, ignoring NaN (a metric an episode
        leaves undefined, e.g. a path length without a finished leg, or one it does not
        report); NaN when no episode defines it. Keys: the SPEC §7 metrics first, in their
        order, then the others in the episodes' order."""
        if not self.episodes:
            return {}
        first = self.episodes[0]
        keys = [k for k in SCALAR_METRICS if k in first] + [
            k for k in first if k not in SCALAR_METRICS
        ]
        out = {}
        for k in keys:
            values = np.array([e.get(k, np.nan) for e in self.episodes], dtype=np.float64)
            out[k] = float(np.nanmean(values)) if np.isfinite(values).any() else float("nan")
        return out


def evaluate(
    policy: Policy,
    env: str | Layout | Callable[[int], Any],
    episodes: int = 5,
    seed: int | Sequence[int] = 0,
    config: WarehouseConfig | Mapping[str, Any] | None = None,
    record: bool = False,
    max_steps: int | None = None,
) -> EvalResult:
    """Play ``episodes`` full episodes of ``policy`` as one batch, one per environment
    (at most :data:`agvmarl.limits.MAX_EPISODES`).

    Args:
        policy: a :class:`Policy` (``make_planner(name)``, a run's policy, ``RandomPolicy()``).
        env: a layout (built-in name, file or :class:`Layout`): our warehouse, ``episodes``
            environments with ``config``; or a factory ``num_envs -> batch`` of any
            environment with the batched API (``num_envs``, ``reset(seed)``, ``step``,
            ``episode_metrics``; ``snapshot`` to record), e.g. a learner's ``EnvSpec.make``.
        seed: the first episode's seed (episode i plays ``seed + i``) or one seed per episode.
        config: warehouse options (only with a layout).
        record: keep a snapshot of environment 0 before the first and after every step.
        max_steps: stop after this many steps even if episodes are still running (None: play
            until every episode has ended, by termination or time limit).
    """
    if not (callable(getattr(policy, "reset", None)) and callable(getattr(policy, "act", None))):
        raise ConfigError(
            f"policy must have reset(env) and act(env) (a Policy: make_planner(name), "
            f"load_policy(run), RandomPolicy()), got {type(policy).__name__}"
        )
    episodes = check_count(episodes, "episodes")
    # One environment per episode, all at once: refused here, before they are built (the
    # warehouse also checks the batch's memory).
    check_at_most(
        episodes, MAX_EPISODES, "episodes", "agvmarl.limits.MAX_EPISODES: they run as one batch"
    )
    if isinstance(env, str | Layout):
        batch = WarehouseBatch(env, num_envs=episodes, config=config)
    elif config is not None:
        raise ConfigError("evaluate: warehouse options (config) go with a layout, not a factory")
    else:
        batch = env(episodes)
    batch.reset(seed=seed)
    policy.reset(batch)
    frames = [batch.snapshot(0)] if record else []
    active = np.ones(batch.num_envs, dtype=bool)
    steps = 0
    while active.any() and (max_steps is None or steps < max_steps):
        actions, order = policy.act(batch)
        # The batched API's step takes the commit order only where a policy sets one.
        result = batch.step(actions) if order is None else batch.step(actions, order=order)
        steps += 1
        if record:
            frames.append(batch.snapshot(0))
        active &= ~(np.asarray(result.terminated) | np.asarray(result.truncated))
    metrics = batch.episode_metrics()
    visits = metrics.pop("visits", None)
    n = batch.num_envs
    per_episode = [{k: float(v[i]) for k, v in metrics.items()} for i in range(n)]
    own = getattr(policy, "episode_metrics", None)
    mine = own(batch) if callable(own) else {}
    per_policy = [{k: float(v[i]) for k, v in mine.items()} for i in range(n)] if mine else []
    visits_sum = None if visits is None else visits.sum(axis=0)
    return EvalResult(per_episode, visits_sum, frames, per_policy)


__all__ = ["EvalResult", "Policy", "RandomPolicy", "evaluate", "policy_keys", "policy_uniform"]
