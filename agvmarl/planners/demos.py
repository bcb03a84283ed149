"""Recording a planner's episodes as demonstrations (:mod:`agvmarl.demos`) for behaviour
cloning: ``agvmarl baseline --planner whca --layout small --episodes 50 --demos FILE.npz``.

The episodes are those :func:`agvmarl.sim.episodes.evaluate` plays (same seeds, one batch,
full length), and recording only reads the state, so the metrics are the planner's own.
At every step, before the planner acts, each AGV's observation (the warehouse's
``observation`` option), the global state and the state mask are read; after it acts, the
sequential mask each AGV's action was checked against under the planner's commit order
(:func:`agvmarl.sim.masks.sequential_masks` given the joint action). The recorded action
is the planner's: one the environment overrode is recorded as STOP (valid under every
mask), so every recorded action is valid under its recorded mask.

``noise`` > 0 (DART-style noise injection, against the states a clone drifts into that a
planner never visits): each AGV's *executed* action is, with that probability, a uniformly
random action valid under its state mask instead of the planner's; the label stays the
planner's action at that state, and ``executed`` holds what was played.

``student`` (DAgger, dataset aggregation: against the same drift, on the states the learned
policy itself visits): a :class:`~agvmarl.sim.episodes.Policy` (a trained run, loaded as
``agvmarl eval`` loads one) plays every step in its own commit order, while the planner is
asked at every step too and labels the state with its action, recorded exactly as above
(the planner follows the student's trajectory, so its state between steps, e.g. WHCA*'s leg
starts and PIBT's priorities, is that of the visited states). The metrics are then the
student's; ``meta["agreement"]`` is the fraction of AGV-steps the student played the label.
"""

from __future__ import annotations

import numpy as np

from agvmarl.demos import Demos, warehouse_identity
from agvmarl.errors import ConfigError
from agvmarl.sim import masks
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import N_ACTIONS, WarehouseBatch
from agvmarl.sim.episodes import Policy, policy_uniform
from agvmarl.sim.grid import STOP
from agvmarl.sim.layout import Layout


def masks_under(env: WarehouseBatch, actions: np.ndarray, order: np.ndarray | None) -> np.ndarray:
    """``(B, N, 5)`` sequential masks of the joint ``actions (B, N)`` committed in ``order``
    (``(B, N)``, None: the environment's own), the state unchanged."""
    if order is None:
        return env.sequential_masks(actions)
    rank = np.argsort(np.asarray(order, dtype=np.int64), axis=1)
    claim = np.full(env.num_envs * (env.n_cells + 1), env.n_agents, dtype=np.int64)
    moves = masks.compute_moves(
        env.grid,
        env.pos,
        env.heading,
        env.loaded,
        env.shelf,
        env.status,
        env.occupancy(),
        rank,
        claim,
    )
    return masks.sequential_masks(moves, np.asarray(actions, dtype=np.int64))


def record_demos(
    planner: Policy,
    layout: str | Layout,
    episodes: int,
    first_seed: int,
    config: WarehouseConfig | None = None,
    state: bool = True,
    noise: float = 0.0,
    student: Policy | None = None,
) -> tuple[Demos, list[dict[str, float]]]:
    """Play ``episodes`` episodes (seeds ``first_seed`` …) of ``planner`` as one batch and
    record them; returns the demos and each episode's SPEC §7 metrics (plus the planner's
    own, e.g. ``gridlocks``). ``state``: record the global state too; ``noise``: the
    probability of a random executed action; ``student``: the policy that plays while the
    planner labels (both: the module docstring)."""
    if not 0.0 <= noise < 1.0:
        raise ConfigError(f"demos noise must be in [0, 1), got {noise}")
    if student is not None and noise > 0:
        raise ConfigError("demos: a student plays, or noise is injected, not both")
    env = WarehouseBatch(layout, num_envs=episodes, config=config or WarehouseConfig())
    env.reset(seed=[first_seed + i for i in range(episodes)])
    planner.reset(env)
    if student is not None:
        student.reset(env)
    E, N, A, T = episodes, env.n_agents, N_ACTIONS, env.config.max_steps
    states = np.empty((E, T, *env.state_shape), dtype=np.float16) if state else None
    out: dict[str, np.ndarray] = {
        "obs": np.empty((E, T, N, *env.obs_shape), dtype=np.float16),
        "mask": np.empty((E, T, N, A), dtype=bool),
        "state_mask": np.empty((E, T, N, A), dtype=bool),
        "action": np.empty((E, T, N), dtype=np.uint8),
        "executed": np.empty((E, T, N), dtype=np.uint8),
        "reward": np.empty((E, T, N), dtype=np.float32),
        "team": np.empty((E, T), dtype=np.float32),
        "terminated": np.zeros((E, T), dtype=bool),
        "truncated": np.zeros((E, T), dtype=bool),
    }
    overridden = agreed = 0
    for t in range(T):
        out["obs"][:, t] = env.observations()
        if states is not None:
            states[:, t] = env.state()
        state_mask = out["state_mask"][:, t] = env.state_mask()
        actions, order = planner.act(env)
        seq = out["mask"][:, t] = masks_under(env, actions, order)
        played, played_order = actions, order
        if student is not None:
            played, played_order = student.act(env)
        elif noise > 0:
            u = policy_uniform(env, 0, "demos.noise", (N, A + 1))
            pick = np.argmax(np.where(state_mask, u[..., :A], -1.0), axis=-1)
            played = np.where(u[..., A] < noise, pick, actions)
        result = env.step(played, played_order)
        label_ok = np.take_along_axis(seq, np.asarray(actions)[..., None], axis=-1)[..., 0]
        label = out["action"][:, t] = np.where(label_ok, actions, STOP)
        executed = out["executed"][:, t] = np.where(result.overridden, STOP, played)
        overridden += int((result.overridden & (played == actions)).sum())
        agreed += int((executed == label).sum())
        out["reward"][:, t] = result.rewards
        out["team"][:, t] = result.global_reward
        out["terminated"][:, t] = result.terminated
        out["truncated"][:, t] = result.truncated
    metrics = env.episode_metrics()
    metrics.pop("visits")
    own = getattr(planner, "episode_metrics", None)
    if callable(own):
        metrics.update(own(env))
    per_episode = [{k: float(v[e]) for k, v in metrics.items()} for e in range(E)]
    meta = {
        "teacher": planner.name,
        "student": None if student is None else student.name,
        "agreement": agreed / (E * T * N),
        "episode_seeds": [first_seed, first_seed + E - 1],
        "warehouse": warehouse_identity(env),
        "deliveries": float(np.mean([m["deliveries"] for m in per_episode])),
        "overridden_actions": overridden,
        "noise": noise,
    }
    return Demos(**out, state=states, meta=meta), per_episode
