"""The static grid of a layout: headings and actions, neighbour tables, shortest paths.

Cells are flat indices ``row * cols + col``; index ``n_cells`` is a sentinel "off the grid"
cell that is never passable, so neighbour lookups need no bounds checks. Headings and move
directions are 0..3 = N, E, S, W.

:func:`breadth_first` is the one breadth-first search of the package: layout validation, the
simulator's path lengths, the planners and the throughput bound all call it.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from types import ModuleType
from typing import ClassVar, Protocol

import numpy as np

from agvmarl.sim import kernels  # kernels imports only agvmarl.errors: no cycle

# Heading/direction codes and their (d_row, d_col): N, E, S, W.
DIRECTIONS = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.int64)
HEADING_NAMES = ("N", "E", "S", "W")
# Actions (SPEC §3).
STOP, FORWARD, RIGHT, LEFT, BACK = range(5)
ACTION_NAMES = ("STOP", "FORWARD", "RIGHT", "LEFT", "BACK")
N_ACTIONS = 5
# Direction of each action for each heading; STOP maps to column 4 of the neighbour table,
# which is the cell itself.
MOVE_DIR = np.array([[4, h, (h + 1) % 4, (h + 3) % 4, (h + 2) % 4] for h in range(4)])


@lru_cache(maxsize=32)
def row_offsets(rows: int, stride: int) -> np.ndarray:
    """``(rows, 1)`` int64, read-only: ``i * stride``, where row ``i`` of a ``(rows, stride)``
    array starts in its flat view (per-environment cells and agents in flat indices; cached,
    since the hot path asks for the same few every step)."""
    offsets = (np.arange(rows, dtype=np.int64) * stride)[:, None]
    offsets.flags.writeable = False
    return offsets


def neighbour_table(rows: int, cols: int) -> np.ndarray:
    """``(rows*cols + 1, 5)`` int64: the neighbours N, E, S, W of every cell, then the cell
    itself. Off-grid neighbours, and every entry of the sentinel row, are the sentinel."""
    HW = rows * cols
    nbr = np.full((HW + 1, 5), HW, dtype=np.int64)
    r, c = np.divmod(np.arange(HW), cols)
    for d, (dr, dc) in enumerate(DIRECTIONS):
        rr, cc = r + dr, c + dc
        ok = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        nbr[:HW, d] = np.where(ok, rr * cols + cc, HW)
    nbr[:, 4] = np.arange(HW + 1)
    return nbr


def breadth_first(
    neighbours: np.ndarray,
    through: np.ndarray,
    sources: Sequence[int] | np.ndarray,
    unreachable: int,
) -> np.ndarray:
    """Grid distance from the nearest of ``sources`` to every cell.

    Args:
        neighbours: ``(cells+1, >=4)`` table whose first four columns are the N, E, S, W
            neighbours (as from :func:`neighbour_table`).
        through: ``(cells+1,)`` bool, the cells a path may enter (False at the sentinel).
        sources: cells at distance 0 (reached whatever ``through`` says).
        unreachable: the value of cells no path reaches; larger than any distance.

    Returns:
        ``(cells+1,)`` int64 distances (the sentinel is ``unreachable``).
    """
    jit = kernels.compiled()
    if jit is not None:
        return jit.breadth_first(
            neighbours, through, np.asarray(sources, dtype=np.int64).reshape(-1), unreachable
        )
    dist = np.full(through.size, unreachable, dtype=np.int64)
    frontier = np.unique(np.asarray(sources, dtype=np.int64))
    dist[frontier] = 0
    slot_of = np.empty(through.size, dtype=np.int64)
    d = 0
    while frontier.size:
        d += 1
        nb = neighbours[frontier, :4].ravel()
        nb = nb[through[nb] & (dist[nb] == unreachable)]
        dist[nb] = d
        # Keep one entry per cell (cheaper than np.unique): the entry that wrote last.
        slot_of[nb] = np.arange(nb.size)
        frontier = nb[slot_of[nb] == np.arange(nb.size)]
    return dist


def padded_side(rows: int, cols: int, view_size: int) -> int:
    """Side of the square padded grid of :class:`Grid` (every ``view_size`` window inside)."""
    return max(rows, cols) + 2 * (view_size // 2)


def table_bytes(
    rows: int, cols: int, n_targets: int, n_stations: int, view_size: int
) -> dict[str, int]:
    """Bytes of a :class:`Grid`'s tables for a layout of these sizes, before building it:
    ``{"grid tables": ..., "shortest paths": ...}``. The shortest-path table is counted at
    full size, ``2 x targets x (cells+1)`` int32: it fills as AGVs get new targets."""
    cells1 = rows * cols + 1
    S = padded_side(rows, cols, view_size)
    # Per cell: row, col, padded index, target slot, 5 neighbours and 4 x 5 action
    # destinations (int64), 3 flags; per padded cell one float32; the nearest entrances.
    per_cell = 8 * (2 + 1 + 1 + 5 + 20) + 3
    return {
        "grid tables": cells1 * per_cell + 4 * S * S + 8 * n_stations * cells1,
        "shortest paths": 2 * n_targets * cells1 * 4,
    }


class LayoutCells(Protocol):
    """What :class:`Grid` reads of a :class:`~agvmarl.sim.layout.Layout` (this module sits
    below layout.py, whose validation uses :func:`breadth_first`)."""

    @property
    def rows(self) -> int: ...
    @property
    def cols(self) -> int: ...
    @property
    def passable_unloaded(self) -> np.ndarray: ...
    @property
    def is_storage(self) -> np.ndarray: ...
    @property
    def storage_cells(self) -> np.ndarray: ...
    @property
    def charger_cells(self) -> np.ndarray: ...
    @property
    def pse_cells(self) -> np.ndarray: ...
    @property
    def pse_station(self) -> np.ndarray: ...
    @property
    def n_stations(self) -> int: ...


class Grid:
    """Everything about a layout that never changes during an episode.

    Attributes (cells are flat indices, ``n_cells`` is the off-grid sentinel):
        neighbours: ``(cells+1, 5)`` neighbours N, E, S, W and the cell itself.
        cand_table: ``(4 * (cells+1), 5)`` destination of each action, row ``cell*4+heading``.
        passable, is_storage, is_charger: ``(cells+1,)`` bool (False at the sentinel);
            ``passable`` is for an unloaded AGV: every cell but ``#`` and ``P``.
        cell_row, cell_col: ``(cells+1,)`` row and column (-1 at the sentinel).
        storage_cells, pse_cells, charger_cells: flat cells of the layout's kinds;
            ``station_pses[s]`` the entrances of station ``s`` (``n_stations`` of them).
        norm: ``rows + cols - 2`` (at least 1), the distance normaliser of SPEC §5.
        pad, padded_side, padded_cells: the layout placed at ``(pad, pad)`` of a square grid
            of ``padded_side`` cells a side, so that every ``view_size`` window lies inside it
            and rotating it by 90 degrees keeps its shape.
        padded_index: ``(cells+1,)`` index of each cell in the padded grid.
        padded_passable: ``(padded_cells,)`` float32, 1 where an unloaded AGV may stand.
        target_slot: ``(cells+1,)`` row of each possible target (storage cell, PSE, charging
            cell) in the distance tables, -1 for other cells; ``target_cells`` its inverse.
        unreachable: the distance of cells no path reaches.
    """

    def __init__(self, layout: LayoutCells, view_size: int) -> None:
        lay = layout
        H, W = lay.rows, lay.cols
        self.rows, self.cols = H, W
        self.n_cells = HW = H * W
        self.cell_row = np.append(np.arange(HW) // W, -1)
        self.cell_col = np.append(np.arange(HW) % W, -1)
        self.neighbours = nbr = neighbour_table(H, W)
        # (cells*4 + heading) -> destination of each action: one row gather per step.
        self.cand_table = np.stack([nbr[:, MOVE_DIR[h]] for h in range(4)], axis=1).reshape(
            (HW + 1) * 4, 5
        )
        self.passable = np.append(lay.passable_unloaded, False)
        self.is_storage = np.append(lay.is_storage, False)
        self.is_charger = np.zeros(HW + 1, dtype=bool)
        self.is_charger[lay.charger_cells] = True
        self.storage_cells = lay.storage_cells
        self.pse_cells = lay.pse_cells
        self.n_stations = lay.n_stations
        self.station_pses = [lay.pse_cells[lay.pse_station == s] for s in range(lay.n_stations)]
        self.charger_cells = lay.charger_cells
        self.norm = float(H + W - 2) if H + W > 2 else 1.0
        self.pad = p = view_size // 2
        self.padded_side = S = padded_side(H, W, view_size)
        self.padded_cells = S * S
        r, c = np.divmod(np.arange(HW), W)
        self.padded_index = np.append((r + p) * S + (c + p), 0)  # sentinel unused
        self.padded_passable = np.zeros(self.padded_cells, dtype=np.float32)
        self.padded_passable[self.padded_index[:HW]] = lay.passable_unloaded
        self.target_cells = np.unique(
            np.concatenate([lay.storage_cells, lay.pse_cells, lay.charger_cells])
        )
        self.target_slot = np.full(HW + 1, -1, dtype=np.int64)
        self.target_slot[self.target_cells] = np.arange(self.target_cells.size)
        self.n_target_slots = T = self.target_cells.size
        self.unreachable = np.int32(4 * HW + 4)
        # The cells a path may enter: (0) unloaded, every passable cell; (1) loaded, those
        # outside storage (a storage cell is only a loaded path's end, see below).
        self.through = np.stack([self.passable, self.passable & ~self.is_storage])
        # Shortest distances per load state (0 unloaded, 1 loaded) and target slot, filled on
        # first use (np.empty: untouched rows cost nothing; valid once _ready says so).
        self._paths = np.empty((2, T, HW + 1), dtype=np.int32)
        self._ready = np.zeros((2, T), dtype=bool)
        self._nearest_pse_table: np.ndarray | None = None

    def shortest_distances(self, target_cell: int, loaded: bool) -> np.ndarray:
        """``(n_cells,)`` int32 breadth-first distance of every cell to ``target_cell``.

        Unloaded AGVs pass every cell but walls and picking stations. Loaded AGVs use the
        cells outside storage; a storage cell is only a path's first or last cell (shelves
        move, so the static, always-valid graph is used). Unreachable cells get
        ``unreachable``.
        """
        slot = int(self.target_slot[target_cell])
        if slot < 0:
            raise ValueError(f"cell {target_cell} is not a storage, PSE or charging cell")
        li = int(bool(loaded))
        if not self._ready[li, slot]:
            self._paths[li, slot] = self._compute_paths(int(target_cell), li)
            self._ready[li, slot] = True
        return self._paths[li, slot, : self.n_cells]

    def path_tables(self) -> tuple:
        """What the compiled task cycle reads to look shortest paths up and fill them on
        first use (:func:`agvmarl.sim.jit._path_length`): ``(paths, ready, through,
        neighbours, is_storage, target_slot, unreachable)``."""
        return (
            self._paths,
            self._ready,
            self.through,
            self.neighbours,
            self.is_storage,
            self.target_slot,
            self.unreachable,
        )

    def _compute_paths(self, target: int, loaded: int) -> np.ndarray:
        HW, far = self.n_cells, int(self.unreachable)
        through = self.through[loaded]
        jit = kernels.compiled()
        if jit is not None:
            return jit.shortest_paths(
                self.neighbours, through, self.is_storage, target, bool(loaded), far
            )
        dist = breadth_first(self.neighbours, through, [target], far)
        if loaded:
            # Storage cells: one step from their best non-storage neighbour.
            st = np.flatnonzero(self.is_storage[:HW] & (dist[:HW] == far))
            if st.size:
                best = dist[self.neighbours[st, :4]].min(axis=1)
                dist[st] = np.where(best < far, best + 1, far)
        return dist

    def path_lengths(self, targets: np.ndarray, cells: np.ndarray, loaded: bool) -> np.ndarray:
        """Shortest distances from ``cells`` to ``targets`` (same shapes) for one load state."""
        li = int(loaded)
        slots = self.target_slot[targets]
        missing = ~self._ready[li, slots]
        if missing.any():
            for cell in np.unique(targets[missing]):
                self.shortest_distances(int(cell), loaded)
        return self._paths[li, slots, cells]

    def nearest_pse(self, station: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """Nearest entrance (loaded shortest path; lowest index on ties) of each station."""
        return self.nearest_pse_table()[station, pos]

    def nearest_pse_table(self) -> np.ndarray:
        """``(stations, cells+1)`` int64: the nearest entrance of each station from each cell
        (:meth:`nearest_pse`), built on first use."""
        if self._nearest_pse_table is None:
            table = np.empty((len(self.station_pses), self.n_cells + 1), dtype=np.int64)
            for st, pses in enumerate(self.station_pses):
                d = np.stack([self.shortest_distances(int(e), loaded=True) for e in pses])
                table[st, : self.n_cells] = pses[np.argmin(d, axis=0)]
                table[st, self.n_cells] = pses[0]
            self._nearest_pse_table = table
        return self._nearest_pse_table


class TargetDistances:
    """Normalised distance of each AGV to its target, from a table filled on first use.

    ``values[row]`` is a target's distance plane in padded coordinates ``(padded_cells,)``
    float32: steps / ``norm``, 1.0 off the grid. Row 0 is the "no target" row of zeros; row
    ``1 + slot`` (``+ n_target_slots`` for a loaded AGV when the distance depends on the load)
    is a target's. ``rows`` ``(B, N)`` holds each AGV's row, set by :meth:`update`.

    Subclasses say how far a cell is (:meth:`_fill`); :data:`DISTANCES` names them. Where
    the compiled kernels compute the distance of an AGV's own cell (``on_the_fly``), a step
    fills no plane: the observation fills the planes it reads (:meth:`fill`), so a warehouse
    that is never observed (planners) never fills one.
    """

    by_load: ClassVar[bool] = False  # the distance differs for loaded and unloaded AGVs
    # The compiled kernels compute now() (Manhattan: |Δrow| + |Δcol|) instead of reading it.
    on_the_fly: ClassVar[bool] = False

    def __init__(self, grid: Grid) -> None:
        self.grid = grid
        T = grid.n_target_slots
        self.n_rows = 1 + (2 if self.by_load else 1) * T
        self.values = np.zeros((self.n_rows, grid.padded_cells), dtype=np.float32)
        self.ready = np.zeros(self.n_rows, dtype=bool)
        self.ready[0] = True
        self.rows = np.zeros((0, 0), dtype=np.int64)

    @property
    def max_value(self) -> float:
        """The largest value a plane can hold (for observation spaces)."""
        return 1.0

    @classmethod
    def table_bytes(cls, n_targets: int, padded_cells: int) -> int:
        """Bytes of ``values`` for a grid of these sizes (before building one)."""
        return (1 + (2 if cls.by_load else 1) * n_targets) * padded_cells * 4

    def update(self, target: np.ndarray, loaded: np.ndarray) -> None:
        """Set ``rows`` for targets ``(B, N)`` (-1 = none) and load states ``(B, N)``."""
        row = 1 + self.grid.target_slot[target]
        if self.by_load:
            row = row + loaded.astype(np.int64) * self.grid.n_target_slots
        self.rows = np.where(target < 0, 0, row)
        if not (self.on_the_fly and kernels.compiled() is not None):
            self.fill()

    def fill(self) -> None:
        """Make the planes of the current ``rows`` ready (fill those used for the first
        time)."""
        missing = ~self.ready[self.rows]
        if missing.any():
            fresh = np.unique(self.rows[missing])
            self._fill_rows(fresh)
            self.ready[fresh] = True

    def _fill_rows(self, rows: np.ndarray) -> None:
        """Fill the planes ``values[rows]`` (``(R,)`` distinct rows of targets)."""
        T = self.grid.n_target_slots
        for r in rows.tolist():
            slot, load = (r - 1) % T, (r - 1) // T
            self.values[r] = self._fill(int(self.grid.target_cells[slot]), bool(load))

    def now(self, pos: np.ndarray) -> np.ndarray:
        """``(B, N)`` distance of each AGV standing on ``pos`` to its target (0 without one)."""
        g = self.grid
        jit = kernels.compiled()
        if jit is not None and self.on_the_fly:
            return self._computed_now(jit, pos)
        if jit is not None:
            return jit.distances_now(self.values, self.rows, g.padded_index, pos)
        self.fill()  # the compiled kernels may have skipped it
        return self.values[self.rows, g.padded_index[pos]]

    def _computed_now(self, jit: ModuleType, pos: np.ndarray) -> np.ndarray:
        """:meth:`now` computed by the compiled kernels ``jit`` (``on_the_fly`` measures)."""
        raise NotImplementedError

    def _fill(self, target: int, loaded: bool) -> np.ndarray:
        raise NotImplementedError


class ManhattanDistances(TargetDistances):
    """|Δrow| + |Δcol| on every cell of the layout, walls included (SPEC §5)."""

    on_the_fly = True

    def __init__(self, grid: Grid) -> None:
        super().__init__(grid)
        # The value a plane holds d steps from its target, d / norm rounded once (what the
        # compiled kernels look up): (rows + cols - 1,) float32.
        self.step_values = (np.arange(grid.rows + grid.cols - 1) / grid.norm).astype(np.float32)

    def _computed_now(self, jit: ModuleType, pos: np.ndarray) -> np.ndarray:
        g = self.grid
        shape = (g.rows, g.cols)
        return jit.manhattan_now(
            self.rows, g.target_cells, pos, g.padded_index, g.padded_side, g.pad, shape,
            self.step_values,
        )  # fmt: skip

    def _fill_rows(self, rows: np.ndarray) -> None:
        jit = kernels.compiled()
        if jit is None:
            super()._fill_rows(rows)
            return
        g = self.grid
        targets = g.target_cells[rows - 1]
        shape = (g.rows, g.cols)
        jit.manhattan_planes(
            self.values, rows, targets, g.padded_side, g.pad, shape, self.step_values
        )

    def _fill(self, target: int, loaded: bool) -> np.ndarray:
        g = self.grid
        values = np.ones(g.padded_cells, dtype=np.float32)  # 1.0 off the grid
        tr, tc = divmod(target, g.cols)
        d = np.abs(g.cell_row[:-1] - tr) + np.abs(g.cell_col[:-1] - tc)
        values[g.padded_index[:-1]] = d / g.norm
        return values


class ShortestDistances(TargetDistances):
    """Shortest-path steps (:meth:`Grid.shortest_distances`, loaded and unloaded graphs);
    walls and unreachable cells read 1.0, like cells off the grid. Values exceed 1 where a
    path is longer than ``rows + cols - 2``."""

    by_load = True

    @property
    def max_value(self) -> float:
        return max(1.0, (self.grid.n_cells + 1) / self.grid.norm)

    def _fill(self, target: int, loaded: bool) -> np.ndarray:
        g = self.grid
        values = np.ones(g.padded_cells, dtype=np.float32)
        d = g.shortest_distances(target, loaded).astype(np.float32)
        values[g.padded_index[:-1]] = np.where(d >= g.unreachable, 1.0, d / g.norm)
        return values


# Distance measures that observations and rewards name in their ``distance`` attribute.
DISTANCES: dict[str, type[TargetDistances]] = {
    "manhattan": ManhattanDistances,
    "shortest": ShortestDistances,
}
