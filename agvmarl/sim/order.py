"""Commit orders (SPEC §4, the ``agent_order`` option): who commits first in a step.

The sequential mask lets an AGV enter a cell that another AGV leaves in the same step only
if that AGV commits earlier. Under a random order, a column of AGVs driving down an aisle
therefore stalls at every pair drawn back to front; the planners avoid it by choosing their
own order, leaders first (:func:`agvmarl.planners.common.commit_order`). ``leaders`` gives
the same to any controller that only scores actions: the step's random permutation,
re-sorted so that an AGV that means to enter another AGV's cell commits after that AGV.
What each AGV "means" is its own best-scoring move (``choose``) or the action it was given
(``step``), so the order needs nothing but the AGVs' own decisions. Which of two AGVs that
want the same free cell gets it is the random permutation's (``leaders``) or goes to the one
whose leg started earlier (``leaders-oldest``, the planners' priority).

:data:`ORDERS` maps the option's names to classes; to add an order, subclass
:class:`CommitOrder` and add a line there.
"""

from __future__ import annotations

import numpy as np

from agvmarl.sim import kernels
from agvmarl.sim.grid import STOP
from agvmarl.sim.masks import reachable
from agvmarl.sim.state import WarehouseState
from agvmarl.sim.tasks import TO_PSE, TO_SHELF, TO_STORAGE


class CommitOrder:
    """How the commit order of a step is drawn.

    ``random`` says whether the base permutation is drawn afresh each step (counter-based,
    :class:`~agvmarl.sim.rng.Draw` ``ORDER``) or is the agent index. ``follows_intents``
    says whether :meth:`refine` re-sorts it once the AGVs' intended cells are known.
    """

    random = True
    follows_intents = False

    def refine(self, env: WarehouseState, dest: np.ndarray, rank: np.ndarray) -> np.ndarray:
        """``(B, N)`` commit order given each AGV's intended cell (orders that follow
        intents only).

        Args:
            env: the warehouse at the start of the step (``pos``, ``occupancy()``, ...).
            dest: ``(B, N)`` cell each AGV means to end the step on (its own for STOP).
            rank: ``(B, N)`` each AGV's place in the step's drawn permutation.
        """
        raise NotImplementedError(f"{type(self).__name__} does not follow intents")


class RandomOrder(CommitOrder):
    """A fresh permutation every step (SPEC §4's default)."""


class FixedOrder(CommitOrder):
    """Agent index order, every step."""

    random = False


def chain_depth(dest: np.ndarray, pos: np.ndarray, occupant: np.ndarray) -> np.ndarray:
    """``(B, N)`` length of each AGV's chain of leaders: 0 when it stays or means to enter a
    cell that is empty at the start of the step, else 1 + the depth of the AGV on that cell.
    Members of a cycle (a rotation) and those behind one get ``N``.

    Args:
        dest: ``(B, N)`` intended cells; ``pos``: ``(B, N)`` current cells.
        occupant: ``(B, cells+1)`` the AGV on each cell, -1 if none.
    """
    B, N = pos.shape
    ahead = np.take_along_axis(occupant, dest, axis=1)  # (B, N) the AGV on dest, -1
    has_leader = (dest != pos) & (ahead >= 0)
    leader = np.maximum(ahead, 0)
    rows = np.arange(B)[:, None]
    depth = np.zeros((B, N), dtype=np.int64)
    # A chain of length L settles after L rounds; a cycle climbs to the cap N.
    for _ in range(N):
        deeper = np.where(has_leader, np.minimum(depth[rows, leader] + 1, N), 0)
        if np.array_equal(deeper, depth):
            break
        depth = deeper
    return depth


