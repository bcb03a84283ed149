"""The batched warehouse: B independent warehouses stepped at once with NumPy (SPEC §2–§7).

:class:`WarehouseBatch` holds the dynamic state (the arrays of the table in
docs/simulator.md) and runs a step in the order SPEC gives; the work is done by modules
with one job each:

* :mod:`agvmarl.sim.grid` — the static grid: neighbour and action tables, padded
  coordinates, breadth-first distances, the distance tables of observations and rewards;
* :mod:`agvmarl.sim.rng` — counter-based random keys (SplitMix64), one stream per purpose;
* :mod:`agvmarl.sim.masks` — state and sequential masks, choosing and resolving actions;
* :mod:`agvmarl.sim.observe` — local observations and global states (registries);
* :mod:`agvmarl.sim.rewards` — rewards (registry);
* :mod:`agvmarl.sim.tasks` — the task cycle: assignment, legs, storage returns, idle return;
* :mod:`agvmarl.sim.metrics` — the SPEC §7 metric sums and the collision check.
* :mod:`agvmarl.sim.state` — the protocol through which tasks and observations see this
  class's state.

Everything is vectorised over environments and agents; the only Python loops are over
short, fixed things (fixed-point iterations of the sequential mask, stations in an
assignment round). The single environment is this class with ``num_envs=1``. Randomness is
counter-based, so an environment's trajectory depends only on its own seed and actions,
whether it runs alone or in a batch of any size.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agvmarl.config import MAX_SEED, check_count, is_integer, to_mapping
from agvmarl.errors import ConfigError, LayoutError
from agvmarl.limits import check_memory
from agvmarl.sim import kernels, masks, tasks
from agvmarl.sim.config import WarehouseConfig, as_warehouse_config, same_warehouse
from agvmarl.sim.grid import (
    ACTION_NAMES,
    BACK,
    DISTANCES,
    FORWARD,
    HEADING_NAMES,
    LEFT,
    MOVE_DIR,
    N_ACTIONS,
    RIGHT,
    STOP,
    Grid,
    TargetDistances,
    padded_side,
    row_offsets,
    table_bytes,
)
from agvmarl.sim.layout import Layout, load_layout
from agvmarl.sim.metrics import SCALAR_METRICS, EpisodeMetrics, count_collisions
from agvmarl.sim.observe import OBSERVATIONS, STATES
from agvmarl.sim.order import ORDERS, best_allowed_cells
from agvmarl.sim.rewards import REWARDS, Move
from agvmarl.sim.rng import Draw, keys, uniform
from agvmarl.sim.tasks import (
    PICKING,
    STATUS_NAMES,
    TO_PSE,
    TO_SHELF,
    TO_STORAGE,
    WAITING,
)

__all__ = [
    "ACTION_NAMES",
    "BACK",
    "FORWARD",
    "HEADING_NAMES",
    "LEFT",
    "MOVE_DIR",
    "N_ACTIONS",
    "PICKING",
    "RIGHT",
    "SCALAR_METRICS",
    "STATUS_NAMES",
    "STOP",
    "TO_PSE",
    "TO_SHELF",
    "TO_STORAGE",
    "WAITING",
    "StepResult",
    "WarehouseBatch",
    "memory_estimate",
]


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


def memory_estimate(layout: Layout, num_envs: int, config: WarehouseConfig) -> dict[str, int]:
    """Estimated bytes of a :class:`WarehouseBatch` of ``num_envs`` warehouses of ``layout``,
    by part, before building it. The distance tables are filled on first use and counted at
    full size (one row per target: storage cell, entrance, charging cell), as a long run
    fills them."""
    H, W = layout.rows, layout.cols
    cells1 = H * W + 1
    T = int(layout.storage_cells.size + layout.pse_cells.size + layout.charger_cells.size)
    n_agents = config.n_agents if config.n_agents is not None else layout.n_chargers
    v = config.view_size
    P = padded_side(H, W, v) ** 2
    view = OBSERVATIONS[config.observation]
    measures = dict.fromkeys((view.distance, REWARDS[config.reward].distance))
    planes = {name: DISTANCES[name].table_bytes(T, P) for name in measures}
    parts = table_bytes(H, W, T, layout.n_stations, v)
    parts["distance planes"] = sum(planes.values())
    # The local view keeps its distance planes rotated for the 4 headings, and 8 "could
    # stand here" planes per environment (agvmarl.sim.observe.LocalView).
    parts["observation planes"] = 4 * planes[view.distance] + num_envs * 8 * P * 4
    obs_floats = getattr(view, "channels", 2) * v * v
    state_rows, state_cols = config.state_grid(layout)
    state_floats = STATES[config.state].channels * state_rows * state_cols
    # Per environment: 3 flags and 3 int64 per cell (visits, occupancy, a mask's scratch),
    # ~20 int64 per AGV, and one observations() and state() output.
    per_env = 27 * cells1 + 160 * n_agents + 4 * (n_agents * obs_floats + state_floats)
    parts["environments"] = num_envs * per_env
    return parts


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
        self.layout = lay = load_layout(layout)
        self.num_envs = B = num_envs
        self.n_agents = N = base.n_agents if base.n_agents is not None else lay.n_chargers
        if N > lay.n_chargers:
            raise LayoutError(
                lay.name, f"{N} AGVs need {N} charging cells 'C', the layout has {lay.n_chargers}"
            )
        state_grid = base.state_grid(lay)  # LayoutError if an explicit state_size is too small
        # Before the tables are built: a layout or batch that would not fit is refused at once.
        check_memory(
            memory_estimate(lay, B, base),
            f"{B} warehouse(s) of layout {lay.name} ({lay.rows}x{lay.cols} cells)",
            "use fewer environments or a smaller layout (its tables grow with its cells times "
            "its targets: storage cells, entrances and charging cells)",
        )
        self.n_actions = N_ACTIONS
        self.capacity = (
            base.station_capacity if base.station_capacity is not None else -(-N // lay.n_stations)
        )
        g = self.grid = Grid(lay, base.view_size)
        # The grid's tables under the names planners, renderers and tests read.
        self.n_cells, self.norm = g.n_cells, g.norm
        self.cell_row, self.cell_col = g.cell_row, g.cell_col
        self.neighbours, self.passable = g.neighbours, g.passable
        self.is_storage, self.is_charger = g.is_storage, g.is_charger
        self.storage_cells, self.pse_cells = g.storage_cells, g.pse_cells
        self.charger_cells, self.station_pses = g.charger_cells, g.station_pses
        self.pad, self.padded_side, self.padded_cells = g.pad, g.padded_side, g.padded_cells
        self.padded_index, self.padded_passable = g.padded_index, g.padded_passable
        self.target_slot, self.n_target_slots = g.target_slot, g.n_target_slots
        # Observation, global state and reward of the options; each distance measure they
        # name gets one table of each AGV's distance to its target (shared when they agree).
        view_class = OBSERVATIONS[base.observation]
        self.reward = REWARDS[base.reward]
        self.commit_order = ORDERS[base.agent_order]()
        self.distances: dict[str, TargetDistances] = {
            name: DISTANCES[name](g)
            for name in dict.fromkeys((view_class.distance, self.reward.distance))
        }
        self.observer = view_class(g, self.distances[view_class.distance], B, N, base.view_size)
        self.global_state = STATES[base.state]
        self.obs_shape = self.observer.shape
        self.state_shape = (self.global_state.channels, *state_grid)
        self._allocate(B, N)
        self.reset()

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
        # Each AGV's place in the step's drawn order, before an order that follows intents
        # re-sorts it (self.rank is the order in effect).
        self.drawn_rank = self.rank
        # Steps since each AGV last came closer to its target than ever before on its leg,
        # and that closest distance (stalled_steps()).
        self._stalled = np.zeros((B, N), dtype=np.int64)
        self._closest = np.zeros((B, N), dtype=np.float32)
        self.t = np.zeros(B, dtype=np.int64)
        self.episode = np.zeros(B, dtype=np.int64)
        self.seeds = np.zeros(B, dtype=np.uint64)
        self.visits = np.zeros((B, HW1), dtype=np.int64)
        self.metrics = EpisodeMetrics(B, N)
        self._env_offset = row_offsets(B, HW1)
        self._agent_ids = np.arange(N)
        self._occ = np.full((B, HW1), -1, dtype=np.int64)
        self._occ_set = np.zeros(0, dtype=np.int64)
        self._agent_tile = np.tile(np.arange(N), B)
        self._claim = np.full(B * HW1, N, dtype=np.int64)  # masks_given's scratch
        self._claim_cells = np.zeros(HW1, dtype=bool)  # the compiled sequential loop's
        self._moves_cache: masks.Moves | None = None
        self._chosen: tuple | None = None
        self._version = 0

    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        state["_moves_cache"] = None  # rebuilt on demand (and it holds views of the state)
        return state

    # ------------------------------------------------------------------ saving the state
    # The dynamic state, which is all a checkpoint needs: everything else is the layout's
    # and the options' (rebuilt by the constructor) or a cache.
    _STATE_ARRAYS = (
        "pos",
        "heading",
        "status",
        "target",
        "loaded",
        "station",
        "pick_timer",
        "shelf",
        "requested",
        "reserved",
        "open_tasks",
        "order",
        "t",
        "episode",
        "seeds",
        "visits",
    )

    def layout_digest(self) -> str:
        """SHA-256 of the layout's cells (its shape and codes), to recognise it again."""
        codes = np.ascontiguousarray(self.layout.codes, dtype=np.uint8)
        head = f"{codes.shape[0]}x{codes.shape[1]}:".encode()
        return hashlib.sha256(head + codes.tobytes()).hexdigest()

    def state_dict(self) -> dict[str, np.ndarray | int | float | str | list | dict]:
        """The dynamic state as arrays and plain data (no objects to unpickle): what
        :meth:`load_state_dict` needs to continue exactly, in a batch built with the same
        layout, ``num_envs`` and options (those are recorded to be checked, not restored)."""
        return {
            "num_envs": self.num_envs,
            "n_agents": self.n_agents,
            "layout_sha256": self.layout_digest(),
            "config": to_mapping(self.config),
            # The step's drawn order: an order that follows intents re-sorts it in choose()
            # or step(), and does so again after loading.
            "arrays": {
                name: np.argsort(self.drawn_rank, axis=1)
                if name == "order"
                else getattr(self, name).copy()
                for name in self._STATE_ARRAYS
            },
            "metric_sums": {k: v.copy() for k, v in self.metrics.sums.items()},
            "leg_start": self.metrics.leg_start.copy(),
            "leg_optimal": self.metrics.leg_optimal.copy(),
            "seeded": bool(getattr(self, "_seeded", False)),
            "stalled": self._stalled.copy(),
            "closest": self._closest.copy(),
        }

    def load_state_dict(self, d: Mapping[str, Any]) -> None:
        """Continue from :meth:`state_dict` of a batch of the same layout, size and options;
        ValueError naming what differs (nothing is changed then)."""
        for key, mine in (
            ("num_envs", self.num_envs),
            ("n_agents", self.n_agents),
            ("layout_sha256", self.layout_digest()),
        ):
            if d.get(key) != mine:
                raise ValueError(f"the saved warehouse's {key} is {d.get(key)!r}, not {mine!r}")
        if not same_warehouse(d.get("config"), self.config, self.layout):
            raise ValueError(
                f"the saved warehouse's config is {d.get('config')!r}, not "
                f"{to_mapping(self.config)!r}"
            )
        own = {name: getattr(self, name) for name in self._STATE_ARRAYS}
        own.update({f"metric_sums.{k}": v for k, v in self.metrics.sums.items()})
        own.update(leg_start=self.metrics.leg_start, leg_optimal=self.metrics.leg_optimal)
        saved = {
            **dict(d["arrays"]),
            **{f"metric_sums.{k}": v for k, v in dict(d["metric_sums"]).items()},
            "leg_start": d["leg_start"],
            "leg_optimal": d["leg_optimal"],
        }
        if set(saved) != set(own):
            raise ValueError(f"the saved warehouse state has the arrays {sorted(saved)}")
        # (A state dict from before exploration was counter-based also has "explore_rng", a
        # generator's state: nothing uses it now.)
        # A state dict from before stalled_steps() existed has no "stalled" (zeros then), and
        # one from before it counted progress has no "closest" (the distance now then).
        stalled, closest = d.get("stalled"), d.get("closest")
        optional = {"stalled": (stalled, self._stalled), "closest": (closest, self._closest)}
        checked = {name: (saved[name], array) for name, array in own.items()}
        for name, (value, array) in {**checked, **optional}.items():  # before any change
            if name in optional and value is None:
                continue
            if not isinstance(value, np.ndarray) or (value.shape, value.dtype) != (
                array.shape,
                array.dtype,
            ):
                raise ValueError(
                    f"the saved warehouse's {name} is not a {array.dtype} array of shape "
                    f"{array.shape}"
                )
        for name, array in own.items():
            array[...] = saved[name]
        self._seeded = bool(d["seeded"])
        self._stalled[...] = 0 if stalled is None else stalled
        self.rank = np.argsort(self.order, axis=1)
        self.drawn_rank = self.rank
        # Derived state: rebuilt from the arrays, as after a reset or a step.
        self._occ.fill(-1)
        self._occ_set = np.zeros(0, dtype=np.int64)
        self.observer.reset(self)  # its incremental planes follow from positions and shelves
        self._refresh_distances()
        self._closest[...] = self._distance_now() if closest is None else closest
        self._chosen = None
        self._version += 1
        self._moves_cache = None

    def occupancy(self) -> np.ndarray:
        """``(B, cells+1)`` index of the AGV on each cell, -1 if none (rebuilt from ``pos``;
        the same array on every call, valid until the next)."""
        flat = self._occ.reshape(-1)
        jit = kernels.compiled()
        if jit is not None:
            self._occ_set = jit.occupy(flat, self._occ_set, self.pos, self.n_cells + 1)
            return self._occ
        flat[self._occ_set] = -1  # clear only what the last call set
        self._occ_set = (self.pos + self._env_offset).ravel()
        flat[self._occ_set] = self._agent_tile
        return self._occ

    def random_keys(
        self, purpose: int, shape: tuple[int, ...], sub: int = 0, envs: np.ndarray | None = None
    ) -> np.ndarray:
        """``(B, *shape)`` uint64 keys of one random draw for ``purpose`` (a
        :class:`~agvmarl.sim.rng.Draw` value), or ``(E, *shape)`` for ``envs`` only,
        from each environment's seed, episode and step (:func:`agvmarl.sim.rng.keys`)."""
        if envs is None:
            return keys(self.seeds, self.episode, self.t, purpose, shape, sub)
        return keys(self.seeds[envs], self.episode[envs], self.t[envs], purpose, shape, sub)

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
        self._seeded = True
        self.t[:] = 0
        # AGVs on distinct random charging cells, random headings.
        C = self.charger_cells.size
        pick = np.argsort(self.random_keys(Draw.CHARGER, (C,)), axis=1)[:, :N]
        self.pos[:] = self.charger_cells[pick]
        self.heading[:] = (self.random_keys(Draw.HEADING, (N,)) % np.uint64(4)).astype(np.int64)
        self.status[:] = WAITING
        self.target[:] = -1
        self.loaded[:] = False
        self.station[:] = -1
        self.pick_timer[:] = 0
        self.shelf[:] = False
        self.shelf[:, self.layout.shelf_cells] = True
        self.requested[:] = False
        self.reserved[:] = False
        self.observer.reset(self)
        self.open_tasks[:] = 0
        self.visits[:] = 0
        self._stalled[:] = 0
        self._count_visits()
        self.metrics.reset()
        tasks.assign(self)
        if self.config.idle == "return":
            tasks.send_idle_home(self)
        self._refresh_distances()
        self._closest[...] = self._distance_now()
        self._draw_order()

    # ------------------------------------------------------------------ masks
    def _moves(self) -> masks.Moves:
        """The per-state part of the sequential check, computed once per state and order."""
        if self._moves_cache is None:
            self._moves_cache = masks.compute_moves(
                self.grid,
                self.pos,
                self.heading,
                self.loaded,
                self.shelf,
                self.status,
                self.occupancy(),
                self.rank,
                self._claim,
            )
        return self._moves_cache

    def _kernel_state(self) -> tuple[np.ndarray, ...]:
        """What the compiled sequential kernels read (:func:`agvmarl.sim.masks.compiled`)."""
        return (
            self.pos,
            self.heading,
            self.loaded,
            self.shelf,
            self.status,
            self.occupancy(),
            self.order,
            self.rank,
            self._claim_cells,
        )

    def state_mask(self) -> np.ndarray:
        """``(B, N, 5)`` bool: STOP, and moves onto passable, unoccupied cells (SPEC §4)."""
        jit = kernels.compiled()
        if jit is not None:
            return masks.compiled_state_mask(jit, self.grid, self._kernel_state())
        return self._moves().state_mask.copy()

    def sequential_masks(self, committed: np.ndarray | None = None) -> np.ndarray:
        """``(B, N, 5)`` sequential masks given the actions of agents already committed.

        ``committed``: ``(B, N)`` actions, -1 for agents that have not committed; each
        agent's mask is exact when all agents earlier in ``self.order`` have committed (the
        AEC environment asks in that order). Invalid committed actions count as STOP.
        """
        if committed is not None:
            committed = np.asarray(committed, dtype=np.int64)
        jit = kernels.compiled()
        if jit is None:
            return masks.sequential_masks(self._moves(), committed)
        if committed is None:
            committed = np.full((self.num_envs, self.n_agents), -1, dtype=np.int64)
        found = masks.compiled(jit, self.grid, self._kernel_state(), 2, None, committed, True)[1]
        assert found is not None  # need_masks=True
        return found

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
            rng: generator for exploration (default: counter-based draws of each
                environment's seed, episode and step, so that environment b of a batch
                explores exactly as a single environment of its seed).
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
        if np.any(eps > 0):
            if rng is None:
                draws = uniform(self.random_keys(Draw.EXPLORE, (N, 1 + N_ACTIONS)))
                explore, noise = draws[..., 0] < epsilon, draws[..., 1:]  # (B, N), (B, N, A)
            else:
                explore = rng.random((B, N)) < epsilon
                noise = rng.random((B, N, N_ACTIONS))
            scores = np.where(explore[..., None], noise, scores)
        jit = kernels.compiled()
        if self.commit_order.follows_intents:
            self._follow_intents(best_allowed_cells(self, scores))
        if jit is None:
            actions, found, final = masks.best_actions(self._moves(), scores, return_masks)
        else:
            actions, found, final, _ = masks.compiled(
                jit, self.grid, self._kernel_state(), 0, scores, None, return_masks
            )
        self._chosen = (self._version, actions.copy(), final)
        return actions, found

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
        elif self.commit_order.follows_intents and not self._just_chosen(actions):
            # The intents are the actions' own cells.
            cand = self.grid.cand_table[self.pos * 4 + self.heading]  # (B, N, 5)
            self._follow_intents(np.take_along_axis(cand, actions[..., None], -1)[..., 0])

        # 1. Sequential validity: the fixed point of masks.final_cells (exact, SPEC §4).
        jit = kernels.compiled()
        state = self._kernel_state() if jit is not None else None  # also builds self._occ
        moves = self._moves() if jit is None else None
        if self._just_chosen(actions):
            assert self._chosen is not None
            valid, final = np.ones((B, N), dtype=bool), self._chosen[2]  # choose(): all valid
        elif moves is not None:
            final, valid = masks.final_cells(moves, actions)
        else:
            assert state is not None
            final, valid = masks.compiled(jit, self.grid, state, 1, None, actions, False)[2:]
        overridden = ~valid & (actions != STOP)

        # 2. Move, after remembering what rewards compare against.
        distances = self.distances[self.reward.distance]
        had_target = self.target >= 0
        before = distances.now(self.pos)
        old_pos, old_loaded = self.pos, self.loaded.copy()
        old_shelf_under = self.shelf.reshape(-1)[final + self._env_offset]
        status_before = self.status.copy()
        moved = final != old_pos
        move_dir = MOVE_DIR[self.heading, actions]
        self.heading = np.where(moved, move_dir, self.heading)
        self.pos = final
        if moved.any():  # incremental observations (e.g. "another AGV is here" cells)
            b, n = np.nonzero(moved)
            self.observer.moved(self, b, old_pos[b, n], final[b, n])
        self.t += 1
        collisions = count_collisions(
            self._occ, old_pos, final, old_loaded, old_shelf_under, self.passable
        )  # self._occ still holds the old positions (built by _moves or _kernel_state)
        self._count_visits()

        # 3. Rewards (SPEC §6 by default; the reward option).
        arrived = had_target & (final == self.target)
        after = distances.now(final)
        # Progress: an AGV is stalled while it is no closer to its target than it has been on
        # this leg, whether it stands still or goes back and forth (a livelock). Only an AGV
        # with a target counts (a picking or task-less AGV stands by design).
        closer = after < self._closest
        self._stalled = np.where(closer | ~had_target, 0, self._stalled + 1)
        np.minimum(self._closest, after, out=self._closest)
        rewards, global_reward_exact = self.reward(
            Move(had_target, arrived, before, after, status_before)
        )
        global_reward = global_reward_exact.astype(np.float32)

        # 4. Task cycle (SPEC §2).
        self.metrics.add_step(global_reward_exact, status_before == WAITING, overridden, collisions)
        leg_before = self.target.copy()
        tasks.advance(self, status_before, arrived, self.config.pick_steps)
        tasks.assign(self)
        if self.config.idle == "return":
            tasks.send_idle_home(self)
        self._refresh_distances()
        new_leg = (self.target != leg_before) | (self.status != status_before)
        if new_leg.any():  # a new leg starts from where the AGV stands
            self._closest = np.where(new_leg, self._distance_now(), self._closest)
            self._stalled[new_leg] = 0
        self._draw_order()
        truncated = self.t >= self.config.max_steps
        return StepResult(rewards, global_reward, overridden, np.zeros(B, dtype=bool), truncated)

    def _count_visits(self) -> None:
        jit = kernels.compiled()
        if jit is not None:
            jit.count_visits(self.visits, self.pos)
        else:
            np.add.at(self.visits.reshape(-1), (self.pos + self._env_offset).ravel(), 1)

    def _distance_now(self) -> np.ndarray:
        """``(B, N)`` float32 distance of each AGV to its target in the reward's measure
        (normalised, as the reward sees it)."""
        return np.asarray(self.distances[self.reward.distance].now(self.pos), dtype=np.float32)

    def _refresh_distances(self) -> None:
        for table in self.distances.values():
            table.update(self.target, self.loaded)

    def _just_chosen(self, actions: np.ndarray) -> bool:
        """``actions`` are the ones :meth:`choose` returned for this state and order."""
        chosen = self._chosen
        return (
            chosen is not None and chosen[0] == self._version and np.array_equal(chosen[1], actions)
        )

    def _follow_intents(self, dest: np.ndarray) -> None:
        """Re-sort the step's drawn order given each AGV's intended cell ``dest`` ``(B, N)``
        (orders that follow intents, :mod:`agvmarl.sim.order`)."""
        order = self.commit_order.refine(self, dest, self.drawn_rank)
        if not np.array_equal(order, self.order):
            self.order = order
            self.rank = np.argsort(order, axis=1)
            self._moves_cache = None
            self._chosen = None

    def _draw_order(self) -> None:
        # Called once the state of a step (or reset) is final: new state, new caches.
        self._version += 1
        self._moves_cache = None
        self._draw_base_order()
        self.drawn_rank = self.rank

    def _draw_base_order(self) -> None:
        jit = kernels.compiled()
        if not self.commit_order.random:
            self.order = np.tile(self._agent_ids, (self.num_envs, 1))
        elif jit is not None:
            self.order, self.rank = jit.draw_order(
                self.seeds, self.episode, self.t, Draw.ORDER, self.n_agents
            )
            return
        else:
            self.order = np.argsort(self.random_keys(Draw.ORDER, (self.n_agents,)), axis=1)
        self.rank = np.argsort(self.order, axis=1)

    def stalled_steps(self) -> np.ndarray:
        """``(B, N)`` steps since each AGV last came closer to its target than it had been
        on its current leg: standing still counts, and so does going back and forth (a
        livelock). 0 at reset, when a leg starts, after a step that gets closer than ever, and
        while the AGV has no target (waiting for a task or picking). Distances are the reward
        option's measure.

        Read-only; what a controller needs to notice that it is stuck (e.g. the learners'
        ``eval_unstick_after``)."""
        view = self._stalled.view()
        view.flags.writeable = False
        return view

    # ------------------------------------------------------------------ observations
    def observations(self, out: np.ndarray | None = None) -> np.ndarray:
        """``(B, N, *obs_shape)`` float32 local views (SPEC §5; the ``observation`` option,
        :data:`agvmarl.sim.observe.OBSERVATIONS`). ``out`` may be a preallocated array to
        fill."""
        return self.observer(self, out)

    def state(self) -> np.ndarray:
        """``(B, *state_shape)`` float32 global state (SPEC §5; the ``state`` option,
        :data:`agvmarl.sim.observe.STATES`): normalised visit counts, and with
        ``state="rich"`` also AGV positions, loaded AGVs, targets and shelves."""
        out = np.zeros((self.num_envs, *self.state_shape), dtype=np.float32)
        self.global_state.fill(self, out)
        return out

    def shortest_distances(self, target_cell: int, loaded: bool) -> np.ndarray:
        """``(n_cells,)`` int32 breadth-first distance of every cell to ``target_cell``
        (:meth:`agvmarl.sim.grid.Grid.shortest_distances`)."""
        return self.grid.shortest_distances(target_cell, loaded)

    # ------------------------------------------------------------------ metrics
    def episode_metrics(self) -> dict[str, np.ndarray]:
        """SPEC §7 metrics of the episode so far, each ``(B,)``; ``visits`` is ``(B, H, W)``."""
        out = self.metrics.summary(self.t, self.n_agents)
        out["visits"] = (
            self.visits[:, :-1].reshape(self.num_envs, self.layout.rows, self.layout.cols).copy()
        )
        return out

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
