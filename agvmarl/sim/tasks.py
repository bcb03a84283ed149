"""The task cycle of SPEC §2: assignment, lifting, delivery, picking, storage returns.

An AGV goes WAITING → TO_SHELF (a station's task) → TO_PSE (carrying the shelf) → PICKING
(``pick_steps`` steps at the entrance) → TO_STORAGE (a random free storage cell) → WAITING.
Each arrow of a leg starts the leg's path-length bookkeeping (``path_optimality``).

The functions update the state arrays of a :class:`~agvmarl.sim.state.WarehouseState` (the
core's) in place, vectorised over environments; the loops are over assignment rounds and
stations. With the compiled kernels (:mod:`agvmarl.sim.kernels`) :func:`advance`,
:func:`assign` and :func:`send_idle_home` run as their twins in :mod:`agvmarl.sim.jit`,
env by env (each env's draws are its own, so the order of envs does not matter); the NumPy
code below is the reference.
"""

from __future__ import annotations

import numpy as np

from agvmarl.sim import kernels
from agvmarl.sim.grid import row_offsets
from agvmarl.sim.rng import Draw
from agvmarl.sim.state import WarehouseState

# AGV status (SPEC §2).
WAITING, TO_SHELF, TO_PSE, PICKING, TO_STORAGE = range(5)
STATUS_NAMES = ("WAITING", "TO_SHELF", "TO_PSE", "PICKING", "TO_STORAGE")

_NO_KEY = np.uint64(0)  # below every drawn key: argmax over keys skips cells marked so


def advance(
    env: WarehouseState, status_before: np.ndarray, arrived: np.ndarray, pick_steps: int
) -> None:
    """React to the AGVs that reached their target this step (``arrived`` ``(B, N)``, in the
    status ``status_before`` they had during the move), and count picking down: an AGV
    picks for ``pick_steps`` steps after its delivery."""
    if not arrived.any() and not (env.status == PICKING).any():
        return  # nothing below would change (most steps)
    jit = kernels.compiled()
    if jit is not None:
        legs_done = arrived & (
            (status_before == TO_SHELF) | (status_before == TO_PSE) | (status_before == TO_STORAGE)
        )
        if legs_done.any():
            env.metrics.finish_legs(legs_done, env.t)  # before new legs overwrite their start
        m = env.metrics
        jit.advance(status_before, arrived, pick_steps, Draw.STORAGE, env.seeds, env.episode,
                    env.t, env.grid.storage_cells, env.grid.nearest_pse_table(),
                    env.grid.path_tables(), env.pos, env.status, env.target, env.loaded,
                    env.station, env.pick_timer, env.shelf, env.requested, env.reserved,
                    env.open_tasks, m.leg_start, m.leg_optimal, m.sums["deliveries"])  # fmt: skip
        return
    flat_shelf, flat_req = env.shelf.reshape(-1), env.requested.reshape(-1)
    here = env.pos + row_offsets(env.num_envs, env.n_cells + 1)
    lift = arrived & (status_before == TO_SHELF)
    deliver = arrived & (status_before == TO_PSE)
    lay_down = arrived & (status_before == TO_STORAGE)
    legs_done = lift | deliver | lay_down
    if legs_done.any():
        env.metrics.finish_legs(legs_done, env.t)
    if lift.any():
        flat_shelf[here[lift]] = False
        b, n = np.nonzero(lift)
        flat_req[here[lift]] = False
        env.loaded |= lift
        env.status[lift] = TO_PSE
        env.target[b, n] = env.grid.nearest_pse(env.station[b, n], env.pos[b, n])
        start_legs(env, b, n, loaded=True)
    if deliver.any():
        env.metrics.add_deliveries(deliver)
        env.status[deliver] = PICKING
        env.pick_timer[deliver] = pick_steps + 1  # counted down below
        env.target[deliver] = -1
    picking = env.status == PICKING
    if picking.any():
        env.pick_timer[picking] -= 1
        done = picking & (env.pick_timer <= 0)
        if done.any():
            send_to_storage(env, done)
    if lay_down.any():
        flat_shelf[here[lay_down]] = True
        env.reserved.reshape(-1)[here[lay_down]] = False
        env.loaded &= ~lay_down
        env.status[lay_down] = WAITING
        env.target[lay_down] = -1
    # Idle AGVs that reached their charging cell ("return" mode).
    home = arrived & (status_before == WAITING)
    if home.any():
        env.target[home] = -1


def start_legs(env: WarehouseState, b: np.ndarray, n: np.ndarray, loaded: bool) -> None:
    """Agents ``(b, n)`` got a new target now: remember when, and its shortest length."""
    optimal = env.grid.path_lengths(env.target[b, n], env.pos[b, n], loaded)
    env.metrics.start_legs(b, n, env.t[b], optimal)


