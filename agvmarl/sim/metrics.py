"""The episode metrics of SPEC §7: per-environment accumulators and the collision check."""

from __future__ import annotations

import numpy as np

from agvmarl.sim import kernels
from agvmarl.sim.grid import row_offsets

# The scalar metrics of SPEC §7, in the order of episode_metrics() (which adds "visits").
SCALAR_METRICS = (
    "episode_reward",
    "deliveries",
    "avg_path_length",
    "path_optimality",
    "idle_fraction",
    "overridden_actions",
    "collisions",
)
# What is summed during an episode; the metrics above are computed from these.
_SUMS = (
    "episode_reward",
    "deliveries",
    "legs",
    "leg_steps",
    "leg_ratio",
    "idle_steps",
    "overridden_actions",
    "collisions",
)


class EpisodeMetrics:
    """Running sums of one episode in each of B environments (float64, ``(B,)`` each), and
    the start and shortest length of every AGV's current leg (``(B, N)``)."""

    def __init__(self, num_envs: int, n_agents: int) -> None:
        self.sums = {k: np.zeros(num_envs, dtype=np.float64) for k in _SUMS}
        self.leg_start = np.zeros((num_envs, n_agents), dtype=np.int64)
        self.leg_optimal = np.zeros((num_envs, n_agents), dtype=np.int64)

    def reset(self) -> None:
        for values in self.sums.values():
            values[:] = 0.0

    def add_step(
        self,
        global_reward: np.ndarray,
        idle: np.ndarray,
        overridden: np.ndarray,
        collisions: np.ndarray,
    ) -> None:
        """One step: ``global_reward`` ``(B,)`` float64, ``idle`` and ``overridden`` ``(B, N)``
        bool (WAITING during the step; action turned into STOP), ``collisions`` ``(B,)``."""
        s = self.sums
        s["collisions"] += collisions
        s["idle_steps"] += idle.sum(axis=1)
        s["overridden_actions"] += overridden.sum(axis=1)
        s["episode_reward"] += global_reward

    def add_deliveries(self, delivered: np.ndarray) -> None:
        """``delivered`` ``(B, N)``: the AGV reached its station's entrance with the shelf."""
        self.sums["deliveries"] += delivered.sum(axis=1)

    def start_legs(self, b: np.ndarray, n: np.ndarray, t: np.ndarray, optimal: np.ndarray) -> None:
        """Agents ``(b, n)`` start a leg at steps ``t`` whose shortest path is ``optimal``."""
        self.leg_start[b, n] = t
        self.leg_optimal[b, n] = optimal

    def finish_legs(self, which: np.ndarray, t: np.ndarray) -> None:
        """The agents ``which`` ``(B, N)`` reached the target of their leg at steps ``t``."""
        s = self.sums
        steps = t[:, None] - self.leg_start
        s["legs"] += which.sum(axis=1)
        s["leg_steps"] += np.where(which, steps, 0).sum(axis=1)
        ratio = steps / np.maximum(self.leg_optimal, 1)
        s["leg_ratio"] += np.where(which, ratio, 0.0).sum(axis=1)

    def summary(self, t: np.ndarray, n_agents: int) -> dict[str, np.ndarray]:
        """The :data:`SCALAR_METRICS` so far, each ``(B,)`` (NaN path metrics before the
        first completed leg), in that order."""
        s = self.sums
        legs = s["legs"]
        with np.errstate(invalid="ignore", divide="ignore"):
            avg_path = np.where(legs > 0, s["leg_steps"] / legs, np.nan)
            optimality = np.where(legs > 0, s["leg_ratio"] / legs, np.nan)
            idle = np.where(t > 0, s["idle_steps"] / (n_agents * t), 0.0)
        return {
            "episode_reward": s["episode_reward"].copy(),
            "deliveries": s["deliveries"].copy(),
            "avg_path_length": avg_path,
            "path_optimality": optimality,
            "idle_fraction": idle,
            "overridden_actions": s["overridden_actions"].copy(),
            "collisions": s["collisions"].copy(),
        }


def count_collisions(
    occupant: np.ndarray,
    old: np.ndarray,
    new: np.ndarray,
    old_loaded: np.ndarray,
    shelf_under: np.ndarray,
    passable: np.ndarray,
) -> np.ndarray:
    """``(B,)`` collisions of one move, an independent check from positions alone: shared
    cells, swaps, AGVs on impassable cells, loaded AGVs moved onto a resting shelf.

    Args:
        occupant: ``(B, cells+1)`` the AGV on each cell at the ``old`` positions, -1 if none.
        old, new: ``(B, N)`` cells before and after the move.
        old_loaded: ``(B, N)`` carried a shelf during the move.
        shelf_under: ``(B, N)`` a shelf rested on the ``new`` cell before the move.
        passable: ``(cells+1,)`` cells an unloaded AGV may stand on.
    """
    jit = kernels.compiled()
    if jit is not None:
        return jit.count_collisions(occupant, old, new, old_loaded, shelf_under, passable)
    B, N = new.shape
    srt = np.sort(new, axis=1)
    shared = (srt[:, 1:] == srt[:, :-1]).sum(axis=1)
    # Swap: i moves onto j's old cell while j moves onto i's old cell.
    j = occupant.reshape(-1)[new + row_offsets(B, occupant.shape[1])]  # who stood here
    j_new = new.reshape(-1)[np.maximum(j, 0) + row_offsets(B, N)]
    swaps = ((j >= 0) & (j != np.arange(N)) & (j_new == old)).sum(axis=1) // 2
    bad_cell = ~passable[new] | (old_loaded & shelf_under & (new != old))
    return shared + swaps + bad_cell.sum(axis=1)
