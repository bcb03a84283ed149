"""An upper bound on the expected deliveries per episode that no controller can beat.

Two resources limit deliveries: the AGVs' time (every delivery needs a congestion-free
cycle storage → shelf → PSE → pick → storage) and the stations (a PSE holds one AGV at a
time, a station has at most ``station_capacity`` open tasks). ``throughput_bound`` bounds
each from the layout and the settings alone, using *lower* bounds on every time (grid
distances that ignore shelves, other AGVs, headings) and, for the random choices of SPEC §2
(the shelf of a task, the storage cell a shelf goes back to), lower bounds on their expected
values that hold in every state. The derivation is in ``docs/throughput_bound.md``; the
symbols below are the same.

NumPy only; nothing here needs a simulator instance.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from agvmarl.errors import ConfigError, LayoutError
from agvmarl.sim.config import WarehouseConfig, as_warehouse_config
from agvmarl.sim.layout import DIRECTIONS, Layout, load_layout

# Above this many (storage cell, grid cell) pairs, pair distances fall back to the Manhattan
# distance (a lower bound of the grid distance) and the TO_SHELF leg to its minimum of 1.
EXACT_PAIR_LIMIT = 1_000_000
_A_GRID = 64  # truncation levels tried for the renewal argument (any level is valid)


@dataclass(frozen=True)
class BoundResult:
    """The bound and its parts (deliveries per episode unless said otherwise).

    Attributes:
        deliveries: the bound, ``min(agent_bound, station_bound)``.
        binding: ``"agents"`` or ``"stations"``, whichever is smaller.
        agent_bound: ``n_agents * per_agent``.
        per_agent: bound on one AGV's expected deliveries.
        station_bound: sum over stations of ``min(capacity, service)``.
        service_bound: sum over PSEs of the one-AGV-at-a-time limit.
        capacity_bound: sum over stations of the open-task limit.
        cycle_lower: lower bound on the expected steps from one delivery of an AGV to its
            next (no truncation), ``mu`` in the derivation.
        first_cycle_lower: lower bound on the expected steps to an AGV's first delivery.
        min_cycle: the shortest possible cycle (steps), ``L_min``.
        truncation: the level ``a`` that gave ``per_agent``.
        exact_distances: grid (BFS) pair distances were used, not Manhattan.
    """

    layout: str
    n_agents: int
    n_stations: int
    n_pses: int
    station_capacity: int
    pick_steps: int
    max_steps: int
    deliveries: float
    binding: str
    agent_bound: float
    per_agent: float
    station_bound: float
    service_bound: float
    capacity_bound: float
    cycle_lower: float
    first_cycle_lower: float
    min_cycle: int
    truncation: float
    exact_distances: bool

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------- distances
def _neighbour_table(layout: Layout) -> np.ndarray:
    """``(cells+1, 4)`` neighbours N, E, S, W; off-grid and the sentinel map to ``cells``."""
    H, W = layout.rows, layout.cols
    HW = H * W
    nbr = np.full((HW + 1, 4), HW, dtype=np.int64)
    r, c = np.divmod(np.arange(HW), W)
    for d, (dr, dc) in enumerate(DIRECTIONS):
        rr, cc = r + dr, c + dc
        ok = (rr >= 0) & (rr < H) & (cc >= 0) & (cc < W)
        nbr[:HW, d] = np.where(ok, rr * W + cc, HW)
    return nbr


def _bfs(nbr: np.ndarray, through: np.ndarray, source: int, inf: int) -> np.ndarray:
    """``(cells,)`` breadth-first distances from ``source`` over cells with ``through``."""
    HW = through.size - 1
    dist = np.full(HW + 1, inf, dtype=np.int64)
    dist[source] = 0
    frontier = np.array([source])
    d = 0
    while frontier.size:
        d += 1
        nb = np.unique(nbr[frontier].ravel())
        nb = nb[through[nb] & (dist[nb] == inf)]
        dist[nb] = d
        frontier = nb
    return dist[:HW]


class _Grid:
    """Grid distances over every cell an unloaded AGV may use (a loaded AGV's cells are a
    subset, so these are lower bounds on any AGV's travel time)."""

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.nbr = _neighbour_table(layout)
        self.through = np.append(layout.passable_unloaded, False)
        self.inf = 4 * layout.n_cells + 4
        self.row, self.col = np.divmod(np.arange(layout.n_cells), layout.cols)

    def from_cells(self, sources: np.ndarray, exact: bool = True) -> np.ndarray:
        """``(len(sources), cells)`` distances (Manhattan when not ``exact``)."""
        if not exact:
            sr, sc = self.row[sources], self.col[sources]
            return np.abs(sr[:, None] - self.row) + np.abs(sc[:, None] - self.col)
        return np.stack([_bfs(self.nbr, self.through, int(s), self.inf) for s in sources])


# ---------------------------------------------------------------------- truncated means
def _sorted_smallest(values: np.ndarray, m: int) -> np.ndarray:
    """The ``m`` smallest entries of each row, sorted (``values`` ``(R, K)``, ``m <= K``)."""
    part = np.partition(values, m - 1, axis=1)[:, :m] if m < values.shape[1] else values
    return np.sort(part, axis=1)


class _TruncatedMean:
    """``mean_j min(shift + V[row, j], a)`` for many (row, shift) pairs at once.

    ``V`` ``(R, m)`` holds sorted integer rows; the mean of the truncated values needs the
    count of entries below ``a - shift`` (one ``searchsorted`` on the rows laid end to end)
    and a prefix sum.
    """

    def __init__(self, V: np.ndarray) -> None:
        self.R, self.m = V.shape
        self.offset = float(V.max() - V.min() + 2) if V.size else 1.0
        self.flat = (V + np.arange(self.R)[:, None] * self.offset - V.min()).ravel()
        self.base = float(V.min()) if V.size else 0.0
        self.cums = np.concatenate([np.zeros((self.R, 1)), np.cumsum(V, axis=1)], axis=1)

    def __call__(self, rows: np.ndarray, shift: np.ndarray, a: float) -> np.ndarray:
        rows = np.asarray(rows)
        u = np.clip(a - shift - self.base, -0.5, self.offset - 1.5)  # stay inside the row
        # Entries strictly below a - shift (equal ones give a either way).
        pos = np.searchsorted(self.flat, u + rows * self.offset, side="left")
        count = pos - rows * self.m
        left = self.m - count  # entries that the truncation replaces by a
        rest = np.where(left > 0, np.inf, 0.0) if np.isinf(a) else left * a  # no 0 * inf
        total = self.cums[rows, count] + count * shift + rest
        return total / self.m


def _mean_smallest(values: np.ndarray, m: int, axis: int) -> np.ndarray:
    """Mean of the ``m`` smallest entries along ``axis``."""
    part = np.partition(values, m - 1, axis=axis) if m < values.shape[axis] else values
    return np.take(part, np.arange(m), axis=axis).mean(axis=axis)


# ---------------------------------------------------------------------- the bound
def throughput_bound(
    layout: str | Layout, config: WarehouseConfig | Mapping[str, Any] | None = None, **options: Any
) -> BoundResult:
    """Upper bound on the expected deliveries per episode of any controller.

    Args:
        layout: built-in name, layout file or :class:`Layout`.
        config: the warehouse settings (``n_agents``, ``station_capacity``, ``pick_steps``,
            ``max_steps`` matter); keyword ``options`` override its fields.
    """
    lay = load_layout(layout)
    cfg = as_warehouse_config(config, **options)
    N = cfg.n_agents if cfg.n_agents is not None else lay.n_chargers
    if N > lay.n_chargers:
        raise LayoutError(
            lay.name, f"{N} AGVs need {N} charging cells 'C', the layout has {lay.n_chargers}"
        )
    if N < 1:
        raise ConfigError(f"n_agents must be >= 1, got {N}")
    n_st = lay.n_stations
    cap = cfg.station_capacity if cfg.station_capacity is not None else -(-N // n_st)
    T, p = int(cfg.max_steps), int(cfg.pick_steps)

    grid = _Grid(lay)
    storage, chargers, pses = lay.storage_cells, lay.charger_cells, lay.pse_cells
    K, S_sh = storage.size, lay.shelf_cells.size
    passable = np.flatnonzero(lay.passable_unloaded)
    # Random choices are uniform over sets of at least this size in every state (SPEC §2):
    m_r = K - S_sh + 1  # free storage cells when a shelf is sent back
    m_k = max(1, S_sh - N + 1)  # free shelves when a task is assigned
    exact = K * lay.n_cells <= EXACT_PAIR_LIMIT

    D_pse = grid.from_cells(pses)  # (E, cells)
    # g[s, c]: a shelf lifted at c reaches the nearest PSE of station s in >= g steps.
    g = np.stack([D_pse[lay.pse_station == s][:, storage].min(axis=0) for s in range(n_st)])
    A = D_pse[:, storage]  # (E, K): PSE -> storage cell (the TO_STORAGE leg)
    if exact:
        D_store = grid.from_cells(storage)  # (K, cells), symmetric distances
        P = np.maximum(1, D_store[:, storage])  # (K, K): r -> c, at least one step
        X_all = np.maximum(1, D_store[:, passable].T)  # (X, K): any cell -> c
        X_chg = np.maximum(1, D_store[:, chargers].T)  # (C, K)
    else:
        P = np.ones((K, K), dtype=np.int64)[:1]  # r-independent: the leg takes >= 1 step
        X_all = np.ones((1, K), dtype=np.int64)
        X_chg = np.maximum(1, grid.from_cells(chargers, exact=False)[:, storage])

    # First TO_SHELF origin: the charging cells when every AGV gets a task at reset.
    all_at_reset = N <= n_st * cap and S_sh >= N
    X_first = X_chg if all_at_reset else X_all

    def leg_rows(X: np.ndarray) -> np.ndarray:
        """(len(X)*S, m_k) sorted smallest values of X[x, c] + g[s, c] over c."""
        vals = X[:, None, :] + g[None, :, :]  # (X, S, K)
        return _sorted_smallest(vals.reshape(-1, K), m_k)

    cyc_rows = leg_rows(P)  # rows (r, s): TO_SHELF from r + TO_PSE
    first_rows = leg_rows(X_first)
    slot_rows = leg_rows(X_all)
    cyc, first, slot = (_TruncatedMean(v) for v in (cyc_rows, first_rows, slot_rows))
    n_r = P.shape[0]  # K (exact) or 1 (no dependence on r)

    def mu_cycle(a: float) -> float:
        """Lower bound on E[min(L_j, a)] for a cycle j >= 2 (any PSE e it starts at)."""
        E = pses.size
        shift = p + A  # (E, K)
        if n_r == 1:
            # No dependence on r but through the shift: tabulate once per shift value.
            values = np.arange(int(shift.max()) + 1, dtype=float)
            rows = np.repeat(np.arange(n_st), values.size)
            table = cyc(rows, np.tile(values, n_st), a).reshape(n_st, values.size)
            psi = table.min(axis=0)[shift]
        else:
            e_idx, r_idx, s_idx = np.meshgrid(
                np.arange(E), np.arange(K), np.arange(n_st), indexing="ij"
            )
            rows = r_idx * n_st + s_idx
            psi = cyc(rows.ravel(), shift[e_idx, r_idx].ravel().astype(float), a)
            psi = psi.reshape(E, K, n_st).min(axis=2)
        return float(_mean_smallest(psi, m_r, axis=1).min())

    def mu_rows(tm: _TruncatedMean, n_rows: int, shift: float, a: float) -> np.ndarray:
        rows = np.arange(n_rows * n_st)
        return tm(rows, np.full(rows.size, shift), a).reshape(n_rows, n_st)

    inf_a = float(np.inf)
    mu = mu_cycle(inf_a)
    mu1 = float(mu_rows(first, X_first.shape[0], 0.0, inf_a).min())
    to_pse = (P + g.min(axis=0)[None, :]).min(axis=1)  # (n_r,): r -> shelf -> PSE
    L_min = int(p + (A.min(axis=0) + (to_pse if n_r == K else to_pse[0])).min())
    L1_min = int(first_rows[:, 0].min())
    # Truncation levels: any a >= 1 gives a valid bound; try a grid over the plausible range.
    L_max = int(p + A.max() + max(P.max(), X_all.max()) + g.max())
    levels = np.unique(np.linspace(max(1.0, L_min), max(L_min, L_max), _A_GRID).round())
    best, best_a = np.inf, inf_a
    for a in levels:
        m_a = mu_cycle(float(a))
        m1_a = float(mu_rows(first, X_first.shape[0], 0.0, float(a)).min())
        value = (T + a - m1_a) / m_a
        if value < best:
            best, best_a = value, float(a)
    deterministic = 0.0 if T < L1_min else 1.0 + (T - L1_min) // L_min
    per_agent = max(0.0, min(best, deterministic))

    # Stations: open-task slots (a task occupies its slot from assignment to the end of its
    # pick) and the PSEs (one AGV at a time, a delivery every pick_steps + 1 steps at most).
    C_min = slot_rows[:, 0].reshape(-1, n_st).min(axis=0) + p  # (S,)
    best_s = np.full(n_st, np.inf)
    for a in levels:
        mc = mu_rows(slot, X_all.shape[0], float(p), float(a)).min(axis=0)  # (S,)
        best_s = np.minimum(best_s, (T + p + a) / mc - 1.0)
    det = (T + p) // C_min
    capacity_s = cap * np.maximum(0.0, np.minimum(best_s, det))
    # First possible delivery at each PSE: from a charging cell to a shelf to the PSE.
    first_at = (X_chg.min(axis=0)[None, :] + D_pse[:, storage]).min(axis=1)  # (E,)
    per_pse = np.where(first_at <= T, 1 + (T - first_at) // (p + 1), 0).astype(float)
    service_s = np.array([per_pse[lay.pse_station == s].sum() for s in range(n_st)])
    station_bound = float(np.minimum(capacity_s, service_s).sum())
    agent_bound = N * per_agent
    deliveries = min(agent_bound, station_bound)
    return BoundResult(
        layout=lay.name,
        n_agents=int(N),
        n_stations=int(n_st),
        n_pses=int(pses.size),
        station_capacity=int(cap),
        pick_steps=p,
        max_steps=T,
        deliveries=float(deliveries),
        binding="agents" if agent_bound <= station_bound else "stations",
        agent_bound=float(agent_bound),
        per_agent=float(per_agent),
        station_bound=station_bound,
        service_bound=float(per_pse.sum()),
        capacity_bound=float(capacity_s.sum()),
        cycle_lower=mu,
        first_cycle_lower=mu1,
        min_cycle=L_min,
        truncation=best_a,
        exact_distances=bool(exact),
    )
