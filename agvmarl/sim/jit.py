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

# agvmarl.sim.grid.STOP and the statuses of agvmarl.sim.tasks, not imported: grid.breadth_first
# loads this module, so importing grid here would be a cycle (tests/sim/test_kernels.py
# checks that they agree).
STOP = 0
WAITING, TO_SHELF, TO_PSE, PICKING, TO_STORAGE = range(5)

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
def gather_views(stand, values, heading, pos, loaded, rows, corner, steps, SS, v, p, out):
    """``out`` ``(B, N, 2, v, v)`` float32: ``LocalView.__call__`` read from unrotated
    planes of ``SS`` floats. Channel 0 from env ``b``'s heading-N "could stand here" plane
    (unloaded / loaded) in the flat ``stand`` (``LocalView._src``, 8 planes per env), its
    own cell 1; channel 1 from the AGV's row of the distance table, the flat ``values``.
    The window of heading ``h`` on cell ``c`` starts at ``corner[h, c]`` and walks
    ``steps[h]`` = (next row, next column) in flat cells: the rows of the plane rotated by
    ``h``."""
    B, N = pos.shape
    for b in range(B):
        for n in range(N):
            h = heading[b, n]
            start = corner[h, pos[b, n]]
            step_r, step_x = steps[h, 0], steps[h, 1]
            o0 = (b * 8 + (4 if loaded[b, n] else 0)) * SS + start
            o1 = rows[b, n] * SS + start
            for r in range(v):
                for x in range(v):
                    d = r * step_r + x * step_x
                    out[b, n, 0, r, x] = stand[o0 + d]
                    out[b, n, 1, r, x] = values[o1 + d]
            out[b, n, 0, p, p] = 1.0
    return out


@kernel
def paint_moves(src, plane_offsets, env_stride, passable, shelf, envs, old, new):
    """``LocalView.moved`` on the planes ``plane_offsets`` ``(cells+1, 2K)`` (K unloaded,
    then K loaded planes of each cell): cells ``old`` are restored (passable; loaded planes
    also no resting shelf), then cells ``new`` hold an AGV (0 in all planes of their env)."""
    K = plane_offsets.shape[1] // 2
    for m in range(envs.size):
        e, c = envs[m], old[m]
        base = e * env_stride
        free = np.float32(1.0) if passable[c] else np.float32(0.0)
        free_loaded = free if not shelf[e, c] else np.float32(0.0)
        for k in range(K):
            src[base + plane_offsets[c, k]] = free
            src[base + plane_offsets[c, k + K]] = free_loaded
    for m in range(envs.size):
        base = envs[m] * env_stride
        c = new[m]
        for k in range(2 * K):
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
    seen_in = np.full(occupant.shape[1], -1, dtype=np.int64)  # the last env with an AGV here
    for b in range(B):
        count = 0  # AGVs on a cell an earlier AGV of the env took: the sorted pairs' count
        for i in range(N):
            c = new[b, i]
            if seen_in[c] == b:
                count += 1
            seen_in[c] = b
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


# ---------------------------------------------------------------------- state and distances
@kernel
def count_visits(visits, pos):
    """``visits`` ``(B, cells+1)`` += 1 on each AGV's cell ``pos`` ``(B, N)`` (the
    ``np.add.at`` of ``WarehouseBatch.step``)."""
    B, N = pos.shape
    for b in range(B):
        for i in range(N):
            visits[b, pos[b, i]] += 1


@kernel
def occupy(flat_occ, previous, pos, stride):
    """``WarehouseBatch.occupancy``: clear the flat cells ``previous`` of ``flat_occ``
    ``(B * stride,)``, write each AGV's index on its cell of ``pos`` ``(B, N)``; returns the
    flat cells written ``(B * N,)`` (what the next call clears)."""
    for c in previous:
        flat_occ[c] = -1
    B, N = pos.shape
    written = np.empty(B * N, dtype=np.int64)
    for b in range(B):
        for i in range(N):
            c = b * stride + pos[b, i]
            flat_occ[c] = i
            written[b * N + i] = c
    return written


