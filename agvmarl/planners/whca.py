"""Windowed Hierarchical Cooperative A* (WHCA*; Silver, AIIDE 2005), replanned every step.

AGVs plan one after another in a priority order; each runs A* in space-time (cell, t) over
a window of ``w`` steps against a reservation table of the cells (and the moves, for swaps)
that higher-priority AGVs reserved. The abstract distance ("hierarchical" part) is the
true shortest-path distance of the warehouse, which is also the cost to go beyond the
window. Only the first step of every plan is executed; everybody replans the next step.

Priority order: PICKING AGVs (they cannot move) first, then AGVs with a target, the one
whose current leg started earliest first, then idle AGVs. Finishing a leg sends an AGV to
the back of the queue, so the order rotates and no AGV starves. Ties (legs that started in
the same step) are broken by a random rank drawn per episode, *not* per step: an order that
changes every step lets two AGVs take turns pushing each other back for ever.

Consistency with SPEC §4 (an AGV may enter only a cell vacated by an *earlier* AGV in the
commit order): AGVs that have not planned yet are invisible to the reservation table (as in
WHCA*), so a higher AGV may plan to enter the cell of a lower one at t = 1; the lower one
then has to plan a way out (it cannot stay: that cell and time are reserved), which pushes
idle and lower AGVs out of the way. If it finds none, the first steps are resolved like the
sequential commit: a move into a cell whose occupant does not leave (or only by a swap or a
rotation) becomes STOP, recursively. The commit order then puts leaders first, so ``step``
overrides nothing.
"""

from __future__ import annotations

import heapq
import random

import numpy as np

from agvmarl.config import check_seed
from agvmarl.planners.common import Distances, actions_to_cells, commit_order
from agvmarl.planners.pibt import GridlockRescue
from agvmarl.sim.core import PICKING, WarehouseBatch
from agvmarl.sim.episodes import policy_keys


