"""Priority Inheritance with Backtracking (PIBT; Okumura et al., IJCAI 2019 / AIJ 2022),
adapted to the warehouse.

Every step, AGVs in decreasing priority pick their next cell: the candidates (the four
neighbours and the own cell) in increasing distance to the target. Taking a cell held by an
AGV that has not chosen yet makes that AGV inherit the priority and choose next, with the
taker's cell forbidden to it (no swap); if it finds no cell, it stays and the taker
backtracks to its next candidate. The priority of an AGV with a target rises by one each step
until it finishes its leg (then drops to a random ε in [0, 1)), so every AGV eventually
outranks the others and gets through.

Adaptations:
    * loaded AGVs never consider cells with a resting shelf (SPEC §1); PICKING AGVs are fixed;
    * idle AGVs (WAITING, no target) have the lowest priority, prefer to stay, and when
      pushed prefer storage cells, i.e. they park out of the aisles;
    * SPEC §4 lets an AGV enter a cell only after its occupant (earlier in the commit order)
      has left, so rotations (cycles of followers) cannot happen: a candidate cell held by an
      AGV on the current inheritance chain is skipped. The commit order puts leaders first.
    * among candidates at the same distance, free cells come before occupied ones (fewer
      pushes), then a random tie-breaker;
    * an AGV with a target that stays on the cell another AGV wanted most (its push failed)
      gets a priority above that AGV's for the next step, so it can push that AGV aside
      (plain PIBT's fixed order deadlocks when the top AGV's goal is a dead end held by an
      AGV whose only exit is the top AGV's cell).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from agvmarl.config import check_seed
from agvmarl.planners.common import (
    Distances,
    GridlockWatch,
    actions_to_cells,
    candidate_cells,
    commit_order,
)
from agvmarl.sim.core import PICKING, WarehouseBatch
from agvmarl.sim.episodes import policy_uniform


class PIBTPlanner:
    """PIBT as a :class:`~agvmarl.sim.episodes.Policy`.

    Args:
        seed: seed of the tie-breakers (mixed with each environment's seed, episode and step:
            :func:`~agvmarl.sim.episodes.policy_uniform`).
        max_depth: longest chain of priority inheritance tried in one step (recursion guard).
        gridlock_steps: steps without any AGV moving, while one has a task, that count as a
            gridlock (reported in the episode metrics ``gridlocks`` and ``frozen_steps``;
            PIBT's rising priorities resolve them on their own, so it does nothing else).
    """

    name = "pibt"

    def __init__(self, seed: int = 0, max_depth: int = 256, gridlock_steps: int = 20) -> None:
        if not isinstance(max_depth, int) or max_depth < 1:
            raise ValueError(f"max_depth must be a positive integer, got {max_depth!r}")
        self.seed = check_seed(seed)  # 1.5 or -1 is an error, not seed 1
        self.max_depth = max_depth
        self.gridlock_steps = gridlock_steps
        self._watch = GridlockWatch(gridlock_steps)
        self._env: WarehouseBatch | None = None

    def reset(self, env: WarehouseBatch) -> None:
        B, N = env.num_envs, env.n_agents
        self._env = env
        self._dist = Distances(env)
        self._eps = policy_uniform(env, self.seed, "pibt.epsilon", (N,))
        self._prio = np.zeros((B, N), dtype=np.float64)
        self._last_target = env.target.copy()
        self._watch.reset(env)

    def episode_metrics(self, env: WarehouseBatch) -> dict[str, np.ndarray]:
        """``gridlocks`` and ``frozen_steps`` of every environment ``(B,)`` so far."""
        return self._watch.metrics(env)

    # ------------------------------------------------------------------ preferences
    def _preferences(self, env: WarehouseBatch) -> tuple[np.ndarray, np.ndarray]:
        """Candidate cells ``(B, N, 5)`` sorted by preference and their validity."""
        cand, ok = candidate_cells(env)
        d = self._dist.candidates(cand).astype(np.float64)
        has = env.target >= 0
        # Cells held now by another AGV (the own cell, column 4, is not "occupied").
        occupied = np.zeros(cand.shape, dtype=bool)
        B = env.num_envs
        occ_grid = np.zeros((B, env.n_cells + 1), dtype=bool)
        occ_grid[np.arange(B)[:, None], env.pos] = True
        occupied[..., :4] = np.take_along_axis(
            occ_grid, cand[..., :4].reshape(B, -1), axis=1
        ).reshape(cand[..., :4].shape)
        noise = policy_uniform(env, self.seed, "pibt.noise", cand.shape[1:])
        key = d + 0.5 * occupied + 0.4 * noise
        # Idle AGVs: stay first, then storage cells (out of the aisles), then the rest.
        storage = env.is_storage[cand]
        idle_key = np.where(storage, 1.0, 2.0) + 0.5 * noise
        idle_key[..., 4] = 0.0
        key = np.where(has[..., None], key, idle_key)
        ok = ok & (d <= self._dist.big)
        key = np.where(ok, key, np.inf)
        rank = np.argsort(key, axis=2)
        return np.take_along_axis(cand, rank, axis=2), np.take_along_axis(ok, rank, axis=2)

    # ------------------------------------------------------------------ acting
    def act(self, env: WarehouseBatch) -> tuple[np.ndarray, np.ndarray | None]:
        if self._env is not env:
            self.reset(env)
        self._watch.update(env)
        self.observe(env)
        dest, order = self.plan(env, range(env.num_envs))
        return actions_to_cells(env, dest), order

    def observe(self, env: WarehouseBatch) -> None:
        """Bring the priorities to the current step (once per step, before :meth:`plan`)."""
        if self._env is not env:
            self.reset(env)
        new_leg = env.target != self._last_target
        self._prio = np.where(new_leg, 0.0, self._prio + 1.0)
        self._last_target = env.target.copy()

    def plan(self, env: WarehouseBatch, envs: Iterable[int]) -> tuple[np.ndarray, np.ndarray]:
        """Next cells ``(B, N)`` and commit orders ``(B, N)`` for the environments ``envs``
        (the others stay, in index order): PIBT as another planner's fallback plans only
        the environments that it is asked to."""
        has = env.target >= 0
        prio = np.where(has, self._prio + self._eps, -1.0 + self._eps)
        cells, valid = self._preferences(env)
        fixed = env.status == PICKING
        dest = env.pos.copy()
        order = np.tile(np.arange(env.n_agents), (env.num_envs, 1))
        pos_all = env.pos.tolist()
        cells = np.where(valid, cells, -1)  # invalid candidates sort last; skipped below
        roots_all = np.argsort(-prio, axis=1, kind="stable").tolist()
        cells_all, fixed_all = cells.tolist(), fixed.tolist()
        planned = np.zeros(env.num_envs, dtype=bool)
        for b in envs:
            q = self._plan(pos_all[b], cells_all[b], fixed_all[b], roots_all[b])
            order[b] = commit_order(pos_all[b], q)
            dest[b] = q
            planned[b] = True
        self._promote_blockers(env, cells[..., 0], dest, has & planned[:, None], fixed)
        return dest, order

    def _promote_blockers(
        self,
        env: WarehouseBatch,
        first: np.ndarray,
        dest: np.ndarray,
        has: np.ndarray,
        fixed: np.ndarray,
    ) -> None:
        """An AGV with a target that stays on the cell another AGV wanted most (so its push
        failed) plans before that AGV next step: its priority is raised above the other's.

        Plain PIBT fixes the relative order of AGVs until one finishes its leg, so when the
        top AGV's goal is held by an AGV whose only way out is the top AGV's own cell (a
        storage cell off a one-lane aisle, say) the top AGV stays for ever and so does
        everybody. Promoting the blocker lets it push the top AGV aside instead.

        Args:
            first: ``(B, N)`` every AGV's preferred cell this step (-1 for none).
            dest: ``(B, N)`` the cells chosen.
        """
        B = env.num_envs
        occ = np.full((B, env.n_cells + 1), -1, dtype=np.int64)
        occ[np.arange(B)[:, None], env.pos] = np.arange(env.n_agents)
        wanted = has & ~fixed & (first >= 0) & (first != env.pos) & (dest != first)
        if not wanted.any():
            return
        b, i = np.nonzero(wanted)
        k = occ[b, first[b, i]]
        ok = k >= 0
        b, i, k = b[ok], i[ok], k[ok]
        stuck = (dest[b, k] == env.pos[b, k]) & has[b, k] & ~fixed[b, k]
        b, i, k = b[stuck], i[stuck], k[stuck]
        np.maximum.at(self._prio, (b, k), self._prio[b, i] + 1.0)

    def _plan(
        self, pos: list[int], cands: list[list[int]], fixed: list[bool], roots: list[int]
    ) -> list[int]:
        """PIBT for one warehouse: the next cell of every AGV (vertex- and swap-free)."""
        n = len(pos)
        occ = {c: i for i, c in enumerate(pos)}
        nxt: dict[int, int] = {}
        q = [-1] * n
        for i in range(n):
            if fixed[i]:
                q[i] = pos[i]
                nxt[pos[i]] = i
        on_chain = [False] * n
        max_depth = self.max_depth

        def pibt(i: int, parent: int, depth: int) -> bool:
            on_chain[i] = True
            parent_cell = pos[parent] if parent >= 0 else -1
            for c in cands[i]:
                if c < 0:
                    break  # invalid candidates come last
                if c in nxt or c == parent_cell:
                    continue  # taken for the next step, or a swap with the parent
                k = occ.get(c, -1)
                if k < 0 or k == i:
                    q[i] = c
                    nxt[c] = i
                    on_chain[i] = False
                    return True
                if q[k] >= 0:
                    # k has chosen and leaves c (else c would be in nxt): follow it, unless
                    # k is on this chain (a rotation, impossible under SPEC §4).
                    if on_chain[k]:
                        continue
                    q[i] = c
                    nxt[c] = i
                    on_chain[i] = False
                    return True
                if depth >= max_depth:
                    continue
                q[i] = c
                nxt[c] = i
                if pibt(k, i, depth + 1):
                    on_chain[i] = False
                    return True
                q[i] = -1  # k stays on c (it now holds nxt[c]); try the next candidate
            q[i] = pos[i]
            nxt[pos[i]] = i  # may evict the parent's claim: the parent then backtracks
            on_chain[i] = False
            return False

        for i in roots:
            if q[i] < 0:
                pibt(i, -1, 0)
        return q


class GridlockRescue:
    """What greedy and WHCA* do about gridlocks: notice them (:class:`GridlockWatch`) and,
    with ``recover``, let PIBT plan each environment in one for ``hold`` steps, after which
    the planner takes over again.

    PIBT never freezes: its priorities rise every step until an AGV gets through, so a few
    of its steps loosen a knot that the other planners would keep for the rest of the
    episode. Its priorities are kept current every step (:meth:`PIBTPlanner.observe`), so
    they are those of a PIBT that had planned all along.
    """

    def __init__(self, seed: int, steps: int, recover: bool, hold: int) -> None:
        if not isinstance(recover, bool):
            raise ValueError(f"recover must be true or false, got {recover!r}")
        self.watch = GridlockWatch(steps)
        self.recover = recover
        self.hold = hold
        self._pibt = PIBTPlanner(seed=seed, gridlock_steps=steps) if recover else None

    def reset(self, env: WarehouseBatch) -> None:
        self.watch.reset(env)
        self._left = np.zeros(env.num_envs, dtype=np.int64)
        if self._pibt is not None:
            self._pibt.reset(env)

    def update(self, env: WarehouseBatch) -> np.ndarray:
        """``(B,)`` bool: the environments PIBT plans this step (call once per step)."""
        locked = self.watch.update(env)
        if self._pibt is None:
            return np.zeros(env.num_envs, dtype=bool)
        self._pibt.observe(env)
        self._left = np.where(locked, self.hold, np.maximum(self._left - 1, 0))
        return self._left > 0

    def plan(
        self, env: WarehouseBatch, rescue: np.ndarray, actions: np.ndarray, order: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``actions`` ``(B, N)`` and ``order`` (None: the warehouse's own) with the
        environments ``rescue`` ``(B,)`` planned by PIBT instead."""
        if self._pibt is None or not rescue.any():
            return actions, order
        envs = np.flatnonzero(rescue)
        dest, pibt_order = self._pibt.plan(env, envs.tolist())
        actions = actions.copy()
        actions[envs] = actions_to_cells(env, dest)[envs]
        order = (env.order if order is None else order).copy()
        order[envs] = pibt_order[envs]
        return actions, order

    def metrics(self, env: WarehouseBatch) -> dict[str, np.ndarray]:
        return self.watch.metrics(env)
