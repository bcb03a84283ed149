"""The simulator's hot loops compiled with Numba (selected by :mod:`agvmarl.sim.kernels`).

Each kernel computes exactly what the NumPy function it names computes (the reference, and
the oracle of tests/sim/test_kernels.py), as plain loops: the sequential mask is a loop over
the commit order instead of the vectorised fixed point of :mod:`agvmarl.sim.masks`, the
observation a copy of window rows instead of a fancy-index gather.

Kernels are compiled on first call and cached on disk (``cache=True``: in ``NUMBA_CACHE_DIR``
if set, else next to this file, else in Numba's user cache directory when the package
directory is read-only; with none writable, :func:`kernel` compiles without a cache).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from numba import njit

# agvmarl.sim.grid.STOP and agvmarl.sim.tasks.PICKING, not imported: grid.breadth_first
# loads this module, so importing grid here would be a cycle (tests/sim/test_kernels.py
# checks that they agree).
STOP = 0
PICKING = 3

_FAST: dict[str, Any] = {"cache": True, "nogil": True, "boundscheck": False}


def kernel(fn: Any) -> Any:
    """``numba.njit`` with the package's options, cached on disk. Where Numba finds no
    writable cache directory it refuses to cache (RuntimeError); the kernel is then compiled
    in every process, with a warning saying how to keep the compiled code."""
    try:
        return njit(**_FAST)(fn)  # type: ignore[call-overload]
    except RuntimeError as exc:
        if "cannot cache" not in str(exc):
            raise
        warnings.warn(
            f"agvmarl: {exc}; compiling {fn.__name__} without a disk cache (each process "
            "compiles it again: set NUMBA_CACHE_DIR to a writable directory)",
            RuntimeWarning,
            stacklevel=2,
        )
        return njit(**{**_FAST, "cache": False})(fn)  # type: ignore[call-overload]


# ---------------------------------------------------------------------- masks (SPEC §4)
@kernel
def _agent_mask(b, i, cand_table, passable, shelf, pos, heading, loaded, status, occ, rank,
                final, claim, sequential, out):  # fmt: skip
    """Mask of AGV ``i`` of env ``b`` into ``out`` ``(5,)``, its destinations' row index
    returned. ``sequential``: given the ``final`` cells of the AGVs earlier in the order
    (those in ``claim``), else the state mask (masks.compute_moves, masks_given)."""
    p = pos[b, i]
    row = p * 4 + heading[b, i]
    out[STOP] = True
    blocked = status[b, i] == PICKING
    ld = loaded[b, i]
    ri = rank[b, i]
    for a in range(1, 5):
        c = cand_table[row, a]
        ok = (not blocked) and passable[c] and not (ld and shelf[b, c])
        if ok:
            j = occ[b, c]
            if sequential:
                if claim[c]:
                    ok = False
                elif j >= 0:
                    # An occupied cell frees up only if its earlier occupant leaves, and
                    # not by a swap.
                    if rank[b, j] < ri:
                        fj = final[b, j]
                        ok = fj != c and fj != p
                    else:
                        ok = False
            elif j >= 0:
                ok = False
        out[a] = ok
    return row


@kernel
def state_mask(cand_table, passable, shelf, pos, heading, loaded, status, occ, rank, out):
    """``out`` ``(B, N, 5)`` bool: the state mask (``Moves.state_mask``)."""
    B, N = pos.shape
    final = pos  # unused by the state mask
    claim = np.zeros(1, dtype=np.bool_)
    for b in range(B):
        for i in range(N):
            _agent_mask(b, i, cand_table, passable, shelf, pos, heading, loaded, status, occ,
                        rank, final, claim, False, out[b, i])  # fmt: skip
    return out


@kernel
def sequential(mode, cand_table, passable, shelf, pos, heading, loaded, status, occ, order,
               rank, scores, actions, claim, need_masks, masks, final):  # fmt: skip
    """The sequential decision of every env, AGV by AGV in commit order.

    ``mode`` 0 (:func:`agvmarl.sim.masks.best_actions`): each AGV takes its best ``scores``
    ``(B, N, 5)`` float64 action under its mask (lowest index on ties), written to
    ``actions``. 1 (``final_cells``): ``actions`` are given; an invalid one ends on the
    AGV's cell. 2 (``sequential_masks``): ``actions`` are the committed ones, -1 for AGVs
    that have not committed (they stay).

    ``claim`` ``(cells+1,)`` bool scratch, all False on entry and exit. Fills ``final``
    ``(B, N)``, and ``masks`` ``(B, N, 5)`` when ``need_masks``; returns ``valid`` ``(B, N)``
    (the action was valid at its turn; for mode 2, also committed).
    """
    B, N = pos.shape
    valid = np.empty((B, N), dtype=np.bool_)
    m = np.empty(5, dtype=np.bool_)
    for b in range(B):
        for k in range(N):
            i = order[b, k]
            row = _agent_mask(b, i, cand_table, passable, shelf, pos, heading, loaded, status,
                              occ, rank, final, claim, True, m)  # fmt: skip
            if mode == 0:
                a = 0
                best = scores[b, i, 0]
                for x in range(1, 5):
                    if m[x] and scores[b, i, x] > best:
                        a, best = x, scores[b, i, x]
                actions[b, i] = a
                ok = True
            else:
                a = actions[b, i]
                if a < 0:
                    a, ok = STOP, False
                else:
                    ok = m[a]
            f = cand_table[row, a] if ok else pos[b, i]
            final[b, i] = f
            valid[b, i] = ok
            claim[f] = True
            if need_masks:
                for x in range(5):
                    masks[b, i, x] = m[x]
        for i in range(N):
            claim[final[b, i]] = False
    return valid


# ---------------------------------------------------------------------- observations
@kernel
def gather_views(src, heading, pos, loaded, rows, window_row, window_col, n_env_planes, S, v,
                 p, out):  # fmt: skip
    """``out`` ``(B, N, 2, v, v)`` float32: the window rows of ``LocalView.__call__``
    from the flat plane buffer ``src``; the AGV's own cell of channel 0 is 1."""
    B, N = pos.shape
    SS = S * S
    for b in range(B):
        for n in range(N):
            h = heading[b, n]
            c = pos[b, n]
            corner = window_row[h, c] * S + window_col[h, c]
            base0 = (b * 8 + (4 if loaded[b, n] else 0) + h) * SS + corner
            base1 = (n_env_planes + rows[b, n] * 4 + h) * SS + corner
            for r in range(v):
                o0 = base0 + r * S
                o1 = base1 + r * S
                for x in range(v):
                    out[b, n, 0, r, x] = src[o0 + x]
                    out[b, n, 1, r, x] = src[o1 + x]
            out[b, n, 0, p, p] = 1.0
    return out