@kernel
def distances_now(values, rows, padded_index, pos):
    """:meth:`agvmarl.sim.grid.TargetDistances.now`: ``values[rows, padded_index[pos]]``
    as ``(B, N)`` float32."""
    B, N = pos.shape
    out = np.empty((B, N), dtype=np.float32)
    for b in range(B):
        for i in range(N):
            out[b, i] = values[rows[b, i], padded_index[pos[b, i]]]
    return out


@kernel
def _manhattan(r, c, tr, tc, H, W, steps):
    """What ``ManhattanDistances``' plane for the target at row ``tr``, column ``tc`` holds
    on the cell at row ``r``, column ``c`` of the layout (``H x W`` cells; anything else is
    off the grid: 1.0): ``steps[|Δrow| + |Δcol|]``, ``steps`` ``(H + W - 1,)`` float32 the
    plane's values of 0, 1, … steps (:attr:`agvmarl.sim.grid.ManhattanDistances.step_values`)."""
    if 0 <= r < H and 0 <= c < W:
        return steps[abs(r - tr) + abs(c - tc)]
    return np.float32(1.0)


@kernel
def manhattan_planes(values, rows, targets, S, p, shape, steps):
    """``ManhattanDistances._fill`` of the planes ``values[rows]`` ``(R, S * S)`` float32
    for the target cells ``targets`` ``(R,)``: :func:`_manhattan` on every padded cell."""
    H, W = shape
    for m in range(rows.size):
        plane = values[rows[m]]
        tr, tc = targets[m] // W, targets[m] % W
        for r in range(S):
            for c in range(S):
                plane[r * S + c] = _manhattan(r - p, c - p, tr, tc, H, W, steps)


@kernel
def manhattan_now(rows, target_cells, pos, padded_index, S, p, shape, steps):
    """``ManhattanDistances.now`` computed, not read: ``(B, N)`` float32 for AGVs on
    ``pos`` ``(B, N)`` whose distance-table rows are ``rows`` (0: no target, 0.0; else
    target ``target_cells[row - 1]``); cells at ``padded_index`` of a padded grid ``S``
    wide holding the layout of ``shape`` at ``(p, p)``; ``steps`` as in :func:`_manhattan`."""
    B, N = pos.shape
    H, W = shape
    out = np.zeros((B, N), dtype=np.float32)
    for b in range(B):
        for i in range(N):
            row = rows[b, i]
            if row > 0:
                q, target = padded_index[pos[b, i]], target_cells[row - 1]
                r, c, tr, tc = q // S - p, q % S - p, target // W, target % W
                out[b, i] = _manhattan(r, c, tr, tc, H, W, steps)
    return out


# ---------------------------------------------------------------------- shortest paths
@kernel
def shortest_paths(neighbours, through, is_storage, target, loaded, unreachable):
    """:meth:`agvmarl.sim.grid.Grid._compute_paths`: ``(cells+1,)`` int64 distances to
    ``target`` through the cells ``through`` ``(cells+1,)``; ``loaded``: a storage cell no
    path reaches is one step from its best neighbour (read before any is changed)."""
    dist = breadth_first(neighbours, through, np.array([target], dtype=np.int64), unreachable)
    if loaded:
        before = dist.copy()
        for c in range(dist.size - 1):
            if is_storage[c] and before[c] == unreachable:
                best = unreachable
                for k in range(4):
                    best = min(best, before[neighbours[c, k]])
                dist[c] = best + 1 if best < unreachable else unreachable
    return dist


@kernel
def _path_length(paths, ready, through, neighbours, is_storage, target_slot, unreachable,
                 loaded, target, cell):  # fmt: skip
    """Shortest steps from ``cell`` to ``target`` (:meth:`agvmarl.sim.grid.Grid.path_lengths`
    for one AGV), filling the table row ``paths[loaded, slot]`` ``(cells+1,)`` int32 on
    first use as ``Grid.shortest_distances`` does."""
    li = 1 if loaded else 0
    slot = target_slot[target]
    if not ready[li, slot]:
        dist = shortest_paths(neighbours, through[li], is_storage, target, loaded, unreachable)
        for c in range(dist.size):
            paths[li, slot, c] = dist[c]
        ready[li, slot] = True
    return paths[li, slot, cell]