def send_to_storage(env: WarehouseState, done: np.ndarray) -> None:
    """AGVs whose picking ended (``done`` ``(B, N)``) get a random free storage cell, one at a
    time per env; their station's task closes."""
    flat_res = env.reserved.reshape(-1)
    np.subtract.at(env.open_tasks, (np.nonzero(done)[0], env.station[done]), 1)
    env.station[done] = -1
    env.status[done] = TO_STORAGE
    pending = done.copy()
    cells = env.grid.storage_cells
    rnd = 0
    while pending.any():
        envs = np.flatnonzero(pending.any(axis=1))
        agents = np.argmax(pending[envs], axis=1)
        free = ~env.shelf[envs][:, cells] & ~env.reserved[envs][:, cells]
        keys = env.random_keys(Draw.STORAGE, (cells.size,), sub=rnd, envs=envs)
        choice = cells[np.argmax(np.where(free, keys, _NO_KEY), axis=1)]
        env.target[envs, agents] = choice
        flat_res[choice + envs * (env.n_cells + 1)] = True
        pending[envs, agents] = False
        start_legs(env, envs, agents, loaded=True)
        rnd += 1


def assign(env: WarehouseState) -> None:
    """Stations (in random order) below capacity give random free shelves to random
    waiting AGVs, round after round while both exist (SPEC §2)."""
    cells = env.grid.storage_cells
    jit = kernels.compiled()
    if jit is not None:
        m = env.metrics
        jit.assign(Draw.STATION, Draw.SHELF, Draw.AGENT, env.seeds, env.episode, env.t, cells,
                   env.capacity, env.grid.path_tables(), env.pos, env.status, env.target,
                   env.station, env.shelf, env.requested, env.open_tasks, m.leg_start,
                   m.leg_optimal)  # fmt: skip
        return
    S = env.grid.n_stations
    for rnd in range(env.n_agents + 1):
        waiting = env.status == WAITING  # returning idle AGVs can be assigned too
        free_shelf = env.shelf[:, cells] & ~env.requested[:, cells]
        has_room = env.open_tasks < env.capacity
        need = waiting.any(axis=1) & free_shelf.any(axis=1) & has_room.any(axis=1)
        if not need.any():
            return
        envs = np.flatnonzero(need)
        station_order = np.argsort(env.random_keys(Draw.STATION, (S,), sub=rnd, envs=envs), axis=1)
        waiting, free_shelf = waiting[envs], free_shelf[envs]
        for i in range(S):
            st = station_order[:, i]
            ok = (
                (env.open_tasks[envs, st] < env.capacity)
                & waiting.any(axis=1)
                & free_shelf.any(axis=1)
            )
            if not ok.any():
                continue
            sub = rnd * S + i
            shelf_keys = env.random_keys(Draw.SHELF, (cells.size,), sub=sub, envs=envs)
            agent_keys = env.random_keys(Draw.AGENT, (env.n_agents,), sub=sub, envs=envs)
            k = np.argmax(np.where(free_shelf, shelf_keys, _NO_KEY), axis=1)
            a = np.argmax(np.where(waiting, agent_keys, _NO_KEY), axis=1)
            e, st, k, a = envs[ok], st[ok], k[ok], a[ok]
            rows = np.flatnonzero(ok)
            env.requested[e, cells[k]] = True
            env.status[e, a] = TO_SHELF
            env.target[e, a] = cells[k]
            env.station[e, a] = st
            env.open_tasks[e, st] += 1
            start_legs(env, e, a, loaded=False)
            waiting[rows, a] = False
            free_shelf[rows, k] = False


def send_idle_home(env: WarehouseState) -> None:
    """``idle="return"``: waiting AGVs off a charging cell head for a random free one (not
    occupied, not another AGV's target)."""
    need = (env.status == WAITING) & (env.target < 0) & ~env.grid.is_charger[env.pos]
    if not need.any():
        return
    C = env.grid.charger_cells
    jit = kernels.compiled()
    if jit is not None:
        jit.send_idle_home(Draw.RETURN, env.seeds, env.episode, env.t, C, env.grid.is_charger,
                           env.occupancy(), env.pos, env.status, env.target)  # fmt: skip
        return
    for rnd in range(env.n_agents):
        envs = np.flatnonzero(need.any(axis=1))
        if envs.size == 0:
            return
        agents = np.argmax(need[envs], axis=1)
        occupied = env.occupancy()[envs][:, C] >= 0
        taken = (env.target[envs][:, :, None] == C[None, None, :]).any(axis=1)
        free = ~occupied & ~taken
        keys = env.random_keys(Draw.RETURN, (C.size,), sub=rnd, envs=envs)
        pick = np.argmax(np.where(free, keys, _NO_KEY), axis=1)
        has = free.any(axis=1)
        env.target[envs[has], agents[has]] = C[pick[has]]
        need[envs, agents] = False