@kernel
def paint_moves(src, plane_offsets, env_stride, passable, shelf, envs, old, new):
    """``LocalView.moved``: cells ``old`` are restored (passable; loaded planes also no
    resting shelf), then cells ``new`` hold an AGV (0 in all 8 planes of their env)."""
    for m in range(envs.size):
        e, c = envs[m], old[m]
        base = e * env_stride
        free = np.float32(1.0) if passable[c] else np.float32(0.0)
        free_loaded = free if not shelf[e, c] else np.float32(0.0)
        for k in range(4):
            src[base + plane_offsets[c, k]] = free
            src[base + plane_offsets[c, k + 4]] = free_loaded
    for m in range(envs.size):
        base = envs[m] * env_stride
        c = new[m]
        for k in range(8):
            src[base + plane_offsets[c, k]] = 0.0


# ---------------------------------------------------------------------- the grid
@kernel
def breadth_first(neighbours, through, sources, unreachable):
    """:func:`agvmarl.sim.grid.breadth_first` with a queue (distances are unique, so the
    result is the same)."""
    n = through.size
    dist = np.full(n, unreachable, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    tail = 0
    for s in sources:
        if dist[s] != 0:
            dist[s] = 0
            queue[tail] = s
            tail += 1
    head = 0
    while head < tail:
        c = queue[head]
        head += 1
        d = dist[c] + 1
        for k in range(4):
            nb = neighbours[c, k]
            if through[nb] and dist[nb] == unreachable:
                dist[nb] = d
                queue[tail] = nb
                tail += 1
    return dist


# ---------------------------------------------------------------------- randomness
# agvmarl.sim.rng's SplitMix64 constants (not imported, as above; the kernel tests compare
# every key of both implementations).
_G = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


@kernel
def _mix64(x):
    x = (x ^ (x >> np.uint64(30))) * _M1
    x = (x ^ (x >> np.uint64(27))) * _M2
    return x ^ (x >> np.uint64(31))


@kernel
def keys(seeds, episode, t, draw_word, size):
    """:func:`agvmarl.sim.rng.keys` as ``(E, size)`` uint64 (``draw_word`` its
    ``_draw_word(purpose, sub)[0]``)."""
    E = seeds.size
    out = np.empty((E, size), dtype=np.uint64)
    for e in range(E):
        step_word = np.uint64(episode[e]) * np.uint64(0x100000000) + np.uint64(t[e])
        base = _mix64(_mix64(seeds[e] ^ _mix64(step_word + _G)) ^ draw_word)
        for k in range(size):
            out[e, k] = _mix64(base + np.uint64(k + 1) * _G)
    return out


# ---------------------------------------------------------------------- metrics
@kernel
def count_collisions(occupant, old, new, old_loaded, shelf_under, passable):
    """:func:`agvmarl.sim.metrics.count_collisions` (shared cells, swaps, impassable cells,
    loaded AGVs moved onto a resting shelf) as ``(B,)`` int64."""
    B, N = new.shape
    out = np.zeros(B, dtype=np.int64)
    for b in range(B):
        srt = np.sort(new[b])
        count = 0
        for k in range(1, N):
            if srt[k] == srt[k - 1]:
                count += 1
        swaps = 0
        for i in range(N):
            c = new[b, i]
            j = occupant[b, c]
            if j >= 0 and j != i and new[b, j] == old[b, i]:
                swaps += 1
            if not passable[c] or (old_loaded[b, i] and shelf_under[b, i] and c != old[b, i]):
                count += 1
        out[b] = count + swaps // 2
    return out