# ---------------------------------------------------------------------- the task cycle
@kernel
def _draw_base(seed, episode, t, purpose, sub):
    """The per-(env, step, purpose, sub-draw) word of :func:`agvmarl.sim.rng.keys`; key
    ``k`` of the draw is :func:`_draw` ``(base, k)``."""
    word = _mix64(np.uint64((purpose << 32) | sub) + _G)
    step_word = np.uint64(episode) * np.uint64(0x100000000) + np.uint64(t)
    return _mix64(_mix64(seed ^ _mix64(step_word + _G)) ^ word)


@kernel
def _draw(base, k):
    return _mix64(base + np.uint64(k + 1) * _G)


@kernel
def draw_order(seeds, episode, t, purpose, n_agents):
    """``WarehouseBatch._draw_order``, random: ``order`` ``(B, N)`` int64, the argsort of the
    keys of draw ``purpose``, and ``rank`` its inverse. The keys are 64-bit hashes, distinct
    but with probability ~N²/2^65, so any sort gives NumPy's argsort."""
    B, N = seeds.size, n_agents
    order = np.empty((B, N), dtype=np.int64)
    rank = np.empty((B, N), dtype=np.int64)
    keys_b = np.empty(N, dtype=np.uint64)
    for b in range(B):
        base = _draw_base(seeds[b], episode[b], t[b], purpose, 0)
        for k in range(N):
            keys_b[k] = _draw(base, k)
        if N <= 16:  # insertion sort (NumPy's for short rows): no allocation per env
            for k in range(N):
                order[b, k] = k
            for k in range(1, N):
                j, key = k, keys_b[k]
                while j > 0 and keys_b[order[b, j - 1]] > key:
                    order[b, j] = order[b, j - 1]
                    j -= 1
                order[b, j] = k
        else:
            order[b] = np.argsort(keys_b)
        for k in range(N):
            rank[b, order[b, k]] = k
    return order, rank


@kernel
def _start_leg(tables, loaded, b, i, t_b, target, pos, leg_start, leg_optimal):
    """:func:`agvmarl.sim.tasks.start_legs` for AGV ``i`` of env ``b``; ``tables`` is
    :meth:`agvmarl.sim.grid.Grid.path_tables`."""
    paths, ready, through, neighbours, is_storage, target_slot, unreachable = tables
    leg_start[b, i] = t_b
    leg_optimal[b, i] = _path_length(paths, ready, through, neighbours, is_storage, target_slot,
                                     unreachable, loaded, target[b, i], pos[b, i])  # fmt: skip


@kernel
def _free_draw(base, n, free):
    """``argmax(where(free, keys, 0))`` over the ``n`` keys of the draw ``base`` for the
    entries where ``free(k)`` (a bool array): the first largest key, 0 when none is free.
    Keys of entries that are not free are not computed."""
    best = np.uint64(0)
    pick = 0
    for k in range(n):
        if free[k]:
            key = _draw(base, k)
            if key > best:
                best, pick = key, k
    return pick


