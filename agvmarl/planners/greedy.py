"""Greedy shortest-path descent: every AGV takes the valid move that most shortens its
true shortest-path distance to its target, ties broken at random.

Vectorised over environments and AGVs: the scores go to ``env.choose``, so the sequential
mask of SPEC §4 (in the warehouse's own random commit order) keeps it collision-free.
"""

from __future__ import annotations

import numpy as np

from agvmarl.config import check_seed
from agvmarl.planners.common import Distances, candidate_cells
from agvmarl.planners.pibt import GridlockRescue
from agvmarl.sim.core import MOVE_DIR, N_ACTIONS, PICKING, STOP, WarehouseBatch
from agvmarl.sim.episodes import policy_uniform


class GreedyPlanner:
    """Greedy descent of the shortest-path distance.

    Score of an action = distance now − distance after it (+1 closer, 0 for STOP, −1
    farther), plus a random tie-breaker below 0.5. An AGV without a target (WAITING) stops,
    unless it stands on the target of another AGV or on the cell another AGV's best move
    leads to: then it moves to a random free neighbour (it gives way).

    ``patience``: after this many consecutive steps without getting closer, an AGV takes
    its best valid *move* even if it does not shorten its distance (it gives way), which
    breaks the head-on deadlocks of pure descent. ``None`` is pure descent (it can deadlock
    for ever in one-lane aisles).

    ``gridlock_steps``: no AGV moving for this many steps while one has a task is a gridlock
    (counted in the episode metrics ``gridlocks`` and ``frozen_steps``); with ``recover``,
    PIBT then plans that warehouse for ``gridlock_steps`` steps
    (:class:`~agvmarl.planners.pibt.GridlockRescue`).
    Tight layouts crowded with AGVs freeze pure greedy moves for good otherwise.

    The tie-breakers are drawn per environment and step (``seed`` mixed in:
    :func:`~agvmarl.sim.episodes.policy_uniform`), so an episode depends on its own seed only.
    """

    name = "greedy"

    def __init__(
        self,
        seed: int = 0,
        patience: int | None = 1,
        gridlock_steps: int = 20,
        recover: bool = True,
    ) -> None:
        if patience is not None and (not isinstance(patience, int) or patience < 1):
            raise ValueError(f"patience must be a positive integer or None, got {patience!r}")
        self.seed = check_seed(seed)  # 1.5 or -1 is an error, not seed 1
        self.patience = patience
        self.gridlock_steps = gridlock_steps
        self.recover = recover
        self._rescue = GridlockRescue(self.seed, gridlock_steps, recover, hold=gridlock_steps)
        self._stuck: np.ndarray | None = None
        self._dist: Distances | None = None

    def reset(self, env: WarehouseBatch) -> None:
        self._rescue.reset(env)
        self._dist = Distances(env)
        self._stuck = np.zeros((env.num_envs, env.n_agents), dtype=np.int64)
        self._last_dist = np.full((env.num_envs, env.n_agents), -1, dtype=np.int64)
        self._last_target = env.target.copy()

    def act(self, env: WarehouseBatch) -> tuple[np.ndarray, np.ndarray | None]:
        if self._dist is None or self._dist.env is not env or self._stuck is None:
            self.reset(env)
        assert self._dist is not None and self._stuck is not None
        rescue = self._rescue.update(env)
        cand, ok = candidate_cells(env)
        d = self._dist.candidates(cand)  # (B, N, 5); column 4 is the AGV's own cell
        has = env.target >= 0
        gain = (d[..., 4:5] - d).astype(np.float64)
        gain[..., 4] = 0.0
        # Column order of cand is N, E, S, W, self; scores are indexed by action.
        B, N = env.num_envs, env.n_agents
        scores_dir = gain + 0.5 * policy_uniform(env, self.seed, "greedy.ties", (N, 5))
        scores_dir[..., 4] = 0.25  # STOP sits mid-way in the tie-breaker range
        if self.patience is not None:
            # Progress bookkeeping: reset on a new target or a shorter distance.
            here = d[..., 4]
            fresh = (env.target != self._last_target) | (here < self._last_dist)
            self._stuck = np.where(fresh | ~has, 0, self._stuck + 1)
            self._last_dist, self._last_target = here, env.target.copy()
            give_way = has & (self._stuck >= self.patience)
            # Any move (even away) beats STOP for an AGV that has waited long enough.
            scores_dir[..., :4] += np.where(give_way, 2.0, 0.0)[..., None]
        # Idle AGVs stop, unless they stand on a cell that an AGV with a target wants next
        # (its best cell by distance alone) or on its target: then they step aside.
        best = np.argmax(np.where(ok, gain, -np.inf)[..., :4], axis=2)
        want = np.take_along_axis(cand, best[..., None], axis=2)[..., 0]
        wants = has & (np.take_along_axis(gain, best[..., None], axis=2)[..., 0] > 0)
        wanted = np.zeros((B, env.n_cells + 1), dtype=bool)
        bi = np.broadcast_to(np.arange(B)[:, None], want.shape)
        wanted[bi[wants], want[wants]] = True
        wanted[bi[has], env.target[has]] = True
        in_way = ~has & (env.status != PICKING) & wanted[np.arange(B)[:, None], env.pos]
        scores_dir[~has] = 0.0
        scores_dir[~has, 4] = 1.0
        aside = policy_uniform(env, self.seed, "greedy.aside", (N, 4))
        scores_dir[in_way, :4] = 2.0 + aside[in_way]
        scores_dir[~ok] = -1e9
        # Map direction columns to actions: action a of an AGV with heading h goes to
        # MOVE_DIR[h, a]; STOP is direction 4.
        dirs = MOVE_DIR[env.heading]  # (B, N, 5) direction of each action
        scores = np.take_along_axis(scores_dir, dirs, axis=2)
        assert scores.shape[-1] == N_ACTIONS and dirs[..., STOP].max() == 4
        actions, _ = env.choose(scores)
        return self._rescue.plan(env, rescue, actions, None)

    def episode_metrics(self, env: WarehouseBatch) -> dict[str, np.ndarray]:
        """``gridlocks`` and ``frozen_steps`` of every environment ``(B,)`` so far."""
        return self._rescue.metrics(env)
