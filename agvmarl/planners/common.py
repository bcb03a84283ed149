"""What every planner needs: heading-relative actions, distances, commit orders, gridlocks.

Planners read the warehouse's public state (``pos``, ``heading``, ``status``, ``loaded``,
``target``, ``shelf``, ``neighbours``, ``passable``, ``shortest_distances``) and never write
to it. Cells are flat indices; ``env.n_cells`` is the off-grid sentinel of the neighbour table.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agvmarl.sim.core import MOVE_DIR, N_ACTIONS, PICKING, STOP, WarehouseBatch
from agvmarl.sim.grid import breadth_first

# ACTION_FOR[h, d]: the action that moves an AGV with heading h in direction d (0..3 = N, E,
# S, W); d = 4 ("stay") is STOP. It inverts MOVE_DIR, whatever the action numbering is.
ACTION_FOR = np.full((4, 5), STOP, dtype=np.int64)
for _h in range(4):
    for _a in range(N_ACTIONS):
        ACTION_FOR[_h, MOVE_DIR[_h, _a]] = _a


def unreachable_threshold(env: WarehouseBatch) -> int:
    """Distances above this are the core's "unreachable" marker (no path has more steps)."""
    return int(env.n_cells)


def actions_to_cells(env: WarehouseBatch, dest: np.ndarray) -> np.ndarray:
    """``(B, N)`` heading-relative actions that take every AGV to ``dest`` ``(B, N)``.

    ``dest`` must be the AGV's own cell (STOP) or one of its four neighbours.
    """
    nbr = env.neighbours[env.pos]  # (B, N, 5): N, E, S, W, self
    hit = nbr == dest[..., None]
    if not hit.any(axis=2).all():
        raise ValueError("a destination is neither the AGV's cell nor a neighbour of it")
    # Prefer "self" (column 4) when dest == pos, whatever else matches (sentinel cells).
    direction = np.where(dest == env.pos, 4, np.argmax(hit, axis=2))
    return ACTION_FOR[env.heading, direction]


def commit_order(pos: Sequence[int], dest: list[int]) -> list[int]:
    """A commit order (SPEC §4) under which every move to ``dest`` is valid, for one env.

    An AGV that enters a cell its current occupant leaves must commit after that occupant
    (leaders first). Moves are vertex- and swap-conflict free by the caller's construction;
    a cycle of followers (a rotation, which SPEC §4 cannot realise) is stopped in place:
    every member's cell is entered only by another member, so stopping all of them is safe.
    ``dest`` is modified in place for those AGVs.

    Args:
        pos: ``(N,)`` current cells.
        dest: ``(N,)`` next cells (``dest[i] == pos[i]`` stays).

    Returns:
        the agent indices in commit order.
    """
    n = len(pos)
    occupant = {c: i for i, c in enumerate(pos)}
    follows = [-1] * n  # the agent whose cell i enters (it must commit first)
    for i in range(n):
        if dest[i] != pos[i]:
            k = occupant.get(dest[i], -1)
            if k >= 0 and k != i:
                follows[i] = k
    state = [0] * n  # 0 new, 1 on the current chain, 2 placed
    order: list[int] = []
    for start in range(n):
        if state[start]:
            continue
        chain = []
        i = start
        while i >= 0 and state[i] == 0:
            state[i] = 1
            chain.append(i)
            i = follows[i]
        if i >= 0 and state[i] == 1:
            # The walk closed a cycle: from i to the end of the chain.
            cycle = chain[chain.index(i) :]
            for a in cycle:
                dest[a] = pos[a]
                follows[a] = -1
        # Leaders first: the chain's last element is followed by the one before it.
        for a in reversed(chain):
            state[a] = 2
            order.append(a)
    return order


def candidate_cells(env: WarehouseBatch) -> tuple[np.ndarray, np.ndarray]:
    """Every AGV's neighbour cells and itself, ``(B, N, 5)`` (N, E, S, W, self), and whether
    each is enterable by that AGV alone (grid, passability, shelves, picking) ``(B, N, 5)``.
    """
    cand = env.neighbours[env.pos]
    ok = env.passable[cand].copy()
    if env.loaded.any():
        shelf_at = np.take_along_axis(env.shelf, cand.reshape(env.num_envs, -1), axis=1)
        ok &= ~(env.loaded[..., None] & shelf_at.reshape(cand.shape))
    ok[..., 4] = True
    ok[env.status == PICKING, :4] = False
    return cand, ok