@kernel
def advance(status_before, arrived, pick_steps, storage_purpose, seeds, episode, t, cells,
            nearest_pse, tables, pos, status, target, loaded, station, pick_timer, shelf,
            requested, reserved, open_tasks, leg_start, leg_optimal, deliveries):  # fmt: skip
    """:func:`agvmarl.sim.tasks.advance` and its :func:`~agvmarl.sim.tasks.send_to_storage`,
    env by env, but the finished legs' metrics (``metrics.finish_legs``, called before).

    ``status_before``, ``arrived`` ``(B, N)``; ``cells`` the storage cells;
    ``nearest_pse`` ``(stations, cells+1)`` (:meth:`agvmarl.sim.grid.Grid.nearest_pse`'s
    table); ``tables`` :meth:`~agvmarl.sim.grid.Grid.path_tables`; then the state arrays
    updated in place, ``deliveries`` the ``(B,)`` float64 metric sum.
    """
    B, N = pos.shape
    C = cells.size
    free = np.empty(C, dtype=np.bool_)
    for b in range(B):
        busy = False
        for i in range(N):
            busy = busy or arrived[b, i] or status[b, i] == PICKING
        if not busy:
            continue  # nothing below would change (most envs, most steps)
        for i in range(N):  # lift the shelf: carry it to the station's nearest entrance
            if arrived[b, i] and status_before[b, i] == TO_SHELF:
                c = pos[b, i]
                shelf[b, c] = False
                requested[b, c] = False
                loaded[b, i] = True
                status[b, i] = TO_PSE
                target[b, i] = nearest_pse[station[b, i], c]
                _start_leg(tables, True, b, i, t[b], target, pos, leg_start, leg_optimal)
        delivered = 0
        for i in range(N):
            if arrived[b, i] and status_before[b, i] == TO_PSE:
                delivered += 1
                status[b, i] = PICKING
                pick_timer[b, i] = pick_steps + 1  # counted down below
                target[b, i] = -1
        deliveries[b] += delivered
        rnd = 0  # send_to_storage: one draw per AGV whose picking ended, lowest index first
        for i in range(N):
            if status[b, i] != PICKING:
                continue
            pick_timer[b, i] -= 1
            if pick_timer[b, i] > 0:
                continue
            open_tasks[b, station[b, i]] -= 1
            station[b, i] = -1
            status[b, i] = TO_STORAGE
            for k in range(C):
                free[k] = not shelf[b, cells[k]] and not reserved[b, cells[k]]
            base = _draw_base(seeds[b], episode[b], t[b], storage_purpose, rnd)
            choice = cells[_free_draw(base, C, free)]
            target[b, i] = choice
            reserved[b, choice] = True
            _start_leg(tables, True, b, i, t[b], target, pos, leg_start, leg_optimal)
            rnd += 1
        for i in range(N):
            if arrived[b, i] and status_before[b, i] == TO_STORAGE:  # lay the shelf down
                c = pos[b, i]
                shelf[b, c] = True
                reserved[b, c] = False
                loaded[b, i] = False
                status[b, i] = WAITING
                target[b, i] = -1
            elif arrived[b, i] and status_before[b, i] == WAITING:  # home ("return" mode)
                target[b, i] = -1


@kernel
def assign(station_purpose, shelf_purpose, agent_purpose, seeds, episode, t, cells, capacity,
           tables, pos, status, target, station, shelf, requested, open_tasks, leg_start,
           leg_optimal):  # fmt: skip
    """:func:`agvmarl.sim.tasks.assign`, env by env: rounds while the env has a waiting AGV,
    a free shelf and a station below ``capacity``; in each, the stations in the order of
    their keys each give their best-keyed free shelf to the best-keyed waiting AGV.
    Arguments as in :func:`advance`; ``open_tasks`` ``(B, stations)``."""
    B, N = pos.shape
    C, S = cells.size, open_tasks.shape[1]
    waiting = np.empty(N, dtype=np.bool_)
    free = np.empty(C, dtype=np.bool_)
    station_keys = np.empty(S, dtype=np.uint64)
    for b in range(B):
        for rnd in range(N + 1):
            n_waiting = 0
            for i in range(N):
                waiting[i] = status[b, i] == WAITING  # returning idle AGVs too
                n_waiting += waiting[i]
            room = False
            for s in range(S):
                room = room or open_tasks[b, s] < capacity
            if n_waiting == 0 or not room:
                break
            n_free = 0
            for k in range(C):
                free[k] = shelf[b, cells[k]] and not requested[b, cells[k]]
                n_free += free[k]
            if n_free == 0:
                break
            base = _draw_base(seeds[b], episode[b], t[b], station_purpose, rnd)
            for s in range(S):
                station_keys[s] = _draw(base, s)
            station_order = np.argsort(station_keys)  # distinct keys: NumPy's order
            for j in range(S):
                st = station_order[j]
                if open_tasks[b, st] >= capacity or n_waiting == 0 or n_free == 0:
                    continue
                sub = rnd * S + j
                k = _free_draw(_draw_base(seeds[b], episode[b], t[b], shelf_purpose, sub), C,
                               free)  # fmt: skip
                a = _free_draw(_draw_base(seeds[b], episode[b], t[b], agent_purpose, sub), N,
                               waiting)  # fmt: skip
                requested[b, cells[k]] = True
                status[b, a] = TO_SHELF
                target[b, a] = cells[k]
                station[b, a] = st
                open_tasks[b, st] += 1
                _start_leg(tables, False, b, a, t[b], target, pos, leg_start, leg_optimal)
                waiting[a] = False
                n_waiting -= 1
                free[k] = False
                n_free -= 1


