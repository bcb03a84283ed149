"""Action masks (SPEC §4) as functions of the state: the state mask and the sequential mask.

The sequential mask of the k-th AGV in commit order depends on where the earlier AGVs end
the step. Instead of a loop over the order, the joint decision is the fixed point of
``final -> pick(masks_given(final))``, where :func:`masks_given` applies the rules to every
AGV at once given a guess of every AGV's final cell. Because an AGV's mask depends only on
the guesses of earlier AGVs, the map has exactly one fixed point, reached from any start
after at most N rounds (two or three in practice); environments whose start cannot change
(:func:`unsettled`) skip the iteration.

Everything is ``(B, N, 5)`` over environments, agents and actions (STOP, FORWARD, RIGHT, LEFT,
BACK), and vectorised over environments.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from agvmarl.sim.grid import STOP, Grid, row_offsets
from agvmarl.sim.tasks import PICKING

# pick(mask (E, N, 5), envs) -> (actions (E, N), final cells (E, N)) for environments envs
# (an index array, or slice(None) for all).
Pick = Callable[[np.ndarray, Any], tuple[np.ndarray, np.ndarray]]


@dataclass
class Moves:
    """The per-state part of the sequential check, computed once per state and order.

    Arrays of the actions are ``(B, N, 5)``; ``pos`` and ``rank`` are the state's ``(B, N)``.
    """

    cand: np.ndarray  # destination cell
    ok: np.ndarray  # on the grid, passable for this AGV, allowed by its status
    flat_cand: np.ndarray  # destination as an index into (B * (cells+1)) arrays
    empty: np.ndarray  # no AGV on the destination at the start of the step
    occ_flat: np.ndarray  # index into (B * N) arrays of the destination's occupant
    occ_earlier: np.ndarray  # that occupant commits earlier
    state_mask: np.ndarray  # ok and empty (SPEC §4 state mask)
    blocked: np.ndarray  # ok, but the destination holds an earlier AGV at the start
    pos: np.ndarray  # (B, N) cells at the start of the step
    rank: np.ndarray  # (B, N) place of each AGV in the commit order
    env_offset: np.ndarray  # (B, 1) first index of each environment in (B * (cells+1))
    claim: np.ndarray  # (B * (cells+1),) scratch of masks_given, all N between calls


def compute_moves(
    grid: Grid,
    pos: np.ndarray,
    heading: np.ndarray,
    loaded: np.ndarray,
    shelf: np.ndarray,
    status: np.ndarray,
    occupant: np.ndarray,
    rank: np.ndarray,
    claim: np.ndarray,
) -> Moves:
    """:class:`Moves` of a state.

    Args:
        pos, heading, loaded, status, rank: ``(B, N)`` state of the AGVs.
        shelf: ``(B, cells+1)`` a shelf rests on the cell.
        occupant: ``(B, cells+1)`` the AGV on each cell, -1 if none.
        claim: ``(B * (cells+1),)`` int64 scratch filled with N (kept by the caller).
    """
    B, N = pos.shape
    env_offset = row_offsets(B, shelf.shape[1])
    cand, ok = reachable(grid, pos, heading, loaded, shelf, status)
    flat_cand = cand + env_offset[..., None]
    occupant_at = occupant.reshape(-1)[flat_cand]  # (B, N, 5); -1 = empty at start
    empty = occupant_at < 0
    occ_flat = np.maximum(occupant_at, 0) + row_offsets(B, N)[..., None]
    occ_earlier = rank.reshape(-1)[occ_flat] < rank[..., None]
    state_mask = ok & empty
    state_mask[..., STOP] = True
    # Moves that only the sequential mask can allow: onto a cell whose occupant commits
    # earlier (and might leave).
    blocked = ok & ~empty & occ_earlier
    blocked[..., STOP] = False
    return Moves(
        cand,
        ok,
        flat_cand,
        empty,
        occ_flat,
        occ_earlier,
        state_mask,
        blocked,
        pos,
        rank,
        env_offset,
        claim,
    )


def reachable(
    grid: Grid,
    pos: np.ndarray,
    heading: np.ndarray,
    loaded: np.ndarray,
    shelf: np.ndarray,
    status: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(cand, ok)``, both ``(B, N, 5)``: each action's destination cell, and whether the
    layout and the AGV's load and status allow it (on the grid, passable, no shelf for a
    loaded AGV, no move while PICKING; STOP always) — other AGVs ignored.

    Args:
        pos, heading, loaded, status: ``(B, N)`` state of the AGVs.
        shelf: ``(B, cells+1)`` a shelf rests on the cell.
    """
    cand = grid.cand_table[pos * 4 + heading]  # (B, N, 5)
    ok = grid.passable[cand]
    if loaded.any():
        flat_cand = cand + row_offsets(*shelf.shape)[..., None]
        ok &= ~(loaded[..., None] & shelf.reshape(-1)[flat_cand])
    ok[..., STOP] = True
    picking = status == PICKING
    if picking.any():
        ok[picking, 1:] = False
    return cand, ok