class LeadersFirst(RandomOrder):
    """The step's random permutation, re-sorted so that an AGV commits after the AGV whose
    cell it means to enter (leaders first, whole chains in one step).

    The order sorts by :func:`chain_depth`, then by :meth:`ties` (here the random
    permutation). A cycle of AGVs each entering the next one's cell (a rotation, which
    SPEC §4 cannot realise) comes last: its first member finds its cell held and stops, and
    so does the rest of the cycle.
    """

    follows_intents = True

    def ties(self, env: WarehouseState, rank: np.ndarray) -> np.ndarray:
        """``(B, N)`` keys, smaller first, among AGVs of the same depth."""
        return rank

    def refine(self, env: WarehouseState, dest: np.ndarray, rank: np.ndarray) -> np.ndarray:
        ties = self.ties(env, rank)
        jit = kernels.compiled()
        if jit is not None:
            compiled: np.ndarray = jit.leaders_order(dest, env.pos, env.occupancy(), ties)
            return compiled
        depth = chain_depth(dest, env.pos, env.occupancy())
        n = env.pos.shape[1]
        tie = np.argsort(np.argsort(ties, axis=1, kind="stable"), axis=1)
        order: np.ndarray = np.argsort(depth * n + tie, axis=1, kind="stable")
        return order


def oldest_first_keys(env: WarehouseState, rank: np.ndarray) -> np.ndarray:
    """``(B, N)`` distinct keys, smaller first: AGVs on a leg (TO_SHELF, TO_PSE, TO_STORAGE)
    by the step their leg started, earliest first, then the others (waiting, picking, going
    home); ties by ``rank``, the step's drawn order. The planners' priority
    (:mod:`agvmarl.planners.whca`), shared by ``leaders-oldest`` and the ``priority``
    observation."""
    on_leg = (env.status == TO_SHELF) | (env.status == TO_PSE) | (env.status == TO_STORAGE)
    start = np.where(on_leg, env.metrics.leg_start, (env.t + 1)[:, None])
    keys: np.ndarray = start * env.pos.shape[1] + rank
    return keys


class LeadersOldestFirst(LeadersFirst):
    """:class:`LeadersFirst` whose ties go to the AGV whose current leg started earliest
    (:func:`oldest_first_keys`), then to the random permutation: of two AGVs that want the
    same free cell, the one on the way longer gets it."""

    def ties(self, env: WarehouseState, rank: np.ndarray) -> np.ndarray:
        return oldest_first_keys(env, rank)


def intended_cells(cand: np.ndarray, ok: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """``(B, N)`` cell of each AGV's best-scoring action among those the layout allows.

    Args:
        cand: ``(B, N, 5)`` destination of each action.
        ok: ``(B, N, 5)`` the action's destination is on the grid and passable for the AGV
            (other AGVs ignored; :attr:`agvmarl.sim.masks.Moves.ok`).
        scores: ``(B, N, 5)`` the controller's scores.
    """
    allowed = ok.copy()
    allowed[..., STOP] = True
    best = np.where(allowed, scores, -np.inf).argmax(axis=-1)
    cells: np.ndarray = np.take_along_axis(cand, best[..., None], axis=-1)[..., 0]
    return cells


def best_allowed_cells(env: WarehouseState, scores: np.ndarray) -> np.ndarray:
    """``(B, N)`` intended cells for ``choose(scores)``: :func:`intended_cells` of
    :func:`agvmarl.sim.masks.reachable` (compiled: ``jit.intended_cells``, the same)."""
    g = env.grid
    jit = kernels.compiled()
    if jit is not None:
        cells: np.ndarray = jit.intended_cells(
            g.cand_table, g.passable, env.shelf, env.pos, env.heading, env.loaded, env.status,
            np.ascontiguousarray(scores, dtype=np.float64),
        )  # fmt: skip
        return cells
    cand, ok = reachable(g, env.pos, env.heading, env.loaded, env.shelf, env.status)
    return intended_cells(cand, ok, scores)


# The ``agent_order`` option: name -> commit order class.
ORDERS: dict[str, type[CommitOrder]] = {
    "random": RandomOrder,
    "fixed": FixedOrder,
    "leaders": LeadersFirst,
    "leaders-oldest": LeadersOldestFirst,
}