@kernel
def send_idle_home(return_purpose, seeds, episode, t, chargers, is_charger, occupant, pos,
                   status, target):  # fmt: skip
    """:func:`agvmarl.sim.tasks.send_idle_home`, env by env: the r-th waiting AGV off a
    charging cell without a target (lowest index first) draws (sub-draw r) a charging cell
    ``chargers`` that no AGV stands on (``occupant`` ``(B, cells+1)``) or heads for."""
    B, N = pos.shape
    C = chargers.size
    taken = np.zeros(occupant.shape[1], dtype=np.bool_)  # some AGV's target; reset per env
    free = np.empty(C, dtype=np.bool_)
    for b in range(B):
        rnd = 0
        for i in range(N):
            if status[b, i] != WAITING or target[b, i] >= 0 or is_charger[pos[b, i]]:
                continue
            if rnd == 0:
                for j in range(N):
                    if target[b, j] >= 0:
                        taken[target[b, j]] = True
            n_free = 0
            for k in range(C):
                free[k] = occupant[b, chargers[k]] < 0 and not taken[chargers[k]]
                n_free += free[k]
            base = _draw_base(seeds[b], episode[b], t[b], return_purpose, rnd)
            if n_free > 0:
                c = chargers[_free_draw(base, C, free)]
                target[b, i] = c
                taken[c] = True
            rnd += 1
        if rnd > 0:
            for j in range(N):
                if target[b, j] >= 0:
                    taken[target[b, j]] = False


# ---------------------------------------------------------------------- commit orders
@kernel
def intended_cells(cand_table, passable, shelf, pos, heading, loaded, status, scores):
    """:func:`agvmarl.sim.order.intended_cells` of :func:`agvmarl.sim.masks.reachable`'s
    ``(cand, ok)``: ``(B, N)`` cell of each AGV's best-scoring action that the layout allows
    (first best on ties, as ``argmax``)."""
    B, N = pos.shape
    out = np.empty((B, N), dtype=np.int64)
    for b in range(B):
        for i in range(N):
            row = pos[b, i] * 4 + heading[b, i]
            best, best_cell = scores[b, i, STOP], pos[b, i]
            if status[b, i] != PICKING:
                for a in range(1, 5):
                    c = cand_table[row, a]
                    if not passable[c] or (loaded[b, i] and shelf[b, c]):
                        continue
                    if scores[b, i, a] > best:
                        best, best_cell = scores[b, i, a], c
            out[b, i] = best_cell
    return out


@kernel
def leaders_order(dest, pos, occupant, tie):
    """:class:`agvmarl.sim.order.LeadersFirst`'s order: ``(B, N)`` agents sorted by
    :func:`~agvmarl.sim.order.chain_depth` of ``dest``, then by ``tie`` (distinct keys per
    env, smaller first)."""
    B, N = pos.shape
    order = np.empty((B, N), dtype=np.int64)
    leader = np.empty(N, dtype=np.int64)
    key = np.empty(N, dtype=np.int64)
    tie_rank = np.empty(N, dtype=np.int64)
    for b in range(B):
        for i in range(N):
            ahead = occupant[b, dest[b, i]]
            leader[i] = ahead if (dest[b, i] != pos[b, i] and ahead >= 0) else -1
        tie_order = np.argsort(tie[b], kind="mergesort")  # stable, as the reference
        for k in range(N):
            tie_rank[tie_order[k]] = k
        for i in range(N):
            # Walk the chain of leaders: its length, or N where it runs into a cycle.
            depth, j = 0, leader[i]
            while j >= 0 and depth < N:
                depth += 1
                j = leader[j]
            key[i] = depth * N + tie_rank[i]
        order[b] = np.argsort(key, kind="mergesort")
    return order
