"""The batched warehouse: B independent warehouses stepped at once with NumPy (SPEC §2–§7).

Everything is vectorised over environments and agents; the only Python loops are over short,
fixed things (fixed-point iterations of the sequential mask, stations in an assignment
round). The single environment is this class with ``num_envs=1``.

Conventions:
    * cells are flat indices ``row * cols + col``; index ``n_cells`` is a sentinel "off the
      grid" cell that is never passable, so neighbour lookups need no bounds checks;
    * headings and move directions are 0..3 = N, E, S, W;
    * randomness is counter-based: every random draw is a hash of (seed, episode, step,
      purpose, index), so an environment's trajectory depends only on its own seed and
      actions, whether it runs alone or in a batch of any size.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agvmarl.config import MAX_SEED, check_count, is_integer
from agvmarl.errors import ConfigError, LayoutError
from agvmarl.sim.config import WarehouseConfig, as_warehouse_config
from agvmarl.sim.layout import CHARGER, DIRECTIONS, Layout, load_layout

# AGV status (SPEC §2).
WAITING, TO_SHELF, TO_PSE, PICKING, TO_STORAGE = range(5)
STATUS_NAMES = ("WAITING", "TO_SHELF", "TO_PSE", "PICKING", "TO_STORAGE")
# Actions (SPEC §3).
STOP, FORWARD, RIGHT, LEFT, BACK = range(5)
ACTION_NAMES = ("STOP", "FORWARD", "RIGHT", "LEFT", "BACK")
N_ACTIONS = 5
HEADING_NAMES = ("N", "E", "S", "W")
# Direction of each action for each heading; STOP maps to column 4 of the neighbour table,
# which is the cell itself.
MOVE_DIR = np.array([[4, h, (h + 1) % 4, (h + 3) % 4, (h + 2) % 4] for h in range(4)])

# The scalar metrics of SPEC §7, in the order of episode_metrics() (plus "visits").
SCALAR_METRICS = (
    "episode_reward",
    "deliveries",
    "avg_path_length",
    "path_optimality",
    "idle_fraction",
    "overridden_actions",
    "collisions",
)
# Purposes of random draws (one independent stream each).
_R_CHARGER, _R_HEADING, _R_ORDER, _R_STATION, _R_SHELF, _R_AGENT, _R_STORAGE, _R_RETURN = range(8)
_U64 = np.uint64
_GOLDEN = _U64(0x9E3779B97F4A7C15)


def _mix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on a uint64 array (a good 64-bit hash; wraps silently)."""
    x = (x ^ (x >> _U64(30))) * _U64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> _U64(27))) * _U64(0x94D049BB133111EB)
    return x ^ (x >> _U64(31))


@dataclass
class _Moves:
    """Per-state arrays of the sequential check, all ``(B, N, 5)`` (one entry per action)."""

    cand: np.ndarray  # destination cell
    ok: np.ndarray  # on the grid, passable for this AGV, allowed by its status
    flat_cand: np.ndarray  # destination as an index into (B * (cells+1)) arrays
    empty: np.ndarray  # no AGV on the destination at the start of the step
    occ_flat: np.ndarray  # index into (B * N) arrays of the destination's occupant
    occ_earlier: np.ndarray  # that occupant commits earlier
    state_mask: np.ndarray  # ok and empty (SPEC §4 state mask)
    blocked: np.ndarray  # ok, but the destination holds an earlier AGV at the start


@dataclass
class StepResult:
    """What one batched step returns.

    Attributes:
        rewards: ``(B, N)`` float32 individual rewards (SPEC §6).
        global_reward: ``(B,)`` float32, the sum over agents.
        overridden: ``(B, N)`` bool, the action was invalid at its turn and became STOP.
        terminated: ``(B,)`` bool, always False (the warehouse never ends by itself).
        truncated: ``(B,)`` bool, the episode reached ``max_steps``.
    """

    rewards: np.ndarray
    global_reward: np.ndarray
    overridden: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray


class WarehouseBatch:
    """B warehouses of one layout, stepped in lockstep.

    Args:
        layout: a built-in name, a layout file path or a :class:`Layout`.
        num_envs: B.
        config: a :class:`WarehouseConfig`; keyword ``options`` override its fields.
    """

    def __init__(
        self,
        layout: str | Layout = "small",
        num_envs: int = 1,
        config: WarehouseConfig | Mapping[str, Any] | None = None,
        **options: Any,
    ) -> None:
        num_envs = check_count(num_envs, "num_envs")
        base = as_warehouse_config(config, **options)
        self.config = base
        self.layout = load_layout(layout)
        lay = self.layout
        self.num_envs = B = num_envs
        self.n_agents = N = base.n_agents if base.n_agents is not None else lay.n_chargers
        if N > lay.n_chargers:
            raise LayoutError(
                lay.name, f"{N} AGVs need {N} charging cells 'C', the layout has {lay.n_chargers}"
            )
        if lay.rows > base.state_size or lay.cols > base.state_size:
            raise LayoutError(
                lay.name,
                f"layout is {lay.rows}x{lay.cols}, larger than the "
                f"{base.state_size}x{base.state_size} state grid (set state_size)",
            )
        self.n_actions = N_ACTIONS
        self.capacity = (
            base.station_capacity if base.station_capacity is not None else -(-N // lay.n_stations)
        )
        self.obs_shape = (2, base.view_size, base.view_size)
        n_state_channels = 1 if base.state == "visits" else 5
        self.state_shape = (n_state_channels, base.state_size, base.state_size)
        self._build_static()
        self._build_distance_tables()
        self._allocate(B, N)
        self.reset()

    # ------------------------------------------------------------------ static tables
    def _build_static(self) -> None:
        lay = self.layout
        H, W = lay.rows, lay.cols
        self.n_cells = HW = H * W
        self.cell_row = np.append(np.arange(HW) // W, -1)
        self.cell_col = np.append(np.arange(HW) % W, -1)
        # Neighbour table (HW+1, 5): N, E, S, W, self; off-grid -> sentinel HW.
        nbr = np.full((HW + 1, 5), HW, dtype=np.int64)
        r, c = np.divmod(np.arange(HW), W)
        for d, (dr, dc) in enumerate(DIRECTIONS):
            rr, cc = r + dr, c + dc
            ok = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
            nbr[:HW, d] = np.where(ok, rr * W + cc, HW)
        nbr[:, 4] = np.arange(HW + 1)
        self.neighbours = nbr
        # (cells*4 + heading) -> destination of each action: one row gather per step.
        self._cand_table = np.stack([nbr[:, MOVE_DIR[h]] for h in range(4)], axis=1).reshape(
            (HW + 1) * 4, 5
        )
        self.passable = np.append(lay.passable_unloaded, False)
        self.is_storage = np.append(lay.is_storage, False)
        self.storage_cells = lay.storage_cells
        self.pse_cells = lay.pse_cells
        self.station_pses = [lay.pse_cells[lay.pse_station == s] for s in range(lay.n_stations)]
        self.charger_cells = lay.charger_cells
        self.is_charger = np.append(lay.codes.ravel() == CHARGER, False)
        self.norm = float(H + W - 2) if H + W > 2 else 1.0
        # Padded square coordinates for observation windows: the layout sits at (p, p) of an
        # S x S grid, so every window is inside it, and rotating the grid by 90 degrees keeps
        # its shape (one rotated copy per heading makes every window an axis-aligned block).
        v = self.config.view_size
        self.pad = p = v // 2
        self.padded_side = S = max(H, W) + 2 * p
        self.padded_cells = S * S
        self.padded_index = np.append((r + p) * S + (c + p), 0)  # sentinel unused
        self.padded_passable = np.zeros(self.padded_cells, dtype=np.float32)
        self.padded_passable[self.padded_index[:HW]] = lay.passable_unloaded
        # Top-left corner (row, col) of each cell's window in the grid rotated for heading h.
        R, Cc = np.append(r + p, p), np.append(c + p, p)
        rotated = [(R, Cc), (S - 1 - Cc, R), (S - 1 - R, S - 1 - Cc), (Cc, S - 1 - R)]
        self._window_row = np.stack([rr - p for rr, _ in rotated])  # (4, cells+1)
        self._window_col = np.stack([cc - p for _, cc in rotated])
        self._rot_index = np.stack([rr * S + cc for rr, cc in rotated])  # (4, cells+1)
        self._forward = DIRECTIONS  # (4, 2) forward vector of each heading
        self._right = DIRECTIONS[[1, 2, 3, 0]]
        # Rows of the distance table: targets can be storage cells, PSEs and chargers.
        target_cells = np.unique(
            np.concatenate([lay.storage_cells, lay.pse_cells, lay.charger_cells])
        )
        self.target_slot = np.full(HW + 1, -1, dtype=np.int64)
        self.target_slot[target_cells] = np.arange(target_cells.size)
        self.n_target_slots = target_cells.size

    def _build_distance_tables(self) -> None:
        T, HW = self.n_target_slots, self.n_cells
        # Integer BFS distances, per load state (0 unloaded, 1 loaded); -1 = not computed yet.
        # Rows are valid only once _bfs_ready says so (np.empty: untouched rows cost nothing).
        self._bfs = np.empty((2, T, HW + 1), dtype=np.int32)
        self._bfs_ready = np.zeros((2, T), dtype=bool)
        # Normalised observation distances in padded coordinates. Row 0 is the "no target"
        # row of zeros; row 1 + slot (+ T when loaded, for "shortest") is a target's row.
        variants = 2 if self.config.distance == "shortest" else 1
        self._n_obs_rows = 1 + variants * T
        self._obs_dist = np.zeros((self._n_obs_rows, self.padded_cells), dtype=np.float32)
        self._obs_ready = np.zeros(1 + variants * T, dtype=bool)
        self._obs_ready[0] = True
        # Rotated copies (for observations only) are made on first use: planners never ask.
        self._rot_ready = np.zeros(self._n_obs_rows, dtype=bool)
        self._rot_ready[0] = True
        self._unreachable = np.int32(4 * HW + 4)
        self._nearest_pse_table: np.ndarray | None = None

    def shortest_distances(self, target_cell: int, loaded: bool) -> np.ndarray:
        """``(n_cells,)`` int32 breadth-first distance of every cell to ``target_cell``.

        Unloaded AGVs pass every cell but walls and picking stations. Loaded AGVs use the
        cells outside storage; a storage cell is only a path's first or last cell (shelves
        move, so the static, always-valid graph is used). Unreachable cells get a large value.
        """
        slot = int(self.target_slot[target_cell])
        if slot < 0:
            raise ValueError(f"cell {target_cell} is not a storage, PSE or charging cell")
        li = int(bool(loaded))
        if not self._bfs_ready[li, slot]:
            self._bfs[li, slot] = self._compute_bfs(int(target_cell), li)
            self._bfs_ready[li, slot] = True
        return self._bfs[li, slot, : self.n_cells]

    def _compute_bfs(self, target: int, loaded: int) -> np.ndarray:
        HW = self.n_cells
        through = self.passable.copy()
        if loaded:
            through &= ~self.is_storage
        dist = np.full(HW + 1, self._unreachable, dtype=np.int32)
        dist[target] = 0
        frontier = np.array([target])
        slot_of = np.empty(HW + 1, dtype=np.int64)
        d = 0
        while frontier.size:
            d += 1
            nb = self.neighbours[frontier, :4].ravel()
            nb = nb[through[nb] & (dist[nb] == self._unreachable)]
            dist[nb] = d
            # Keep one entry per cell (cheaper than np.unique): the entry that wrote last.
            slot_of[nb] = np.arange(nb.size)
            frontier = nb[slot_of[nb] == np.arange(nb.size)]
        if loaded:
            # Storage cells: one step from their best non-storage neighbour.
            st = np.flatnonzero(self.is_storage[:HW] & (dist[:HW] == self._unreachable))
            if st.size:
                best = dist[self.neighbours[st, :4]].min(axis=1)
                dist[st] = np.where(best < self._unreachable, best + 1, self._unreachable)
        dist[HW] = self._unreachable
        return dist

    def _obs_row(self, target: np.ndarray, loaded: np.ndarray) -> np.ndarray:
        """Row of the observation-distance table for targets ``(...)`` (-1 = none)."""
        slot = self.target_slot[target]
        row = 1 + slot
        if self.config.distance == "shortest":
            row = row + loaded.astype(np.int64) * self.n_target_slots
        row = np.where(target < 0, 0, row)
        missing = ~self._obs_ready[row]
        if missing.any():
            for r in np.unique(row[missing]):
                self._fill_obs_row(int(r))
        return row

    def _fill_obs_row(self, row: int) -> None:
        T = self.n_target_slots
        slot, loaded = (row - 1) % T, (row - 1) // T
        target = int(np.flatnonzero(self.target_slot == slot)[0])
        values = np.ones(self.padded_cells, dtype=np.float32)  # 1.0 off the grid
        if self.config.distance == "manhattan":
            tr, tc = divmod(target, self.layout.cols)
            d = np.abs(self.cell_row[:-1] - tr) + np.abs(self.cell_col[:-1] - tc)
            values[self.padded_index[:-1]] = d / self.norm
        else:
            d = self.shortest_distances(target, bool(loaded)).astype(np.float32)
            values[self.padded_index[:-1]] = np.where(d >= self._unreachable, 1.0, d / self.norm)
        self._obs_dist[row] = values
        self._obs_ready[row] = True

    # ------------------------------------------------------------------ dynamic state
    def _allocate(self, B: int, N: int) -> None:
        HW1 = self.n_cells + 1
        self.pos = np.zeros((B, N), dtype=np.int64)
        self.heading = np.zeros((B, N), dtype=np.int64)
        self.status = np.zeros((B, N), dtype=np.int64)
        self.target = np.full((B, N), -1, dtype=np.int64)
        self.loaded = np.zeros((B, N), dtype=bool)
        self.station = np.full((B, N), -1, dtype=np.int64)
        self.pick_timer = np.zeros((B, N), dtype=np.int64)
        self.shelf = np.zeros((B, HW1), dtype=bool)  # a shelf rests on this cell
        self.requested = np.zeros((B, HW1), dtype=bool)  # that shelf is some task's
        self.reserved = np.zeros((B, HW1), dtype=bool)  # an AGV returns a shelf here
        self.open_tasks = np.zeros((B, self.layout.n_stations), dtype=np.int64)
        self.order = np.tile(np.arange(N), (B, 1))
        self.rank = self.order.copy()
        self.t = np.zeros(B, dtype=np.int64)
        self.episode = np.zeros(B, dtype=np.int64)
        self.seeds = np.zeros(B, dtype=np.uint64)
        self.visits = np.zeros((B, HW1), dtype=np.int64)
        self._dist_row = np.zeros((B, N), dtype=np.int64)
        self._leg_start = np.zeros((B, N), dtype=np.int64)
        self._leg_optimal = np.zeros((B, N), dtype=np.int64)
        self._env_offset = (np.arange(B) * HW1)[:, None]
        self._agent_ids = np.arange(N)
        self._metric_names = (
            "episode_reward",
            "deliveries",
            "legs",
            "leg_steps",
            "leg_ratio",
            "idle_steps",
            "overridden_actions",
            "collisions",
        )
        self._acc = {k: np.zeros(B, dtype=np.float64) for k in self._metric_names}
        self._occ = np.full((B, HW1), -1, dtype=np.int64)
        self._claim = np.full(B * HW1, N, dtype=np.int64)
        self._occ_set = np.zeros(0, dtype=np.int64)
        self._agent_tile = np.tile(np.arange(N), B)
        self._agent_offset = (np.arange(B) * N)[:, None]
        self._env_index = np.arange(B)[:, None]
        # Plane ids (load state * 4 + heading) in the order _plane_index lists them.
        self._plane_ids = np.array([lv * 4 + h for lv in range(2) for h in range(4)])
        # (cells+1, 8): offset of each cell within an env's 8 planes, in that order.
        rotated = self._rot_index.T
        self._plane_offsets = self._plane_ids * self.padded_cells + np.concatenate(
            [rotated, rotated], axis=1
        )
        # One source array for observation gathers, (B*8 + rows*4, S, S) planes: first each
        # env's "could stand here" grids (2 load states x 4 headings; shelves update them
        # incrementally), then the distance table's rows, each rotated for the 4 headings.
        S, rows = self.padded_side, self._n_obs_rows
        self._obs_src = np.zeros((B * 8 + rows * 4, S, S), dtype=np.float32)
        self._bind_views()
        self._row_steps = np.arange(self.config.view_size) * S
        self._moves_cache: _Moves | None = None
        self._chosen: tuple | None = None
        self._version = 0
        self._explore_rng = np.random.default_rng(0)

    _VIEWS = ("_stand", "_obs_dist_rot", "_obs_rows")

    def _bind_views(self) -> None:
        """Views that share ``_obs_src``'s memory (rebuilt after unpickling, see below)."""
        B, S, rows = self.num_envs, self.padded_side, self._n_obs_rows
        self._stand = self._obs_src[: B * 8].reshape(B, 2, 4, S, S)
        self._obs_dist_rot = self._obs_src[B * 8 :].reshape(rows, 4, S, S)
        # The same memory seen as overlapping rows of v floats (one "item" per start cell), so
        # that a window is v row gathers instead of v*v element gathers.
        v = self.config.view_size
        flat = self._obs_src.reshape(-1)
        self._obs_rows = np.ndarray(
            shape=(flat.size - v + 1,), dtype=np.dtype((np.void, 4 * v)), buffer=flat, strides=(4,)
        )

    def __getstate__(self) -> dict[str, object]:
        # Pickle copies every array on its own, which would cut the views off _obs_src
        # (and blow the overlapping row view up v times): leave them out, rebind on load.
        state = self.__dict__.copy()
        for name in self._VIEWS:
            state.pop(name, None)
        state["_moves_cache"] = None
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self._bind_views()

    # ------------------------------------------------------------------ randomness
    def _keys(
        self, purpose: int, shape: tuple[int, ...], sub: int = 0, envs: np.ndarray | None = None
    ) -> np.ndarray:
        """``(B, *shape)`` uint64 random keys for one draw (or for the envs given)."""
        seeds = self.seeds if envs is None else self.seeds[envs]
        ep = self.episode if envs is None else self.episode[envs]
        t = self.t if envs is None else self.t[envs]
        # (episode, step) and (purpose, sub-draw) are hashed as separate 64-bit words, so no
        # two draws share a stream whatever the number of steps or sub-draws.
        step_word = ep.astype(np.uint64) * _U64(0x100000000) + t.astype(np.uint64)
        draw_word = _mix64(np.array([(purpose << 32) | sub], dtype=np.uint64) + _GOLDEN)
        base = _mix64(_mix64(seeds ^ _mix64(step_word + _GOLDEN)) ^ draw_word)
        size = int(np.prod(shape)) if shape else 1
        idx = (np.arange(1, size + 1, dtype=np.uint64) * _GOLDEN).reshape(shape)
        return _mix64(base.reshape((-1,) + (1,) * len(shape)) + idx)

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int | Sequence[int] | np.ndarray | None = None) -> None:
        """Start new episodes in every environment.

        ``seed``: an int (environment b gets ``seed + b``), B ints, or None (a fresh random
        seed on the first reset, the next episode of the same seeds afterwards).
        """
        B, N = self.num_envs, self.n_agents
        if seed is None:
            if not getattr(self, "_seeded", False):
                entropy = np.random.SeedSequence().generate_state(2, dtype=np.uint64)[0]
                self.seeds = np.uint64(entropy) + np.arange(B, dtype=np.uint64)
                self.episode[:] = 0
            else:
                self.episode += 1
        else:
            seeds = np.atleast_1d(np.asarray(seed))
            if not np.issubdtype(seeds.dtype, np.integer):  # floats, or ints past int64
                raise ConfigError(f"seeds must be integers in 0 … 2**63-1, got {seed!r}")
            if seeds.size == 1 and B > 1:
                seeds = int(seeds[0]) + np.arange(B, dtype=object)
            if seeds.shape != (B,):
                raise ValueError(f"reset(seed=...) needs an int or {B} seeds, got {seeds.shape}")
            low, high = int(seeds.min()), int(seeds.max())
            if low < 0 or high > MAX_SEED:
                raise ConfigError(
                    f"seeds must be in 0 … 2**63-1, got {low if low < 0 else high}"
                    + (f" (environment b plays seed + b, b < {B})" if B > 1 else "")
                )
            self.seeds = seeds.astype(np.int64).astype(np.uint64)
            self.episode[:] = 0
            self._explore_rng = np.random.default_rng(int(seeds[0]))
        self._seeded = True
        self.t[:] = 0
        # AGVs on distinct random charging cells, random headings.
        C = self.charger_cells.size
        pick = np.argsort(self._keys(_R_CHARGER, (C,)), axis=1)[:, :N]
        self.pos[:] = self.charger_cells[pick]
        self.heading[:] = (self._keys(_R_HEADING, (N,)) % _U64(4)).astype(np.int64)
        self.status[:] = WAITING
        self.target[:] = -1
        self.loaded[:] = False
        self.station[:] = -1
        self.pick_timer[:] = 0
        self.shelf[:] = False
        self.shelf[:, self.layout.shelf_cells] = True
        self.requested[:] = False
        self.reserved[:] = False
        S = self.padded_side
        for h in range(4):
            self._stand[:, :, h] = np.rot90(self.padded_passable.reshape(S, S), k=h)
        shelf_envs = np.repeat(np.arange(B), self.layout.shelf_cells.size)
        shelf_cells = np.tile(self.layout.shelf_cells, B)
        self._obs_src.reshape(-1)[self._plane_index(shelf_envs, shelf_cells)[:, 4:]] = 0.0
        self.open_tasks[:] = 0
        self.visits[:] = 0
        np.add.at(self.visits.reshape(-1), (self.pos + self._env_offset).ravel(), 1)
        self._paint_planes(np.repeat(np.arange(B), N), self.pos.ravel(), occupied=True)
        for acc in self._acc.values():
            acc[:] = 0.0
        self._assign()
        self._send_idle_home()
        self._refresh_dist_rows()
        self._draw_order()

    # ------------------------------------------------------------------ masks
    def _moves(self) -> _Moves:
        """The per-state part of the sequential check, computed once per state and order."""
        if self._moves_cache is not None:
            return self._moves_cache
        cand = self._cand_table[self.pos * 4 + self.heading]  # (B, N, 5)
        flat_cand = cand + self._env_offset[..., None]
        ok = self.passable[cand]
        if self.loaded.any():
            ok &= ~(self.loaded[..., None] & self.shelf.reshape(-1)[flat_cand])
        ok[..., STOP] = True
        picking = self.status == PICKING
        if picking.any():
            ok[picking, 1:] = False
        self._build_occupancy()
        occupant = self._occ.reshape(-1)[flat_cand]  # (B, N, 5); -1 = empty at start
        empty = occupant < 0
        occ_flat = np.maximum(occupant, 0) + self._agent_offset[..., None]
        occ_earlier = self.rank.reshape(-1)[occ_flat] < self.rank[..., None]
        state_mask = ok & empty
        state_mask[..., STOP] = True
        # Moves that only the sequential mask can allow: onto a cell whose occupant commits
        # earlier (and might leave).
        blocked = ok & ~empty & occ_earlier
        blocked[..., STOP] = False
        self._moves_cache = _Moves(
            cand, ok, flat_cand, empty, occ_flat, occ_earlier, state_mask, blocked
        )
        return self._moves_cache

    def _build_occupancy(self) -> None:
        """``self._occ`` (B, cells+1): index of the AGV on each cell, -1 if none."""
        flat = self._occ.reshape(-1)
        flat[self._occ_set] = -1  # clear only what the last call set
        self._occ_set = (self.pos + self._env_offset).ravel()
        flat[self._occ_set] = self._agent_tile

    def state_mask(self) -> np.ndarray:
        """``(B, N, 5)`` bool: STOP, and moves onto passable, unoccupied cells (SPEC §4)."""
        return self._moves().state_mask.copy()

    def _masks_given(self, moves: _Moves, final: np.ndarray, envs: np.ndarray) -> np.ndarray:
        """Sequential masks ``(E, N, 5)`` of environments ``envs`` when every agent ends the
        step on ``final`` ``(B, N)``.

        The mask of the k-th agent in commit order depends only on the final cells of
        earlier agents, so iterating this map from any start reaches the sequential result
        exactly (after at most N rounds; in practice two or three).
        """
        rank = self.rank[envs]
        flat_final = (final[envs] + self._env_offset[envs]).ravel()
        flat_cand = moves.flat_cand[envs]
        claim = self._claim  # all N ("unclaimed") between calls
        # Lowest commit rank that claims each cell (STOP claims the AGV's own cell).
        np.minimum.at(claim, flat_final, rank.ravel())
        claimed = claim[flat_cand] < rank[..., None]
        claim[flat_final] = self.n_agents
        cand = moves.cand[envs]
        occ_final = final.reshape(-1)[moves.occ_flat[envs]]
        # An occupied cell frees up only if its (earlier) occupant leaves, and not by a swap.
        freed = (
            moves.occ_earlier[envs] & (occ_final != cand) & (occ_final != self.pos[envs][..., None])
        )
        mask = moves.ok[envs] & ~claimed & (moves.empty[envs] | freed)
        mask[..., STOP] = True
        return mask

    def _fixed_point(
        self,
        moves: _Moves,
        pick,
        actions: np.ndarray,
        final: np.ndarray,
        active: np.ndarray,
        need_masks: bool,
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """Iterate ``final -> pick(masks(final))`` to its unique fixed point.

        Args:
            pick: ``pick(mask (E, N, 5), envs) -> (actions (E, N), final (E, N))``.
            actions, final: ``(B, N)`` starting guess (``pick`` under the state mask).
            active: environments whose guess may not be the fixed point yet; the others are
                known to be settled (see the callers) and are not iterated.
            need_masks: also return the sequential masks ``(B, N, 5)`` of every environment.

        Environments are independent, so each one leaves the iteration once it is stable.
        """
        actions, final = actions.copy(), final.copy()
        masks = np.empty(moves.cand.shape, dtype=bool) if need_masks else None
        settled = np.ones(self.num_envs, dtype=bool)
        settled[active] = False
        for _ in range(self.n_agents + 2):
            if active.size == 0:
                break
            mask = self._masks_given(moves, final, active)
            act, new_final = pick(mask, active)
            if masks is not None:
                masks[active] = mask
            actions[active] = act
            changed = (new_final != final[active]).any(axis=1)
            final[active] = new_final
            active = active[changed]
        else:
            raise AssertionError("sequential mask did not converge")  # impossible
        if masks is not None and settled.any():
            envs = np.flatnonzero(settled)
            masks[envs] = self._masks_given(moves, final, envs)
        return actions, masks, final

    def _unsettled(self, moves: _Moves, final: np.ndarray, maybe_more: np.ndarray) -> np.ndarray:
        """Environments where a guess picked under the state mask may not be the fixed point.

        Under the sequential mask an AGV loses a cell only to an earlier AGV that ends there
        (so two guesses on one cell), and gains only cells whose earlier occupant leaves
        (``maybe_more``: it would prefer such a cell). Elsewhere the guess is the answer.
        """
        srt = np.sort(final, axis=1)
        shared = (srt[:, 1:] == srt[:, :-1]).any(axis=1)
        return np.flatnonzero(shared | maybe_more.any(axis=1))

    def sequential_masks(self, committed: np.ndarray | None = None) -> np.ndarray:
        """``(B, N, 5)`` sequential masks given the actions of agents already committed.

        ``committed``: ``(B, N)`` actions, -1 for agents that have not committed; each
        agent's mask is exact when all agents earlier in ``self.order`` have committed (the
        AEC environment asks in that order). Invalid committed actions count as STOP.
        """
        moves = self._moves()
        if committed is None:
            return self._masks_given(moves, self.pos, np.arange(self.num_envs))
        committed = np.asarray(committed, dtype=np.int64)
        done = committed >= 0
        acts = np.where(done, committed, STOP)
        cand_a = np.take_along_axis(moves.cand, acts[..., None], axis=2)[..., 0]

        def pick(mask: np.ndarray, envs: np.ndarray):
            a = acts[envs]
            valid = np.take_along_axis(mask, a[..., None], axis=2)[..., 0] & done[envs]
            return a, np.where(valid, cand_a[envs], self.pos[envs])

        everyone = np.arange(self.num_envs)
        start = self.pos.copy()
        masks = self._fixed_point(moves, pick, acts, start, everyone, need_masks=True)[1]
        assert masks is not None  # need_masks=True
        return masks

    # ------------------------------------------------------------------ choosing
    def choose(
        self,
        scores: np.ndarray,
        epsilon: float | np.ndarray = 0.0,
        rng: np.random.Generator | None = None,
        return_masks: bool = True,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Each AGV in commit order takes its best-scoring action under its sequential mask.

        Args:
            scores: ``(B, N, 5)`` scores (e.g. Q-values); higher is better.
            epsilon: probability that an AGV takes a uniformly random valid action instead
                (a scalar or ``(B, N)``).
            rng: generator for exploration (default: one seeded at ``reset(seed)``).
            return_masks: compute and return the masks (skip it in hot loops).

        Returns:
            ``actions`` ``(B, N)`` int64 and the sequential ``masks`` ``(B, N, 5)`` used
            (None if not asked for). Passing ``actions`` to :meth:`step` never overrides any.
        """
        B, N = self.num_envs, self.n_agents
        scores = np.asarray(scores)
        if scores.shape != (B, N, N_ACTIONS):
            raise ValueError(f"scores must have shape {(B, N, N_ACTIONS)}, got {scores.shape}")
        if not np.issubdtype(scores.dtype, np.number) and scores.dtype != bool:
            raise ValueError(f"scores must be numbers, got dtype {scores.dtype}")
        if np.issubdtype(scores.dtype, np.floating) and np.isnan(scores).any():
            raise ValueError("scores must not be NaN (a NaN would win the argmax)")
        eps = np.asarray(epsilon)
        if not np.issubdtype(eps.dtype, np.number) or eps.shape not in ((), (B, N)):
            raise ValueError(f"epsilon must be a number or a (B, N) array, got {epsilon!r}")
        if not np.all((eps >= 0) & (eps <= 1)):  # False for NaN too
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon!r}")
        rng = rng or self._explore_rng
        if np.any(eps > 0):
            explore = rng.random((B, N)) < epsilon
            noise = rng.random((B, N, N_ACTIONS))
            scores = np.where(explore[..., None], noise, scores)
        moves = self._moves()
        cand = moves.cand

        def pick(mask: np.ndarray, envs: np.ndarray | slice):
            actions = np.argmax(np.where(mask, scores[envs], -np.inf), axis=2)
            return actions, np.take_along_axis(cand[envs], actions[..., None], axis=2)[..., 0]

        # Start from everyone's favourite under the state mask: usually already the answer.
        actions, final = pick(moves.state_mask, slice(None))
        best = np.take_along_axis(scores, actions[..., None], axis=2)
        prefers_blocked = np.asarray((moves.blocked & (scores >= best)).any(axis=2))
        active = self._unsettled(moves, final, prefers_blocked)
        actions, masks, final = self._fixed_point(
            moves, pick, actions, final, active, need_masks=return_masks
        )
        self._chosen = (self._version, actions.copy(), final)
        return actions, masks

    # ------------------------------------------------------------------ stepping
    def step(self, actions: np.ndarray, order: np.ndarray | None = None) -> StepResult:
        """Execute ``actions`` ``(B, N)`` in commit order (``order`` ``(B, N)`` overrides it).

        An action invalid at its turn becomes STOP and is reported in ``overridden``.
        """
        B, N = self.num_envs, self.n_agents
        actions = np.asarray(actions)
        if actions.shape != (B, N):
            raise ValueError(f"actions must have shape {(B, N)}, got {actions.shape}")
        if not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be integers, got dtype {actions.dtype}")
        if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            bad = np.argwhere((actions < 0) | (actions >= N_ACTIONS))[0]
            raise ValueError(
                f"actions must be in 0..{N_ACTIONS - 1}; env {bad[0]}, agent {bad[1]} has "
                f"{actions[tuple(bad)]}"
            )
        if (self.t >= self.config.max_steps).any():
            raise RuntimeError("step() after the episode was truncated; call reset() first")
        actions = actions.astype(np.int64)
        if order is not None:
            order = np.asarray(order)
            if not np.issubdtype(order.dtype, np.integer):  # 0.5 … 7.5 would truncate silently
                raise ValueError(f"order must be integers, got dtype {order.dtype}")
            order = order.astype(np.int64)
            if order.shape != (B, N) or not (np.sort(order, axis=1) == self._agent_ids).all():
                raise ValueError(f"order must be a permutation of 0..{N - 1} per environment")
            if not np.array_equal(order, self.order):
                self.rank = np.argsort(order, axis=1)
                self._moves_cache = None
                self._chosen = None  # choose() decided under the old order
            self.order = order

        # 1. Sequential validity: iterate to the fixed point (exact, see _masks_given).
        moves = self._moves()
        chosen = self._chosen
        if chosen is not None and chosen[0] == self._version and np.array_equal(chosen[1], actions):
            valid, final = np.ones((B, N), dtype=bool), chosen[2]  # from choose(): all valid
        else:
            cand_a = np.take_along_axis(moves.cand, actions[..., None], axis=2)[..., 0]

            def pick(mask: np.ndarray, envs: np.ndarray | slice):
                ok_a = np.take_along_axis(mask, actions[envs][..., None], axis=2)[..., 0]
                return actions[envs], np.where(ok_a, cand_a[envs], self.pos[envs])

            start = pick(moves.state_mask, slice(None))[1]
            wants_blocked = np.take_along_axis(moves.blocked, actions[..., None], axis=2)[..., 0]
            active = self._unsettled(moves, start, wants_blocked)
            final = self._fixed_point(moves, pick, actions, start, active, need_masks=False)[2]
            valid = final == cand_a
        overridden = ~valid & (actions != STOP)

        # 2. Move, after remembering what rewards compare against.
        had_target = self.target >= 0
        before = self._distance_now()
        old_pos, old_loaded = self.pos, self.loaded.copy()
        old_shelf_under = self.shelf.reshape(-1)[final + self._env_offset]
        status_before = self.status.copy()
        moved = final != old_pos
        move_dir = MOVE_DIR[self.heading, actions]
        self.heading = np.where(moved, move_dir, self.heading)
        self.pos = final
        if moved.any():  # keep the observation planes' "another AGV is here" cells current
            b, n = np.nonzero(moved)
            self._paint_planes(b, old_pos[b, n], occupied=False)
            self._paint_planes(b, final[b, n], occupied=True)
        self.t += 1
        acc = self._acc
        acc["collisions"] += self._count_collisions(old_pos, final, old_loaded, old_shelf_under)
        np.add.at(self.visits.reshape(-1), (final + self._env_offset).ravel(), 1)

        # 3. Rewards (SPEC §6): +1/n when arriving or getting closer, else -1/n.
        arrived = had_target & (final == self.target)
        closer = self._distance_now() < before
        # Whole-number signs first: the global reward is then sum/n rounded once, which stays
        # in [-1, +1] (a float32 sum of 14 float32(1/14) is 1.0000001).
        signs = np.where(had_target, np.where(arrived | closer, 1, -1), 0)
        rewards = (signs / N).astype(np.float32)
        global_reward_exact = signs.sum(axis=1) / N  # float64
        global_reward = global_reward_exact.astype(np.float32)

        # 4. Task cycle (SPEC §2).
        acc["idle_steps"] += (status_before == WAITING).sum(axis=1)
        acc["overridden_actions"] += overridden.sum(axis=1)
        acc["episode_reward"] += global_reward_exact
        self._advance_tasks(status_before, arrived)
        self._assign()
        self._send_idle_home()
        self._refresh_dist_rows()
        self._draw_order()
        truncated = self.t >= self.config.max_steps
        return StepResult(rewards, global_reward, overridden, np.zeros(B, dtype=bool), truncated)

    def _distance_now(self) -> np.ndarray:
        """``(B, N)`` normalised distance of each AGV to its target (0 without one)."""
        return self._obs_dist[self._dist_row, self.padded_index[self.pos]]

    def _refresh_dist_rows(self) -> None:
        self._dist_row = self._obs_row(self.target, self.loaded)

    def _count_collisions(
        self, old: np.ndarray, new: np.ndarray, old_loaded: np.ndarray, shelf_under: np.ndarray
    ) -> np.ndarray:
        """Independent check from positions alone: shared cells, swaps, impassable cells.

        ``self._occ`` still describes ``old`` positions when this runs.
        """
        srt = np.sort(new, axis=1)
        shared = (srt[:, 1:] == srt[:, :-1]).sum(axis=1)
        # Swap: i moves onto j's old cell while j moves onto i's old cell.
        j = self._occ.reshape(-1)[new + self._env_offset]  # who stood where i is now
        j_new = new.reshape(-1)[np.maximum(j, 0) + self._agent_offset]
        swaps = ((j >= 0) & (j != self._agent_ids) & (j_new == old)).sum(axis=1) // 2
        bad_cell = ~self.passable[new] | (old_loaded & shelf_under & (new != old))
        return shared + swaps + bad_cell.sum(axis=1)

    def _advance_tasks(self, status_before: np.ndarray, arrived: np.ndarray) -> None:
        acc, t = self._acc, self.t
        flat_shelf, flat_req = self.shelf.reshape(-1), self.requested.reshape(-1)
        here = self.pos + self._env_offset

        def finish_leg(which: np.ndarray) -> None:
            steps = t[:, None] - self._leg_start
            acc["legs"] += which.sum(axis=1)
            acc["leg_steps"] += np.where(which, steps, 0).sum(axis=1)
            ratio = steps / np.maximum(self._leg_optimal, 1)
            acc["leg_ratio"] += np.where(which, ratio, 0.0).sum(axis=1)

        lift = arrived & (status_before == TO_SHELF)
        deliver = arrived & (status_before == TO_PSE)
        lay_down = arrived & (status_before == TO_STORAGE)
        legs_done = lift | deliver | lay_down
        if legs_done.any():
            finish_leg(legs_done)
        if lift.any():
            flat_shelf[here[lift]] = False
            b, n = np.nonzero(lift)
            flat_req[here[lift]] = False
            self.loaded |= lift
            self.status[lift] = TO_PSE
            self.target[b, n] = self._nearest_pse(self.station[b, n], self.pos[b, n])
            self._start_leg(b, n, loaded=True)
        if deliver.any():
            acc["deliveries"] += deliver.sum(axis=1)
            self.status[deliver] = PICKING
            self.pick_timer[deliver] = self.config.pick_steps + 1  # counted down below
            self.target[deliver] = -1
        picking = self.status == PICKING
        if picking.any():
            self.pick_timer[picking] -= 1
            done = picking & (self.pick_timer <= 0)
            if done.any():
                self._send_to_storage(done)
        if lay_down.any():
            flat_shelf[here[lay_down]] = True
            self.reserved.reshape(-1)[here[lay_down]] = False
            self.loaded &= ~lay_down
            self.status[lay_down] = WAITING
            self.target[lay_down] = -1
        # Idle AGVs that reached their charging cell ("return" mode).
        home = arrived & (status_before == WAITING)
        if home.any():
            self.target[home] = -1

    def _start_leg(self, b: np.ndarray, n: np.ndarray, loaded: bool) -> None:
        """Agents ``(b, n)`` got a new target now: remember when, and its shortest length."""
        self._leg_start[b, n] = self.t[b]
        targets = self.target[b, n]
        li = int(loaded)
        slots = self.target_slot[targets]
        missing = ~self._bfs_ready[li, slots]
        if missing.any():
            for cell in np.unique(targets[missing]):
                self.shortest_distances(int(cell), loaded)
        self._leg_optimal[b, n] = self._bfs[li, slots, self.pos[b, n]]

    def _nearest_pse(self, station: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """Nearest entrance (loaded shortest path; lowest index on ties) of each station."""
        if self._nearest_pse_table is None:
            table = np.empty((self.layout.n_stations, self.n_cells + 1), dtype=np.int64)
            for st, pses in enumerate(self.station_pses):
                d = np.stack([self.shortest_distances(int(e), loaded=True) for e in pses])
                table[st, : self.n_cells] = pses[np.argmin(d, axis=0)]
                table[st, self.n_cells] = pses[0]
            self._nearest_pse_table = table
        return self._nearest_pse_table[station, pos]

    def _send_to_storage(self, done: np.ndarray) -> None:
        """AGVs whose picking ended get a random free storage cell, one at a time per env."""
        flat_res = self.reserved.reshape(-1)
        np.subtract.at(self.open_tasks, (np.nonzero(done)[0], self.station[done]), 1)
        self.station[done] = -1
        self.status[done] = TO_STORAGE
        pending = done.copy()
        rnd = 0
        while pending.any():
            envs = np.flatnonzero(pending.any(axis=1))
            agents = np.argmax(pending[envs], axis=1)
            cells = self.storage_cells
            free = ~self.shelf[envs][:, cells] & ~self.reserved[envs][:, cells]
            keys = self._keys(_R_STORAGE, (cells.size,), sub=rnd, envs=envs)
            choice = cells[np.argmax(np.where(free, keys, _U64(0)), axis=1)]
            self.target[envs, agents] = choice
            flat_res[choice + envs * (self.n_cells + 1)] = True
            pending[envs, agents] = False
            self._start_leg(envs, agents, loaded=True)
            rnd += 1

    def _assign(self) -> None:
        """Stations (in random order) below capacity give random free shelves to random
        waiting AGVs, round after round while both exist (SPEC §2)."""
        cells = self.storage_cells
        S = self.layout.n_stations
        for rnd in range(self.n_agents + 1):
            waiting = self.status == WAITING  # returning idle AGVs can be assigned too
            free_shelf = self.shelf[:, cells] & ~self.requested[:, cells]
            has_room = self.open_tasks < self.capacity
            need = waiting.any(axis=1) & free_shelf.any(axis=1) & has_room.any(axis=1)
            if not need.any():
                return
            envs = np.flatnonzero(need)
            station_order = np.argsort(self._keys(_R_STATION, (S,), sub=rnd, envs=envs), axis=1)
            waiting, free_shelf = waiting[envs], free_shelf[envs]
            for i in range(S):
                st = station_order[:, i]
                ok = (
                    (self.open_tasks[envs, st] < self.capacity)
                    & waiting.any(axis=1)
                    & free_shelf.any(axis=1)
                )
                if not ok.any():
                    continue
                sub = rnd * S + i
                shelf_keys = self._keys(_R_SHELF, (cells.size,), sub=sub, envs=envs)
                agent_keys = self._keys(_R_AGENT, (self.n_agents,), sub=sub, envs=envs)
                k = np.argmax(np.where(free_shelf, shelf_keys, _U64(0)), axis=1)
                a = np.argmax(np.where(waiting, agent_keys, _U64(0)), axis=1)
                e, st, k, a = envs[ok], st[ok], k[ok], a[ok]
                rows = np.flatnonzero(ok)
                self.requested[e, cells[k]] = True
                self.status[e, a] = TO_SHELF
                self.target[e, a] = cells[k]
                self.station[e, a] = st
                self.open_tasks[e, st] += 1
                self._start_leg(e, a, loaded=False)
                waiting[rows, a] = False
                free_shelf[rows, k] = False

    def _send_idle_home(self) -> None:
        """``idle="return"``: waiting AGVs off a charging cell head for a free one."""
        if self.config.idle != "return":
            return
        need = (self.status == WAITING) & (self.target < 0) & ~self.is_charger[self.pos]
        if not need.any():
            return
        C = self.charger_cells
        for rnd in range(self.n_agents):
            envs = np.flatnonzero(need.any(axis=1))
            if envs.size == 0:
                return
            agents = np.argmax(need[envs], axis=1)
            self._build_occupancy()
            occupied = self._occ[envs][:, C] >= 0
            taken = (self.target[envs][:, :, None] == C[None, None, :]).any(axis=1)
            free = ~occupied & ~taken
            keys = self._keys(_R_RETURN, (C.size,), sub=rnd, envs=envs)
            pick = np.argmax(np.where(free, keys, _U64(0)), axis=1)
            has = free.any(axis=1)
            self.target[envs[has], agents[has]] = C[pick[has]]
            need[envs, agents] = False

    def _draw_order(self) -> None:
        # Called once the state of a step (or reset) is final: new state, new caches.
        self._version += 1
        self._moves_cache = None
        if self.config.agent_order == "fixed":
            self.order = np.tile(self._agent_ids, (self.num_envs, 1))
        else:
            self.order = np.argsort(self._keys(_R_ORDER, (self.n_agents,)), axis=1)
        self.rank = np.argsort(self.order, axis=1)

    # ------------------------------------------------------------------ observations
    def _plane_index(self, envs: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """``(M, 8)`` indices into the observation source of ``cells`` in the 8 "could stand
        here" planes (unloaded N E S W, loaded N E S W) of environments ``envs``."""
        return (envs * (8 * self.padded_cells))[:, None] + self._plane_offsets[cells]

    def _paint_planes(self, envs: np.ndarray, cells: np.ndarray, occupied: bool) -> None:
        """Mark ``cells`` as holding an AGV (0 in all planes), or restore what they are now
        (passable; for loaded AGVs also no resting shelf) when the AGV has left."""
        index = self._plane_index(envs, cells)
        flat = self._obs_src.reshape(-1)
        if occupied:
            flat[index] = 0.0
            return
        free = self.passable[cells]
        values = np.empty(index.shape, dtype=np.float32)
        values[:, :4] = free[:, None]
        values[:, 4:] = (free & ~self.shelf.reshape(-1)[cells + envs * (self.n_cells + 1)])[:, None]
        flat[index] = values

    def observations(self, out: np.ndarray | None = None) -> np.ndarray:
        """``(B, N, 2, v, v)`` float32 local views, rotated so the heading is row 0 (SPEC §5).

        Each window is an axis-aligned block of a plane pre-rotated for the AGV's heading, so
        both channels come from one gather of window rows (v contiguous floats each): channel
        0 from the env's "could stand here" plane (unloaded / loaded variant, kept current as
        AGVs move and shelves are lifted), channel 1 from the plane of the AGV's target in
        the distance table. ``out`` may be a preallocated array to fill.
        """
        B, N = self.num_envs, self.n_agents
        v, p, S = self.config.view_size, self.pad, self.padded_side
        heading, pos = self.heading, self.pos
        missing = ~self._rot_ready[self._dist_row]
        if missing.any():
            for row in np.unique(self._dist_row[missing]):
                for h in range(4):
                    self._obs_dist_rot[row, h] = np.rot90(self._obs_dist[row].reshape(S, S), k=h)
                self._rot_ready[row] = True
        planes = np.empty((B, N, 2), dtype=np.int64)
        planes[..., 0] = self._env_index * 8 + self.loaded * 4 + heading
        planes[..., 1] = (B * 8) + self._dist_row * 4 + heading
        corner = self._window_row[heading, pos] * S + self._window_col[heading, pos]
        rows = (planes * (S * S) + corner[..., None])[..., None] + self._row_steps  # (B,N,2,v)
        gathered = self._obs_rows[rows].view(np.float32).reshape(B, N, 2, v, v)
        if out is None:
            out = gathered
        else:
            out[...] = gathered
        out[:, :, 0, p, p] = 1.0  # the AGV's own cell
        return out

    def state(self) -> np.ndarray:
        """``(B, C, S, S)`` float32 global state (SPEC §5): normalised visit counts, and with
        ``state="rich"`` also AGV positions, loaded AGVs, targets and shelves."""
        B, N = self.num_envs, self.n_agents
        H, W = self.layout.rows, self.layout.cols
        out = np.zeros((B, *self.state_shape), dtype=np.float32)
        visits = self.visits[:, :-1] / (N * (self.t[:, None] + 1.0))
        out[:, 0, :H, :W] = visits.reshape(B, H, W)
        if self.config.state == "rich":
            bidx = np.repeat(np.arange(B), N)
            r, c = self.cell_row[self.pos].ravel(), self.cell_col[self.pos].ravel()
            out[bidx, 1, r, c] = 1.0
            out[bidx, 2, r, c] = self.loaded.ravel().astype(np.float32)
            has = self.target.ravel() >= 0
            tr, tc = self.cell_row[self.target].ravel(), self.cell_col[self.target].ravel()
            out[bidx[has], 3, tr[has], tc[has]] = 1.0
            out[:, 4, :H, :W] = self.shelf[:, :-1].reshape(B, H, W)
        return out

    # ------------------------------------------------------------------ metrics
    def episode_metrics(self) -> dict[str, np.ndarray]:
        """SPEC §7 metrics of the episode so far, each ``(B,)``; ``visits`` is ``(B, H, W)``."""
        acc = self._acc
        legs = acc["legs"]
        with np.errstate(invalid="ignore", divide="ignore"):
            avg_path = np.where(legs > 0, acc["leg_steps"] / legs, np.nan)
            optimality = np.where(legs > 0, acc["leg_ratio"] / legs, np.nan)
            idle = np.where(self.t > 0, acc["idle_steps"] / (self.n_agents * self.t), 0.0)
        return {
            "episode_reward": acc["episode_reward"].copy(),
            "deliveries": acc["deliveries"].copy(),
            "avg_path_length": avg_path,
            "path_optimality": optimality,
            "idle_fraction": idle,
            "overridden_actions": acc["overridden_actions"].copy(),
            "collisions": acc["collisions"].copy(),
            "visits": self.visits[:, :-1]
            .reshape(self.num_envs, self.layout.rows, self.layout.cols)
            .copy(),
        }

    # ------------------------------------------------------------------ inspection
    def rc(self, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows and columns of flat cell indices (``-1`` stays ``-1``)."""
        cells = np.asarray(cells)
        return (
            np.where(cells >= 0, self.cell_row[cells], -1),
            np.where(cells >= 0, self.cell_col[cells], -1),
        )

    def _check_env(self, env: int) -> int:
        """``env`` if it names one of the B environments (no negative indexing), else ValueError."""
        if not is_integer(env):
            raise ValueError(f"env must be an integer index, got {env!r}")
        if not 0 <= env < self.num_envs:
            raise ValueError(f"env must be in 0..{self.num_envs - 1}, got {env}")
        return int(env)

    def agent_info(self, env: int = 0) -> list[dict[str, object]]:
        """Per-agent ground truth of one environment (positions as (row, col))."""
        env = self._check_env(env)
        rows, cols = self.rc(self.pos[env])
        trows, tcols = self.rc(self.target[env])
        return [
            {
                "position": (int(rows[n]), int(cols[n])),
                "heading": HEADING_NAMES[int(self.heading[env, n])],
                "status": STATUS_NAMES[int(self.status[env, n])],
                "loaded": bool(self.loaded[env, n]),
                "target": None if self.target[env, n] < 0 else (int(trows[n]), int(tcols[n])),
            }
            for n in range(self.n_agents)
        ]

    def shelf_cells(self, env: int = 0) -> np.ndarray:
        """Flat cells where a shelf rests in environment ``env``."""
        return np.flatnonzero(self.shelf[env, :-1])

    def snapshot(self, env: int = 0) -> dict[str, object]:
        """JSON-ready picture of one environment now (for replays): cells as [row, col]."""
        env = self._check_env(env)
        rows, cols = self.rc(self.pos[env])
        trows, tcols = self.rc(self.target[env])
        metrics = self.episode_metrics()
        return {
            "t": int(self.t[env]),
            "agents": [
                {
                    "pos": [int(rows[n]), int(cols[n])],
                    "heading": int(self.heading[env, n]),
                    "status": STATUS_NAMES[int(self.status[env, n])],
                    "loaded": bool(self.loaded[env, n]),
                    "target": None if self.target[env, n] < 0 else [int(trows[n]), int(tcols[n])],
                }
                for n in range(self.n_agents)
            ],
            "shelves": [
                [int(c // self.layout.cols), int(c % self.layout.cols)]
                for c in self.shelf_cells(env)
            ],
            "metrics": {k: float(v[env]) for k, v in metrics.items() if k != "visits"},
        }