def masks_given(moves: Moves, final: np.ndarray, envs: np.ndarray) -> np.ndarray:
    """Sequential masks ``(E, N, 5)`` of environments ``envs`` when every agent ends the
    step on ``final`` ``(B, N)`` (rules (a) and (b) of SPEC §4 for all AGVs at once)."""
    n_agents = final.shape[1]
    rank = moves.rank[envs]
    flat_final = (final[envs] + moves.env_offset[envs]).ravel()
    flat_cand = moves.flat_cand[envs]
    claim = moves.claim  # all N ("unclaimed") between calls
    # Lowest commit rank that claims each cell (STOP claims the AGV's own cell).
    np.minimum.at(claim, flat_final, rank.ravel())
    claimed = claim[flat_cand] < rank[..., None]
    claim[flat_final] = n_agents
    cand = moves.cand[envs]
    occ_final = final.reshape(-1)[moves.occ_flat[envs]]
    # An occupied cell frees up only if its (earlier) occupant leaves, and not by a swap.
    freed = (
        moves.occ_earlier[envs] & (occ_final != cand) & (occ_final != moves.pos[envs][..., None])
    )
    mask = moves.ok[envs] & ~claimed & (moves.empty[envs] | freed)
    mask[..., STOP] = True
    return mask


def fixed_point(
    moves: Moves,
    pick: Pick,
    actions: np.ndarray,
    final: np.ndarray,
    active: np.ndarray,
    need_masks: bool,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Iterate ``final -> pick(masks_given(final))`` to its unique fixed point.

    Args:
        pick: the decision rule given a mask.
        actions, final: ``(B, N)`` starting guess (``pick`` under the state mask).
        active: environments whose guess may not be the fixed point yet; the others are
            known to be settled (see :func:`unsettled`) and are not iterated.
        need_masks: also return the sequential masks ``(B, N, 5)`` of every environment.

    Returns:
        ``actions`` and ``final`` ``(B, N)`` at the fixed point, and the masks (or None).
        Environments are independent, so each one leaves the iteration once it is stable.
    """
    B, N = final.shape
    actions, final = actions.copy(), final.copy()
    masks = np.empty(moves.cand.shape, dtype=bool) if need_masks else None
    settled = np.ones(B, dtype=bool)
    settled[active] = False
    for _ in range(N + 2):
        if active.size == 0:
            break
        mask = masks_given(moves, final, active)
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
        masks[envs] = masks_given(moves, final, envs)
    return actions, masks, final


def unsettled(final: np.ndarray, maybe_more: np.ndarray) -> np.ndarray:
    """Environments where a guess ``final`` ``(B, N)`` picked under the state mask may not be
    the fixed point.

    Under the sequential mask an AGV loses a cell only to an earlier AGV that ends there
    (so two guesses on one cell), and gains only cells whose earlier occupant leaves
    (``maybe_more`` ``(B, N)``: it would prefer such a cell). Elsewhere the guess is the
    answer.
    """
    srt = np.sort(final, axis=1)
    shared = (srt[:, 1:] == srt[:, :-1]).any(axis=1)
    return np.flatnonzero(shared | maybe_more.any(axis=1))


def best_actions(
    moves: Moves, scores: np.ndarray, need_masks: bool
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Each AGV in commit order takes its best-scoring action ``scores`` ``(B, N, 5)`` under
    its sequential mask (lowest action index on ties): ``(actions, masks or None, final)``."""
    cand = moves.cand

    def pick(mask: np.ndarray, envs: np.ndarray | slice) -> tuple[np.ndarray, np.ndarray]:
        actions = np.argmax(np.where(mask, scores[envs], -np.inf), axis=2)
        return actions, np.take_along_axis(cand[envs], actions[..., None], axis=2)[..., 0]

    # Start from everyone's favourite under the state mask: usually already the answer.
    actions, final = pick(moves.state_mask, slice(None))
    best = np.take_along_axis(scores, actions[..., None], axis=2)
    prefers_blocked = np.asarray((moves.blocked & (scores >= best)).any(axis=2))
    active = unsettled(final, prefers_blocked)
    return fixed_point(moves, pick, actions, final, active, need_masks)


def final_cells(moves: Moves, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where every AGV ends the step when ``actions`` ``(B, N)`` are executed in commit order,
    an action invalid at its turn becoming STOP: ``(final cells, valid)``, both ``(B, N)``."""
    cand_a = np.take_along_axis(moves.cand, actions[..., None], axis=2)[..., 0]

    def pick(mask: np.ndarray, envs: np.ndarray | slice) -> tuple[np.ndarray, np.ndarray]:
        ok_a = np.take_along_axis(mask, actions[envs][..., None], axis=2)[..., 0]
        return actions[envs], np.where(ok_a, cand_a[envs], moves.pos[envs])

    start = pick(moves.state_mask, slice(None))[1]
    wants_blocked = np.take_along_axis(moves.blocked, actions[..., None], axis=2)[..., 0]
    active = unsettled(start, wants_blocked)
    final = fixed_point(moves, pick, actions, start, active, need_masks=False)[2]
    return final, final == cand_a


def sequential_masks(moves: Moves, committed: np.ndarray | None) -> np.ndarray:
    """``(B, N, 5)`` sequential masks given the actions ``committed`` ``(B, N)`` of agents
    that already committed (-1 for the others; None: nobody). Each agent's mask is exact
    when all agents earlier in the order have committed. Invalid committed actions count as
    STOP."""
    B = moves.pos.shape[0]
    if committed is None:
        return masks_given(moves, moves.pos, np.arange(B))
    done = committed >= 0
    acts = np.where(done, committed, STOP)
    cand_a = np.take_along_axis(moves.cand, acts[..., None], axis=2)[..., 0]

    def pick(mask: np.ndarray, envs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = acts[envs]
        valid = np.take_along_axis(mask, a[..., None], axis=2)[..., 0] & done[envs]
        return a, np.where(valid, cand_a[envs], moves.pos[envs])

    everyone = np.arange(B)
    masks = fixed_point(moves, pick, acts, moves.pos.copy(), everyone, need_masks=True)[1]
    assert masks is not None  # need_masks=True
    return masks


def compiled(
    jit: Any,
    grid: Grid,
    state: tuple[np.ndarray, ...],
    mode: int,
    scores: np.ndarray | None,
    actions: np.ndarray | None,
    need_masks: bool,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """The sequential decision by the compiled loop over the commit order
    (:func:`agvmarl.sim.jit.sequential`), for the compiled kernels.

    Args:
        jit: the :mod:`agvmarl.sim.jit` module.
        state: ``(pos, heading, loaded, shelf, status, occupant, order, rank, claim)`` as in
            :func:`compute_moves`, ``order`` ``(B, N)`` the commit order and ``claim`` a
            ``(cells+1,)`` bool scratch, all False.
        mode: 0 as :func:`best_actions` (``scores``), 1 as :func:`final_cells` (``actions``),
            2 as :func:`sequential_masks` (``actions`` committed, -1 for the others).

    Returns:
        ``(actions, masks or None, final, valid)``, ``(B, N)`` each but the masks.
    """
    pos, heading, loaded, shelf, status, occupant, order, rank, claim = state
    B, N = pos.shape
    if mode == 0:
        assert scores is not None
        # float64 keeps every comparison of np.argmax(np.where(mask, scores, -inf)).
        scores = np.ascontiguousarray(scores, dtype=np.float64)
        actions = np.empty((B, N), dtype=np.int64)
    else:
        assert actions is not None
        scores = np.zeros((1, 1, 1))
        actions = np.ascontiguousarray(actions, dtype=np.int64)
    masks = np.empty((B, N, 5) if need_masks else (1, 1, 5), dtype=bool)
    final = np.empty((B, N), dtype=np.int64)
    valid = jit.sequential(
        mode,
        grid.cand_table,
        grid.passable,
        shelf,
        pos,
        heading,
        loaded,
        status,
        occupant,
        order,
        rank,
        scores,
        actions,
        claim,
        need_masks,
        masks,
        final,
    )
    return actions, masks if need_masks else None, final, valid


def compiled_state_mask(jit: Any, grid: Grid, state: tuple[np.ndarray, ...]) -> np.ndarray:
    """``(B, N, 5)`` the state mask by :func:`agvmarl.sim.jit.state_mask` (``state`` as in
    :func:`compiled`)."""
    pos, heading, loaded, shelf, status, occupant, _, rank, _ = state
    out = np.empty((*pos.shape, 5), dtype=bool)
    return jit.state_mask(
        grid.cand_table, grid.passable, shelf, pos, heading, loaded, status, occupant, rank, out
    )