class Distances:
    """Shortest-path distances of cells to AGV targets, from the warehouse's own tables.

    Unloaded AGVs use the static graph (every passable cell). Loaded AGVs use the core's
    static loaded graph (storage cells only as first or last cell); when that graph cannot
    reach a target (a storage cell enclosed by others), a breadth-first search over the
    cells free of shelves *now* replaces it for that AGV and step.
    """

    # Layouts up to this many cells keep a table with one row per (target, load) key (lazy
    # rows, (2*cells, cells+1) int32), so that every lookup of a step is one gather.
    TABLE_CELLS = 1024

    def __init__(self, env: WarehouseBatch) -> None:
        self.env = env
        self.big = unreachable_threshold(env)
        HW = env.n_cells
        self._table: np.ndarray | None = None
        if HW <= self.TABLE_CELLS:
            self._table = np.full((2 * HW, HW + 1), self.big + 1, dtype=np.int32)
            self._ready = np.zeros(2 * HW, dtype=bool)

    def row(self, target: int, loaded: bool) -> np.ndarray:
        """``(n_cells,)`` static distances to ``target``."""
        return self.env.shortest_distances(int(target), bool(loaded))

    def candidates(self, cand: np.ndarray) -> np.ndarray:
        """Distances ``(B, N, 5)`` from the candidate cells ``cand`` ``(B, N, 5)`` (as from
        :func:`candidate_cells`, the AGV's own cell last) to each AGV's target.

        AGVs without a target get 0 everywhere; off-grid cells and unreachable ones get
        ``self.big + 1``.
        """
        env, cells = self.env, cand
        out = np.zeros(cells.shape, dtype=np.int64)
        has = env.target >= 0
        if not has.any():
            return out
        if self._table is not None:
            keys = np.where(has, env.target * 2 + env.loaded, 0)
            missing = np.unique(keys[has][~self._ready[keys[has]]])
            for key in missing.tolist():
                self._table[key, : env.n_cells] = self.row(key // 2, bool(key % 2))
                self._ready[key] = True
            out = self._table[keys[..., None], cells].astype(np.int64)
            out[~has] = 0
        else:
            out = self._gather_by_key(cells, has)
        out = np.where(cells >= env.n_cells, self.big + 1, np.minimum(out, self.big + 1))
        # Loaded AGVs whose target the static graph cannot reach from here: dynamic BFS.
        stuck = has & env.loaded & (out[..., 4] > self.big)
        for b, n in zip(*np.nonzero(stuck), strict=True):
            dyn = self.dynamic(int(b), int(env.target[b, n]))
            out[b, n] = np.where(
                cells[b, n] >= env.n_cells,
                self.big + 1,
                dyn[np.minimum(cells[b, n], env.n_cells - 1)],
            )
        return out

    def _gather_by_key(self, cells: np.ndarray, has: np.ndarray) -> np.ndarray:
        """Large layouts: one fancy index per distinct (target, load) key."""
        env = self.env
        out = np.zeros(cells.shape, dtype=np.int64)
        b_idx, n_idx = np.nonzero(has)
        keys = env.target[b_idx, n_idx] * 2 + env.loaded[b_idx, n_idx]
        uniq, inverse = np.unique(keys, return_inverse=True)
        order = np.argsort(inverse, kind="stable")
        bounds = np.searchsorted(inverse[order], np.arange(uniq.size + 1))
        safe = np.minimum(cells, env.n_cells - 1)
        for u, key in enumerate(uniq.tolist()):
            sel = order[bounds[u] : bounds[u + 1]]
            bb, nn = b_idx[sel], n_idx[sel]
            out[bb, nn] = self.row(key // 2, bool(key % 2))[safe[bb, nn]]
        return out

    def dynamic(self, b: int, target: int) -> np.ndarray:
        """``(n_cells,)`` distances to ``target`` for a loaded AGV over the cells of env
        ``b`` without a resting shelf now (the target itself counts as free)."""
        env = self.env
        through = env.passable & ~env.shelf[b]  # (cells+1,), False at the sentinel
        return breadth_first(env.neighbours, through, [target], self.big + 1)[: env.n_cells]


def check_gridlock_steps(value: int) -> int:
    """``value`` if it is a positive integer (the steps without any move that make a
    gridlock), else ValueError."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"gridlock_steps must be a positive integer, got {value!r}")
    return value


class GridlockWatch:
    """Notices, per environment, a gridlock: no AGV moved for ``steps`` steps in a row while
    an AGV has a task to drive to (a target, and is not picking).

    ``update`` is called with the state before every step; it compares the positions with
    those of the previous call. Counted per environment since ``reset``:

    * ``gridlocks``: how many times a still spell reached ``steps`` steps;
    * ``frozen_steps``: the steps of those spells (all of each, from its first still step).

    Args:
        steps: the still steps that make a gridlock (the planners' ``gridlock_steps``).
    """

    def __init__(self, steps: int) -> None:
        self.steps = check_gridlock_steps(steps)
        self._last: np.ndarray | None = None

    def reset(self, env: WarehouseBatch) -> None:
        B = env.num_envs
        self._last = None  # the first update only looks
        self.still = np.zeros(B, dtype=np.int64)  # (B,) still steps in a row so far
        self.gridlocks = np.zeros(B, dtype=np.int64)
        self.frozen_steps = np.zeros(B, dtype=np.int64)

    def update(self, env: WarehouseBatch) -> np.ndarray:
        """``(B,)`` bool: the environments in a gridlock now (``steps`` or more still steps)."""
        if self._last is not None:
            self.still, self.gridlocks, self.frozen_steps = self._counts(env)
        self._last = env.pos.copy()
        return self.still >= self.steps

    def _counts(self, env: WarehouseBatch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The counters once ``env``'s state is seen (``update`` keeps them)."""
        moved = (env.pos != self._last).any(axis=1)
        waiting = ((env.target >= 0) & (env.status != PICKING)).any(axis=1)
        still = np.where(moved | ~waiting, 0, self.still + 1)
        onset = still == self.steps
        gridlocks = self.gridlocks + onset
        # A spell counts whole once it is a gridlock: its first `steps` steps at the onset.
        frozen = self.frozen_steps + np.where(onset, self.steps, still > self.steps)
        return still, gridlocks, frozen

    def metrics(self, env: WarehouseBatch) -> dict[str, np.ndarray]:
        """The counts ``(B,)`` as floats, including a look at ``env`` (the state after the
        episode's last step, which no ``act`` sees); it changes nothing."""
        if self._last is None:
            gridlocks, frozen = self.gridlocks, self.frozen_steps
        else:
            _, gridlocks, frozen = self._counts(env)
        # The names are agvmarl.rundir.PLANNER_METRICS, the columns of planner runs.
        return {
            "gridlocks": gridlocks.astype(np.float64),
            "frozen_steps": frozen.astype(np.float64),
        }
