"""What agents and the mixer see: local observations and global states (SPEC §5).

Two registries, chosen by the warehouse options of the same names:

* :data:`OBSERVATIONS` (``observation``): classes built once per batch, since a local view
  keeps planes current as AGVs move. ``"paper"`` is SPEC §5's default; ``"shortest"``
  measures the distance channel along shortest paths; ``"relative"`` makes that channel
  scale-free (each cell's distance minus the AGV's own), for warehouses of any size;
  ``"neighbours"`` adds where the other AGVs in view stand and where they go next.
* :data:`STATES` (``state``): global-state builders. ``"visits"`` (the paper's) is the
  normalised visit count; ``"rich"`` adds AGV positions, loads, targets and shelves.

To add an observation: subclass :class:`Observation` (or :class:`LocalView`, e.g. with
another ``distance``) and add a line to :data:`OBSERVATIONS`; to add a global state, a
function ``fill(env, out)`` and a line to :data:`STATES`. ``--set env.observation=NAME``
then selects it and tests/sim/test_registries.py runs it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import ModuleType
from typing import ClassVar

import numpy as np

from agvmarl.sim import kernels
from agvmarl.sim.grid import Grid, TargetDistances
from agvmarl.sim.order import oldest_first_keys
from agvmarl.sim.state import WarehouseState
from agvmarl.sim.tasks import PICKING


class Observation:
    """An observation builder for one batch of B warehouses with N AGVs each.

    ``distance`` names the measure (:data:`agvmarl.sim.grid.DISTANCES`) of the
    :class:`~agvmarl.sim.grid.TargetDistances` it is given; the warehouse keeps that
    table's rows current for the AGVs' targets. The hooks :meth:`reset` and :meth:`moved`
    let a builder keep incremental state; :meth:`__call__` returns the views.
    """

    distance: ClassVar[str] = "manhattan"

    def __init__(
        self, grid: Grid, distances: TargetDistances, num_envs: int, n_agents: int, view_size: int
    ) -> None:
        self.grid, self.distances = grid, distances
        self.num_envs, self.n_agents, self.view_size = num_envs, n_agents, view_size

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of one agent's observation."""
        raise NotImplementedError

    def high(self) -> np.ndarray:
        """Upper bound of every observation value, shaped like one observation (the lower
        bound is 0)."""
        raise NotImplementedError

    def reset(self, env: WarehouseState) -> None:
        """The episodes of ``env`` start (AGVs placed, shelves on their cells)."""

    def moved(
        self, env: WarehouseState, envs: np.ndarray, old: np.ndarray, new: np.ndarray
    ) -> None:
        """AGVs of environments ``envs`` moved from cells ``old`` to ``new`` (``(M,)`` each)."""

    def __call__(self, env: WarehouseState, out: np.ndarray | None = None) -> np.ndarray:
        """``(B, N, *shape)`` float32 observations of every AGV (into ``out`` if given)."""
        raise NotImplementedError


