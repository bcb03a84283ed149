"""The dynamic state of a batch of warehouses, as the simulator's modules see it.

:class:`~agvmarl.sim.core.WarehouseBatch` holds it; the task cycle (:mod:`agvmarl.sim.tasks`)
updates it and the observation and global-state builders (:mod:`agvmarl.sim.observe`) read
it through this protocol, so that they need not import the core (which imports them).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from agvmarl.sim.grid import Grid
from agvmarl.sim.metrics import EpisodeMetrics


class WarehouseState(Protocol):
    """B warehouses of one layout with N AGVs each (docs/simulator.md, "State, in arrays").

    Cells are flat indices; arrays over cells have ``n_cells + 1`` entries, the last one the
    off-grid sentinel.
    """

    num_envs: int  # B
    n_agents: int  # N
    n_cells: int
    capacity: int  # open tasks a station may have
    grid: Grid  # the static tables
    metrics: EpisodeMetrics  # the episode's metric sums
    pos: np.ndarray  # (B, N) cell of each AGV
    heading: np.ndarray  # (B, N) 0..3 = N, E, S, W
    status: np.ndarray  # (B, N) WAITING … TO_STORAGE (agvmarl.sim.tasks)
    target: np.ndarray  # (B, N) cell of the target, -1 for none
    loaded: np.ndarray  # (B, N) carries a shelf
    station: np.ndarray  # (B, N) station of the AGV's task, -1 for none
    pick_timer: np.ndarray  # (B, N) picking steps left
    shelf: np.ndarray  # (B, cells+1) a shelf rests on the cell
    requested: np.ndarray  # (B, cells+1) that shelf is some task's
    reserved: np.ndarray  # (B, cells+1) an AGV returns a shelf here
    visits: np.ndarray  # (B, cells+1) AGV-steps on the cell this episode
    open_tasks: np.ndarray  # (B, stations) tasks of each station not finished yet
    drawn_rank: np.ndarray  # (B, N) each AGV's place in the commit order drawn for this step
    t: np.ndarray  # (B,) steps of the episode so far
    episode: np.ndarray  # (B,) episodes since the seeds were set
    seeds: np.ndarray  # (B,) uint64 seed of each environment (agvmarl.sim.rng)

    def random_keys(
        self, purpose: int, shape: tuple[int, ...], sub: int = 0, envs: np.ndarray | None = None
    ) -> np.ndarray:
        """``(B or E, *shape)`` uint64 keys of one counter-based random draw."""
        ...

    def occupancy(self) -> np.ndarray:
        """``(B, cells+1)`` index of the AGV on each cell, -1 if none."""
        ...