class WHCAPlanner:
    """WHCA* as a :class:`~agvmarl.sim.episodes.Policy`.

    Args:
        window: the planning window ``w`` in steps (>= 1).
        repair_rounds: replans of a step that put boxed-in AGVs first (see ``_plan_env``).
        max_expansions: nodes one A* search may expand; beyond, the deepest partial plan is
            used (a guard for crowded layouts; rarely reached).
        seed: seed of the tie-breakers (mixed with each environment's seed, episode and step:
            :func:`~agvmarl.sim.episodes.policy_keys`, so an episode depends on its own seed
            only).
        gridlock_steps: no AGV moving for this many steps while one has a task is a gridlock
            (counted in the episode metrics ``gridlocks`` and ``frozen_steps``).
        recover: in a gridlock, PIBT plans that warehouse for ``gridlock_steps`` steps
            (:class:`~agvmarl.planners.pibt.GridlockRescue`); crowded tight layouts can
            freeze every AGV for the rest of the episode otherwise.
    """

    name = "whca"

    def __init__(
        self,
        window: int = 8,
        seed: int = 0,
        repair_rounds: int = 2,
        max_expansions: int = 512,
        gridlock_steps: int = 20,
        recover: bool = True,
    ) -> None:
        if not isinstance(window, int) or window < 1:
            raise ValueError(f"window must be a positive integer, got {window!r}")
        if not isinstance(repair_rounds, int) or repair_rounds < 0:
            raise ValueError(f"repair_rounds must be a non-negative integer, got {repair_rounds!r}")
        if not isinstance(max_expansions, int) or max_expansions < 1:
            raise ValueError(f"max_expansions must be a positive integer, got {max_expansions!r}")
        self.window = window
        self.repair_rounds = repair_rounds
        self.max_expansions = max_expansions
        self.seed = check_seed(seed)  # 1.5 or -1 is an error, not seed 1
        self.gridlock_steps = gridlock_steps
        self.recover = recover
        self._rescue = GridlockRescue(self.seed, gridlock_steps, recover, hold=gridlock_steps)
        self._env: WarehouseBatch | None = None

    def reset(self, env: WarehouseBatch) -> None:
        B, N = env.num_envs, env.n_agents
        if self._env is not env:
            self._h: dict[tuple[int, bool], tuple[list[int], list[tuple[int, ...]]]] = {}
        self._env = env
        self._rescue.reset(env)
        self._py = random.Random(0)  # reseeded per environment and step in act
        self._dist = Distances(env)
        self._leg_start = np.zeros((B, N), dtype=np.int64)
        self._last_target = env.target.copy()
        self._clock = 0
        # (B, N) ranks: a random permutation per environment, drawn at the episode's start.
        self._tie = np.argsort(policy_keys(env, self.seed, "whca.ties", (N,)), axis=1)
        HW = env.n_cells
        passable = env.passable[:HW]
        nbr = env.neighbours[:HW, :4]
        self._nbrs = [[int(c) for c in row if c < HW and passable[c]] for row in nbr.tolist()]
        self._moves = [(*nb, c) for c, nb in enumerate(self._nbrs)]  # the 4 moves and STOP
        cols = env.layout.cols
        self._row = [c // cols for c in range(HW)]
        self._col = [c % cols for c in range(HW)]

    def _heuristic(
        self, b: int, target: int, loaded: bool, pos: int
    ) -> tuple[list[int], list[tuple[int, ...]]]:
        """Distances to ``target`` as a Python list, and for every cell its neighbours one
        step closer (both cached per target and load state)."""
        key = (target, loaded)
        entry = self._h.get(key)
        if entry is None:
            entry = self._tables(self._dist.row(target, loaded))
            if len(self._h) > 4096:  # bound the cache on very large layouts
                self._h.clear()
            self._h[key] = entry
        if loaded and entry[0][pos] > self._dist.big:
            return self._tables(self._dist.dynamic(b, target))  # enclosed target: shelves now
        return entry

    def _tables(self, row: np.ndarray) -> tuple[list[int], list[tuple[int, ...]]]:
        h = row.tolist()
        desc = [
            tuple(c for c in nb if h[c] == hc - 1) for nb, hc in zip(self._nbrs, h, strict=True)
        ]
        return h, desc

    def act(self, env: WarehouseBatch) -> tuple[np.ndarray, np.ndarray | None]:
        if self._env is not env:
            self.reset(env)
        self._clock += 1
        rescue = self._rescue.update(env)
        new_leg = env.target != self._last_target
        self._leg_start = np.where(new_leg, self._clock, self._leg_start)
        self._last_target = env.target.copy()
        rot = self._tie
        dest = env.pos.copy()
        order = np.tile(np.arange(env.n_agents), (env.num_envs, 1))
        HW = env.n_cells
        # Planning order: PICKING first, then by leg start (oldest first), idle AGVs last.
        keys = np.where(
            env.status == PICKING,
            -1,
            np.where(env.target >= 0, self._leg_start, self._clock + 1),
        )
        # The searches' random salts: one generator per environment and step, seeded from
        # its own counter-based key, so no environment's draws depend on another's.
        search_seeds = policy_keys(env, self.seed, "whca.search").tolist()
        for b in range(env.num_envs):
            if rescue[b]:
                continue  # PIBT plans it (below)
            self._py.seed(search_seeds[b])
            pos = env.pos[b].tolist()
            target = env.target[b].tolist()
            loaded = env.loaded[b].tolist()
            fixed = (env.status[b] == PICKING).tolist()
            has = [t >= 0 for t in target]
            plan_order = np.lexsort((rot[b], keys[b])).tolist()
            shelf = set(np.flatnonzero(env.shelf[b, :HW]).tolist())
            q = self._plan_env(b, pos, target, loaded, fixed, has, plan_order, shelf)
            dest[b] = q
            order[b] = commit_order(pos, q)
        return self._rescue.plan(env, rescue, actions_to_cells(env, dest), order)

    def episode_metrics(self, env: WarehouseBatch) -> dict[str, np.ndarray]:
        """``gridlocks`` and ``frozen_steps`` of every environment ``(B,)`` so far."""
        return self._rescue.metrics(env)

    def _plan_env(
        self,
        b: int,
        pos: list[int],
        target: list[int],
        loaded: list[bool],
        fixed: list[bool],
        has: list[bool],
        plan_order: list[int],
        shelf: set[int],
    ) -> list[int]:
        """Plan every AGV of env ``b`` in ``plan_order``; return their next cells.

        An AGV that must leave its cell at t = 1 (a higher AGV plans to enter it) but is boxed
        in stops that AGV too; then the boxed AGVs move to the front of the order and the
        step is planned again (at most ``repair_rounds`` times), which lets them clear the
        way first.
        """
        q, boxed = self._plan_once(b, pos, target, loaded, fixed, has, plan_order, shelf)
        for _ in range(self.repair_rounds):
            if not boxed:
                break
            front = set(boxed)
            plan_order = boxed + [i for i in plan_order if i not in front]
            q, boxed = self._plan_once(b, pos, target, loaded, fixed, has, plan_order, shelf)
        return resolve_first_steps(pos, q)

    def _plan_once(
        self,
        b: int,
        pos: list[int],
        target: list[int],
        loaded: list[bool],
        fixed: list[bool],
        has: list[bool],
        plan_order: list[int],
        shelf: set[int],
    ) -> tuple[list[int], list[int]]:
        """One pass of cooperative A*: next cells, and the AGVs that were boxed in."""
        w = self.window
        M = self._env.n_cells + 1 if self._env is not None else 0
        rv: set[int] = set()  # t*M + cell reserved
        re: set[int] = set()  # (t*M + from)*M + to: a move arriving at t
        q = list(pos)
        boxed: list[int] = []
        enters: dict[int, int] = {}  # cell -> the planned AGV that enters it at t = 1
        for i in plan_order:
            if fixed[i]:
                for t in range(1, w + 1):
                    rv.add(t * M + pos[i])
                continue
            must_leave = M + pos[i] in rv
            # SPEC §4 cannot execute rotations: if j enters i's cell at t = 1, and j' enters
            # j's cell, ..., i must not enter the cell of any of them. Block those cells at
            # t = 1 for i's search only.
            blocked: list[int] = []
            cell = pos[i]
            while cell in enters:
                cell = pos[enters[cell]]
                if M + cell not in rv:
                    rv.add(M + cell)
                    blocked.append(M + cell)
            if has[i]:
                h, desc = self._heuristic(b, target[i], loaded[i], pos[i])
                path, reached = self._astar(pos[i], target[i], h, desc, loaded[i], shelf, rv, re, M)
            else:
                path, reached = self._astar(pos[i], -1, None, None, False, shelf, rv, re, M)
            rv.difference_update(blocked)
            if path[1] != pos[i]:
                enters[path[1]] = i
            if must_leave and path[1] == pos[i]:
                boxed.append(i)
            for t in range(1, len(path)):
                rv.add(t * M + path[t])
                if path[t] != path[t - 1]:
                    re.add((t * M + path[t - 1]) * M + path[t])
            if reached:  # it will stay at its goal (e.g. picking) for the rest of the window
                for t in range(len(path), w + 1):
                    rv.add(t * M + path[-1])
            q[i] = path[1]
        return q, boxed

    def _astar(
        self,
        start: int,
        goal: int,
        h: list[int] | None,
        desc: list[tuple[int, ...]] | None,
        loaded: bool,
        shelf: set[int],
        rv: set[int],
        re: set[int],
        M: int,
    ) -> tuple[list[int], bool]:
        """Space-time A* from ``(start, 0)``.

        With a goal: ends on reaching it (cost t) or at t = w (cost w + h). Without one (idle
        AGV): ends at t = w, cost w + the Manhattan distance still to go back to ``start``
        beyond the window, so staying put is free and stepping aside costs only when it
        cannot be undone in time.

        Returns the cells for t = 0..T and whether the goal was reached (if the search
        dies out, the deepest partial path).
        """
        w = self.window
        fast = self._descent(start, goal, h, desc, loaded, shelf, rv, re, M)
        if fast is not None:
            return fast, h is not None and fast[-1] == goal
        heappush, heappop = heapq.heappush, heapq.heappop
        moves = self._moves
        if h is None:
            # Idle: f = w + what cannot be walked back (Manhattan) before the window ends.
            rows, cols = self._row, self._col
            r0, c0 = rows[start], cols[start]
            h = [abs(r - r0) + abs(c - c0) for r, c in zip(rows, cols, strict=True)]
            idle = True
        else:
            idle = False
        salt = self._py.getrandbits(20)
        # One integer heap key: f first, then deeper t first (dives along equal-cost paths),
        # then a pseudo-random tie-breaker; the node itself in the low bits.
        span = M * (w + 1)
        parent = {start: -1}  # key t*M + cell -> parent key (g = t is the same on any path)
        f0 = w if idle else h[start]
        heap = [((f0 * 16 + w) << 20 | salt) * span + start]
        best_key, best_rank = start, -1
        budget = self.max_expansions
        while heap and budget:
            budget -= 1
            item = heappop(heap)
            key = item % span
            t, cell = divmod(key, M)
            if t >= 1 and (cell == goal or t == w):
                return self._path(parent, key, M), cell == goal
            rank = t * span - (item // span >> 20)  # deepest, then lowest f
            if rank > best_rank:
                best_key, best_rank = key, rank
            t1 = t + 1
            base = t1 * M
            left = w - t1
            for nc in moves[cell]:
                k1 = base + nc
                if k1 in parent or k1 in rv:
                    continue
                if nc != cell:
                    if loaded and nc in shelf:
                        continue
                    if k1 * M + cell in re:
                        continue  # somebody moves nc -> cell arriving at t1: a swap
                parent[k1] = key
                f = (w + max(0, h[nc] - left)) if idle else t1 + h[nc]
                heappush(
                    heap, ((f * 16 + left) << 20 | ((nc * 2654435761 + salt) & 0xFFFFF)) * span + k1
                )
        path = self._path(parent, best_key, M)
        if len(path) < 2:
            path.append(start)  # boxed in: it stays, and resolve_first_steps sorts it out
        return path, False

    def _descent(
        self,
        start: int,
        goal: int,
        h: list[int] | None,
        desc: list[tuple[int, ...]] | None,
        loaded: bool,
        shelf: set[int],
        rv: set[int],
        re: set[int],
        M: int,
    ) -> list[int] | None:
        """The common case without A*: a conflict-free path that lowers ``h`` by one every
        step (optimal, since no path costs less than ``h[start]``), or staying put for an
        idle AGV. None when the first try meets a reservation."""
        w = self.window
        if h is None or desc is None:
            for t in range(1, w + 1):
                if t * M + start in rv:
                    return None
            return [start] * (w + 1)
        if start == goal:  # already there: arriving means staying one step
            return [start, start] if M + start not in rv else None
        flip = self._py.getrandbits(w + 1)
        path = [start]
        cell = start
        for t in range(1, w + 1):
            base = t * M
            options = desc[cell]
            if len(options) > 1 and (flip >> t) & 1:
                options = options[::-1]  # a random one of (usually at most two) descents
            for nc in options:
                if base + nc in rv or (loaded and nc in shelf) or (base + nc) * M + cell in re:
                    continue
                break
            else:
                return None
            path.append(nc)
            if nc == goal:
                return path
            cell = nc
        return path

    @staticmethod
    def _path(parent: dict[int, int], key: int, M: int) -> list[int]:
        cells = []
        while key != -1:
            cells.append(key % M)
            key = parent[key]
        cells.reverse()
        return cells


def resolve_first_steps(pos: list[int], dest: list[int]) -> list[int]:
    """The first steps that the sequential commit can execute, for one env.

    A move is kept iff its cell is empty now, or its occupant leaves (its own move is kept)
    and not for the mover's cell (a swap); a cycle of followers (a rotation) stops. Every
    other AGV stays. Returns the new ``dest`` (the input is not modified).
    """
    n = len(pos)
    occupant = {c: i for i, c in enumerate(pos)}
    dest = list(dest)
    state = [0] * n  # 0 unknown, 1 on the chain being walked, 2 decided
    leaves = [False] * n  # decided: moves out of its cell this step
    for start in range(n):
        chain: list[int] = []
        i = start
        while True:
            if state[i] == 2:
                verdict = leaves[i]
                break
            if state[i] == 1:  # back on the chain: a rotation
                verdict = False
                break
            if dest[i] == pos[i]:
                state[i], leaves[i] = 2, False
                verdict = False
                break
            state[i] = 1
            chain.append(i)
            k = occupant.get(dest[i], -1)
            if k < 0:
                verdict = True  # an empty cell
                break
            if dest[k] == pos[i]:
                verdict = False  # a swap
                break
            i = k
        # Each AGV of the chain enters the cell of the next: all move, or none does.
        for a in chain:
            state[a], leaves[a] = 2, verdict
            if not verdict:
                dest[a] = pos[a]
    return dest
