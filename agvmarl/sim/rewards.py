"""Rewards: a registry of functions of one step's move (SPEC §6 and variants).

A reward sees a :class:`Move` (who had a target, who arrived, the distances to the target
before and after the move in the measure it names, the statuses during the move) and
returns the individual rewards and the global reward. The simulator picks one by the
``reward`` option (:data:`REWARDS`).

To add one: write a :class:`Reward` subclass (set ``distance`` to a name of
:data:`agvmarl.sim.grid.DISTANCES` if "closer" is measured otherwise) and add a line to
:data:`REWARDS`; ``--set env.reward=NAME`` then selects it and tests/sim/test_registries.py
runs it.
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import numpy as np

from agvmarl.sim.tasks import TO_PSE


class Move(NamedTuple):
    """One step's move as a reward sees it, before the task cycle reacts (``(B, N)`` each).

    Attributes:
        had_target: the AGV had a target before the move.
        arrived: it had one and stands on it after the move.
        before, after: its normalised distance to that target (in the reward's ``distance``)
            before and after the move; 0 without a target.
        status: its status during the move (``TO_PSE`` and ``arrived``: a delivery).
    """

    had_target: np.ndarray
    arrived: np.ndarray
    before: np.ndarray
    after: np.ndarray
    status: np.ndarray


def shared(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rewards of ``points`` ``(B, N)`` in units of 1/N (SPEC §6 divides by the number of
    AGVs): individual ``points / N`` as float32 ``(B, N)`` and the global reward
    ``points.sum / N`` as float64 ``(B,)``.

    Integer points keep the global reward exact: it is rounded once, so it stays in
    [-1, +1] (a float32 sum of 14 float32(1/14) is 1.0000001).
    """
    n = points.shape[1]
    return (points / n).astype(np.float32), points.sum(axis=1) / n


class Reward:
    """A reward function; subclasses implement ``__call__``.

    ``distance`` names the measure (:data:`agvmarl.sim.grid.DISTANCES`) of ``Move.before``
    and ``Move.after``.
    """

    distance: ClassVar[str] = "manhattan"

    def __call__(self, move: Move) -> tuple[np.ndarray, np.ndarray]:
        """``(B, N)`` float32 individual rewards and ``(B,)`` float64 global reward."""
        raise NotImplementedError


class Progress(Reward):
    """SPEC §6 (the paper's): +1/N when the AGV arrives at its target or gets closer to it
    by the Manhattan distance, -1/N otherwise, 0 without a target; the global reward is the
    sum over AGVs."""

    def signs(self, move: Move) -> np.ndarray:
        """``(B, N)`` int: +1 arrived or closer, -1 not, 0 without a target."""
        closer = move.after < move.before
        return np.where(move.had_target, np.where(move.arrived | closer, 1, -1), 0)

    def __call__(self, move: Move) -> tuple[np.ndarray, np.ndarray]:
        return shared(self.signs(move))


class ShortestProgress(Progress):
    """:class:`Progress` with "closer" measured by the shortest-path distance (loaded AGVs
    on the static loaded graph, as the "shortest" observation)."""

    distance = "shortest"


class DeliveryBonus(Progress):
    """:class:`Progress` plus 1 for each delivery (an AGV reaching its station's entrance
    with the shelf): +1 to the delivering AGV's reward and to the global reward, so the
    global reward can exceed 1. The dense shaping leads an AGV to its targets; the bonus
    gives a critic the quantity SPEC §7 measures."""

    def __call__(self, move: Move) -> tuple[np.ndarray, np.ndarray]:
        n = move.arrived.shape[1]
        delivered = move.arrived & (move.status == TO_PSE)
        return shared(self.signs(move) + n * delivered)


class Waste(Reward):
    """Minus the steps an AGV wastes, by the shortest-path distance: 0 for a step closer to
    its target (arriving included), -1/N for standing still with a target, -2/N for a step
    away from it (which a step back must undo), 0 without a target; the global reward is
    the sum over AGVs.

    A leg's undiscounted return is then minus its excess over the shortest path,
    ``-(stops + 2 * steps away) / N``, the waste of ``benchmarks/step_budget.py``: stepping
    away and back costs what waiting two steps costs. SPEC §6's reward charges a step away
    no more than a stop and repays the step back, which makes dithering in front of an
    occupied station cheaper than waiting there (docs/results/README.md, "Where `small`'s gap").
    One step changes the shortest-path distance by -1, 0 (standing) or +1.
    """

    distance = "shortest"

    def __call__(self, move: Move) -> tuple[np.ndarray, np.ndarray]:
        closer = move.arrived | (move.after < move.before)
        away = move.after > move.before
        return shared(np.where(move.had_target & ~closer, np.where(away, -2, -1), 0))


# The ``reward`` option: name -> reward function.
REWARDS: dict[str, Reward] = {
    "paper": Progress(),
    "shortest": ShortestProgress(),
    "delivery": DeliveryBonus(),
    "waste": Waste(),
}