class LocalView(Observation):
    """SPEC §5: a ``(2, v, v)`` view centred on the AGV and rotated so its heading is row 0.

    Channel 0 is 1 where the AGV could stand (passable; for a loaded AGV also no resting
    shelf; no other AGV; its own cell 1). Channel 1 is the normalised distance of each cell
    to the AGV's target (:attr:`distance`; 0 everywhere without a target, 1.0 off the grid).

    Every view is an axis-aligned block of a plane pre-rotated for the AGV's heading, so
    both channels come from one gather of window rows (v contiguous floats each): channel
    0 from the env's "could stand here" plane (unloaded / loaded variant, kept current as
    AGVs move), channel 1 from the target's plane of the distance table, rotated on first
    use. These planes are views of one buffer, ``_src``.

    The compiled kernels read the views from the unrotated planes instead (heading N, the
    first of the 4, and the distance table's own ``values``), walking each window in the
    heading's direction: a move repaints 2 planes, not 8, and no distance plane is rotated.
    The other headings' planes are then stale until the NumPy code next needs them
    (``_stale``; :meth:`_rotate` rebuilds them).
    """

    channels = 2

    def __init__(
        self, grid: Grid, distances: TargetDistances, num_envs: int, n_agents: int, view_size: int
    ) -> None:
        super().__init__(grid, distances, num_envs, n_agents, view_size)
        B, HW = num_envs, grid.n_cells
        p, S = grid.pad, grid.padded_side
        if view_size // 2 != p:
            raise ValueError(f"view_size {view_size} does not match the grid's padding {p}")
        # Top-left corner (row, col) of each cell's window in the grid rotated for heading h.
        r, c = np.divmod(np.arange(HW), grid.cols)
        R, Cc = np.append(r + p, p), np.append(c + p, p)
        rotated = [(R, Cc), (S - 1 - Cc, R), (S - 1 - R, S - 1 - Cc), (Cc, S - 1 - R)]
        self._window_row = np.stack([rr - p for rr, _ in rotated])  # (4, cells+1)
        self._window_col = np.stack([cc - p for _, cc in rotated])
        rot_index = np.stack([rr * S + cc for rr, cc in rotated])  # (4, cells+1)
        # (cells+1, 8): offset of each cell within an env's 8 "could stand here" planes
        # (unloaded N E S W, loaded N E S W).
        plane_ids = np.array([lv * 4 + h for lv in range(2) for h in range(4)])
        self._plane_offsets = plane_ids * grid.padded_cells + np.concatenate(
            [rot_index.T, rot_index.T], axis=1
        )
        # The compiled kernels' unrotated reading: the unloaded and loaded heading-N planes
        # of a cell (cells+1, 2), and where each cell's window starts in the unrotated grid
        # (4, cells+1) with the steps from row to row and column to column per heading.
        self._upright_offsets = np.ascontiguousarray(self._plane_offsets[:, ::4])
        wr, wc = self._window_row, self._window_col
        self._upright_corner = np.stack(
            [wr[0] * S + wc[0], wc[1] * S + S - 1 - wr[1],
             (S - 1 - wr[2]) * S + S - 1 - wc[2], (S - 1 - wc[3]) * S + wr[3]]
        )  # fmt: skip
        self._upright_steps = np.array([[S, 1], [-1, S], [-S, -1], [1, -S]], dtype=np.int64)
        self._stale = False  # heading E, S, W planes behind heading N's (compiled moves)
        # One source array for the gathers, (B*8 + rows*4, S, S) planes: first each env's 8
        # planes, then the distance table's rows, each rotated for the 4 headings.
        self._src = np.zeros((B * 8 + distances.n_rows * 4, S, S), dtype=np.float32)
        self._rot_ready = np.zeros(distances.n_rows, dtype=bool)
        self._rot_ready[0] = True  # the "no target" row stays zeros
        self._env_index = np.arange(B)[:, None]
        self._row_steps = np.arange(view_size) * S
        self._bind_views()

    @property
    def shape(self) -> tuple[int, ...]:
        return (self.channels, self.view_size, self.view_size)

    def high(self) -> np.ndarray:
        # Channel 0 is 0/1; channel 1 is a distance / (rows + cols - 2): at most 1 for the
        # Manhattan distance, longer for shortest paths around obstacles.
        high = np.ones(self.shape, dtype=np.float32)
        high[1] = self.distances.max_value
        return high

    _VIEWS = ("_stand", "_dist_rot", "_rows")

    def _bind_views(self) -> None:
        """Views that share ``_src``'s memory (rebuilt after unpickling, see below)."""
        B, S, rows = self.num_envs, self.grid.padded_side, self.distances.n_rows
        self._stand = self._src[: B * 8].reshape(B, 2, 4, S, S)
        self._dist_rot = self._src[B * 8 :].reshape(rows, 4, S, S)
        # The same memory seen as overlapping rows of v floats (one "item" per start cell),
        # so that a window is v row gathers instead of v*v element gathers.
        v = self.view_size
        flat = self._src.reshape(-1)
        self._rows = np.ndarray(
            shape=(flat.size - v + 1,), dtype=np.dtype((np.void, 4 * v)), buffer=flat, strides=(4,)
        )

    def __getstate__(self) -> dict[str, object]:
        # Pickle copies every array on its own, which would cut the views off _src (and
        # blow the overlapping row view up v times): leave them out, rebind on load.
        state = self.__dict__.copy()
        for name in self._VIEWS:
            state.pop(name, None)
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._bind_views()

    def _plane_index(self, envs: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """``(M, 8)`` indices into ``_src`` of ``cells`` in the 8 planes of ``envs``."""
        return (envs * (8 * self.grid.padded_cells))[:, None] + self._plane_offsets[cells]

    def _paint(
        self, shelf: np.ndarray, envs: np.ndarray, cells: np.ndarray, occupied: bool
    ) -> None:
        """Mark ``cells`` as holding an AGV (0 in all planes), or restore what they are now
        (passable; for loaded AGVs also no resting shelf) when the AGV has left."""
        index = self._plane_index(envs, cells)
        flat = self._src.reshape(-1)
        if occupied:
            flat[index] = 0.0
            return
        free = self.grid.passable[cells]
        values = np.empty(index.shape, dtype=np.float32)
        values[:, :4] = free[:, None]
        resting = shelf.reshape(-1)[cells + envs * (self.grid.n_cells + 1)]
        values[:, 4:] = (free & ~resting)[:, None]
        flat[index] = values

    def _rotate(self) -> None:
        """Rebuild the heading E, S, W "could stand here" planes from heading N's."""
        for h in range(1, 4):
            self._stand[:, :, h] = np.rot90(self._stand[:, :, 0], k=h, axes=(-2, -1))
        self._stale = False

    def reset(self, env: WarehouseState) -> None:
        self._stale = False
        S = self.grid.padded_side
        for h in range(4):
            self._stand[:, :, h] = np.rot90(self.grid.padded_passable.reshape(S, S), k=h)
        shelf_envs, shelf_cells = np.nonzero(env.shelf[:, :-1])
        self._src.reshape(-1)[self._plane_index(shelf_envs, shelf_cells)[:, 4:]] = 0.0
        B, N = env.pos.shape
        self._paint(env.shelf, np.repeat(np.arange(B), N), env.pos.ravel(), occupied=True)

    def moved(
        self, env: WarehouseState, envs: np.ndarray, old: np.ndarray, new: np.ndarray
    ) -> None:
        jit = kernels.compiled()
        if jit is not None:
            jit.paint_moves(
                self._src.reshape(-1),
                self._upright_offsets,
                8 * self.grid.padded_cells,
                self.grid.passable,
                env.shelf,
                envs,
                old,
                new,
            )
            self._stale = True
            return
        if self._stale:
            self._rotate()
        self._paint(env.shelf, envs, old, occupied=False)
        self._paint(env.shelf, envs, new, occupied=True)

    def __call__(self, env: WarehouseState, out: np.ndarray | None = None) -> np.ndarray:
        B, N = env.pos.shape
        v, p, S = self.view_size, self.grid.pad, self.grid.padded_side
        heading, pos, rows = env.heading, env.pos, self.distances.rows
        jit = kernels.compiled()
        if jit is not None:
            return self._compiled_views(jit, env, out)
        if self._stale:
            self._rotate()
        self.distances.fill()  # the compiled step may have left new targets' planes empty
        missing = ~self._rot_ready[rows]
        if missing.any():
            for row in np.unique(rows[missing]):
                plane = self.distances.values[row].reshape(S, S)
                for h in range(4):
                    self._dist_rot[row, h] = np.rot90(plane, k=h)
                self._rot_ready[row] = True
        planes = np.empty((B, N, 2), dtype=np.int64)
        planes[..., 0] = self._env_index * 8 + env.loaded * 4 + heading
        planes[..., 1] = (B * 8) + rows * 4 + heading
        corner = self._window_row[heading, pos] * S + self._window_col[heading, pos]
        index = (planes * (S * S) + corner[..., None])[..., None] + self._row_steps  # (B,N,2,v)
        gathered = self._rows[index].view(np.float32).reshape(B, N, 2, v, v)
        if out is None:
            out = gathered
        else:
            out[...] = gathered
        out[:, :, 0, p, p] = 1.0  # the AGV's own cell
        return out

    def _compiled_views(
        self, jit: ModuleType, env: WarehouseState, out: np.ndarray | None
    ) -> np.ndarray:
        """:meth:`__call__` by :func:`agvmarl.sim.jit.gather_views` (unrotated planes)."""
        B, N = env.pos.shape
        v = self.view_size
        shape = (B, N, 2, v, v)
        direct = (
            out is not None
            and out.shape == shape
            and out.dtype == np.float32
            and out.flags.c_contiguous
        )
        into = out if direct and out is not None else np.empty(shape, dtype=np.float32)
        self.distances.fill()  # the compiled step may have left new targets' planes empty
        jit.gather_views(
            self._src.reshape(-1),
            self.distances.values.reshape(-1),
            env.heading,
            env.pos,
            env.loaded,
            self.distances.rows,
            self._upright_corner,
            self._upright_steps,
            self.grid.padded_cells,
            v,
            self.grid.pad,
            into,
        )
        if out is None or direct:
            return into
        out[...] = into
        return out


class ShortestView(LocalView):
    """:class:`LocalView` whose distance channel is the shortest-path distance (unloaded
    AGVs: every cell but ``#``/``P``; loaded AGVs: the static graph outside storage, a
    storage cell only as a path's end). Walls and unreachable cells read 1.0."""

    distance = "shortest"


class RelativeView(ShortestView):
    """:class:`ShortestView` whose distance channel is scale-free: each cell's shortest-path
    distance to the target *minus the AGV's own*, in steps, mapped to [0, 1] as
    ``0.5 + Δ / (4p)`` (``p`` the view's half width) and clipped; walls, unreachable cells
    and cells off the grid read 1.0, and every cell reads 0 when the AGV has no target.

    The SPEC §5 channel divides distances by the layout's ``rows + cols - 2``, so a policy
    trained on a 10x10 warehouse sees slopes several times flatter in a 100x100 one; this
    channel reads the same wherever the AGV stands in a warehouse of any size (the fleet-size
    study, docs/results/README.md "Fleet size").
    """

    def __call__(self, env: WarehouseState, out: np.ndarray | None = None) -> np.ndarray:
        views = super().__call__(env, out)
        p, norm = self.grid.pad, self.grid.norm
        dist = views[:, :, 1]  # (B, N, v, v) steps / norm
        steps = (dist - dist[:, :, p : p + 1, p : p + 1]) * np.float32(norm)
        rel = np.clip(0.5 + steps / np.float32(4 * p), 0.0, 1.0)
        rel[dist == np.float32(1.0)] = 1.0  # a wall, an unreachable cell, off the grid (exactly 1)
        rel[self.distances.rows == 0] = 0.0  # no target
        views[:, :, 1] = rel
        return views

    def high(self) -> np.ndarray:
        return np.ones(self.shape, dtype=np.float32)


class NeighbourView(RelativeView):
    """:class:`RelativeView` plus two channels on the other AGVs in the view, so that an AGV
    can see who is about to move where (the sequential mask only says which cells are free).

    Channel 2 is 1 on the cell each other AGV in view intends to stand on next: its own
    cell while it has no target, stands on it or picks, else the neighbouring cell one
    shortest-path step closer to its target (straight ahead on ties). Channel 3 is 1 where
    another AGV stands. Both in the observer's rotated frame, like channels 0 and 1. Each
    AGV still sees only its 9x9 neighbourhood; the intents come from the other AGVs' own
    targets, as a broadcast of "where I go next" would.

    Pairwise over the AGVs of an env, ``(B, N, N)``: cheap for the built-ins' 8-14 AGVs,
    quadratic for fleets of hundreds.
    """

    channels = 4

    def intended_cells(self, env: WarehouseState) -> np.ndarray:
        """``(B, N)`` cell each AGV would move to along its shortest path (its own when it
        has no target, is on it or is picking)."""
        g, d = self.grid, self.distances
        pos, rows = env.pos, d.rows
        nbr = g.neighbours[pos][..., :4]  # (B, N, 4) cells N E S W, the sentinel off the grid
        dist = d.values[rows[..., None], g.padded_index[nbr]]  # (B, N, 4)
        # Off the grid, a wall or station, or (loaded) a storage cell other than the target.
        under_shelf = env.loaded[..., None] & g.is_storage[nbr] & (nbr != env.target[..., None])
        blocked = ~g.passable[nbr] | under_shelf
        # Straight ahead wins ties: the others get a nudge below one step (1 / norm).
        nudge = np.where(np.arange(4) == env.heading[..., None], 0.0, 0.25 / g.norm)
        score = np.where(blocked, np.inf, dist + nudge)
        step = np.take_along_axis(nbr, score.argmin(axis=-1)[..., None], axis=-1)[..., 0]
        own = d.values[rows, g.padded_index[pos]]
        stays = (rows == 0) | (own == 0) | (env.status == PICKING) | blocked.all(axis=-1)
        return np.where(stays, pos, step)

    def __call__(self, env: WarehouseState, out: np.ndarray | None = None) -> np.ndarray:
        out = self._relative_planes(env, out)
        self._paint_others(env, out, 2, self.intended_cells(env))
        self._paint_others(env, out, 3, env.pos)
        return out

    def _relative_planes(self, env: WarehouseState, out: np.ndarray | None) -> np.ndarray:
        """``out`` ``(B, N, C, v, v)`` with :class:`RelativeView`'s two channels, the rest 0."""
        B, N = env.pos.shape
        if out is None:
            out = np.empty((B, N, *self.shape), dtype=np.float32)
        out[:, :, :2] = RelativeView.__call__(self, env)
        out[:, :, 2:] = 0.0
        return out

    def _paint_others(
        self,
        env: WarehouseState,
        out: np.ndarray,
        channel: int,
        cells: np.ndarray,
        among: np.ndarray | None = None,
    ) -> None:
        """Set ``out[:, i, channel]`` to 1 on ``cells`` ``(B, N)`` of every other AGV j in
        observer i's view (``among`` ``(B, N, N)``: only where ``among[b, i, j]``)."""
        N = env.pos.shape[1]
        v, p, g = self.view_size, self.grid.pad, self.grid
        heading = env.heading[:, :, None]  # (B, N, 1): the observer's
        # Offsets of every other AGV's cell from every observer, (B, N, N).
        dr = g.cell_row[cells][:, None, :] - g.cell_row[env.pos][:, :, None]
        dc = g.cell_col[cells][:, None, :] - g.cell_col[env.pos][:, :, None]
        # Into the observer's frame (heading = row 0), as LocalView's rotated planes.
        vr = p + np.choose(heading, (dr, -dc, -dr, dc))
        vc = p + np.choose(heading, (dc, dr, -dc, -dr))
        seen = (vr >= 0) & (vr < v) & (vc >= 0) & (vc < v) & ~np.eye(N, dtype=bool)
        if among is not None:
            seen &= among
        b, i, _ = np.nonzero(seen)
        out[b, i, channel, vr[seen], vc[seen]] = 1.0


class PriorityView(NeighbourView):
    """:class:`RelativeView` plus where the other AGVs in view stand, split by who goes first:
    channel 2 is 1 on the cells of AGVs that go before the observer in the ``leaders-oldest``
    priority (:func:`~agvmarl.sim.order.oldest_first_keys`: on a leg that started earlier;
    ties by the step's drawn commit order), channel 3 on the others'.

    That is the priority of the ``leaders-oldest`` commit order and of the planners
    (:mod:`agvmarl.sim.order`): an AGV sees whom it should make way for and who makes way
    for it, the part of a planner's decision that a view of free cells leaves out. Pairwise
    over the AGVs of an env, like :class:`NeighbourView`.
    """

    def __call__(self, env: WarehouseState, out: np.ndarray | None = None) -> np.ndarray:
        out = self._relative_planes(env, out)
        key = oldest_first_keys(env, env.drawn_rank)  # (B, N): smaller goes first
        first = key[:, None, :] < key[:, :, None]  # (B, i, j): j goes before i
        self._paint_others(env, out, 2, env.pos, first)
        self._paint_others(env, out, 3, env.pos, ~first)
        return out


class LoadView(NeighbourView):
    """:class:`RelativeView` plus what the other AGVs in view carry and do: channel 2 is 1
    on the cells of AGVs that carry a shelf (a loaded AGV cannot pass under shelves, so it
    keeps to the aisles), channel 3 on the cells of AGVs that pick at a station (they stand
    there for up to ``pick_steps`` more steps, the AGV behind waits or goes round).

    What a planner reads from the state and a view of free cells leaves out: whether the
    AGV in the way will stay. Pairwise over the AGVs of an env, like :class:`NeighbourView`.
    """

    def __call__(self, env: WarehouseState, out: np.ndarray | None = None) -> np.ndarray:
        out = self._relative_planes(env, out)
        self._paint_others(env, out, 2, env.pos, env.loaded[:, None, :])
        self._paint_others(env, out, 3, env.pos, (env.status == PICKING)[:, None, :])
        return out


# The ``observation`` option: name -> builder class.
OBSERVATIONS: dict[str, type[Observation]] = {
    "paper": LocalView,
    "shortest": ShortestView,
    "relative": RelativeView,
    "neighbours": NeighbourView,
    "priority": PriorityView,
    "loads": LoadView,
}


# ---------------------------------------------------------------------- global states
@dataclass(frozen=True)
class GlobalState:
    """A global-state builder: ``fill(env, out)`` writes ``channels`` planes into ``out``
    ``(B, channels, Hs, Ws)`` float32 (zeros on entry; the layout's ``H x W`` cells at the
    top-left corner, ``Hs >= H``, ``Ws >= W``: the grid of
    :meth:`~agvmarl.sim.config.WarehouseConfig.state_grid`, not necessarily square)."""

    channels: int
    fill: Callable[[WarehouseState, np.ndarray], None]


def fill_visits(env: WarehouseState, out: np.ndarray) -> None:
    """Channel 0: visits of each cell this episode / (N * (t + 1)) (SPEC §5)."""
    B, N = env.pos.shape
    H, W = env.grid.rows, env.grid.cols
    visits = env.visits[:, :-1] / (N * (env.t[:, None] + 1.0))
    out[:, 0, :H, :W] = visits.reshape(B, H, W)


def fill_rich(env: WarehouseState, out: np.ndarray) -> None:
    """Channel 0 as :func:`fill_visits`, then 1 AGV positions, 2 loaded AGVs, 3 targets,
    4 resting shelves (0/1 each)."""
    fill_visits(env, out)
    B, N = env.pos.shape
    H, W = env.grid.rows, env.grid.cols
    bidx = np.repeat(np.arange(B), N)
    r, c = env.grid.cell_row[env.pos].ravel(), env.grid.cell_col[env.pos].ravel()
    out[bidx, 1, r, c] = 1.0
    out[bidx, 2, r, c] = env.loaded.ravel().astype(np.float32)
    has = env.target.ravel() >= 0
    tr, tc = env.grid.cell_row[env.target].ravel(), env.grid.cell_col[env.target].ravel()
    out[bidx[has], 3, tr[has], tc[has]] = 1.0
    out[:, 4, :H, :W] = env.shelf[:, :-1].reshape(B, H, W)


# The ``state`` option: name -> global-state builder.
STATES: dict[str, GlobalState] = {
    "visits": GlobalState(1, fill_visits),
    "rich": GlobalState(5, fill_rich),
}
