"""The ``neighbours``, ``priority`` and ``loads`` observations: their extra channels against
literal per-AGV references."""

from __future__ import annotations

import numpy as np

from agvmarl.planners import make_planner
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.tasks import PICKING, TO_PSE, TO_SHELF, TO_STORAGE

# Grid offset (d_row, d_col) -> view (row, col) offset for an AGV heading N, E, S, W: the
# heading is the view's row 0 (up), so what lies ahead is at row -1.
_FRAME = {
    0: lambda dr, dc: (dr, dc),
    1: lambda dr, dc: (-dc, dr),
    2: lambda dr, dc: (-dr, -dc),
    3: lambda dr, dc: (dc, -dr),
}
_DIRS = ((-1, 0), (0, 1), (1, 0), (0, -1))  # N E S W


def _intended(batch: WarehouseBatch, b: int, n: int) -> int:
    """The cell AGV n of env b goes to next along its shortest path, by breadth-first steps."""
    g = batch.grid
    pos, target = int(batch.pos[b, n]), int(batch.target[b, n])
    loaded = bool(batch.loaded[b, n])
    if target < 0 or pos == target or batch.status[b, n] == PICKING:
        return pos
    steps = g.shortest_distances(target, loaded)
    r, c = divmod(pos, g.cols)
    best: tuple[int, int, int] | None = None
    for d, (dr, dc) in enumerate(_DIRS):
        rr, cc = r + dr, c + dc
        if not (0 <= rr < g.rows and 0 <= cc < g.cols):
            continue
        cell = rr * g.cols + cc
        if not g.passable[cell] or (loaded and g.is_storage[cell] and cell != target):
            continue
        key = (int(steps[cell]), int(d != batch.heading[b, n]), d)
        if best is None or key < best:
            best = key
    if best is None:
        return pos
    dr, dc = _DIRS[best[2]]
    return (r + dr) * g.cols + (c + dc)


def _reference(batch: WarehouseBatch) -> np.ndarray:
    """``(B, N, 2, v, v)``: channels 2 and 3 built one AGV pair at a time."""
    B, N = batch.pos.shape
    v = batch.obs_shape[-1]
    ref = np.zeros((B, N, 2, v, v), dtype=np.float32)
    for b in range(B):
        intents = [_intended(batch, b, j) for j in range(N)]
        for i in range(N):
            for j in range(N):
                if j != i:
                    _mark(batch, ref[b, i, 0], b, i, intents[j])
                    _mark(batch, ref[b, i, 1], b, i, int(batch.pos[b, j]))
    return ref


def _mark(batch: WarehouseBatch, plane: np.ndarray, b: int, i: int, cell: int) -> None:
    """Set ``cell`` in AGV i's ``(v, v)`` view ``plane`` (its heading is row 0) if in view."""
    p = plane.shape[-1] // 2
    cols = batch.grid.cols
    ri, ci = divmod(int(batch.pos[b, i]), cols)
    rj, cj = divmod(cell, cols)
    vr, vc = _FRAME[int(batch.heading[b, i])](rj - ri, cj - ci)
    if abs(vr) <= p and abs(vc) <= p:
        plane[p + vr, p + vc] = 1.0


def test_neighbour_channels_match_the_literal_reference() -> None:
    batch = WarehouseBatch("large", num_envs=3, observation="neighbours", pick_steps=3)
    batch.reset(seed=5)
    rng = np.random.default_rng(0)
    p = batch.obs_shape[-1] // 2
    seen_others = seen_moves = 0
    for _ in range(120):
        obs = batch.observations()
        assert obs.shape[2] == 4
        np.testing.assert_array_equal(obs[:, :, 2:], _reference(batch))
        # Where another AGV stands, channel 0 says nobody else could stand there.
        assert (obs[:, :, 0][obs[:, :, 3] == 1.0] == 0.0).all()
        assert (obs[:, :, 3, p, p] == 0.0).all()  # the observer itself is not marked
        seen_others += int(obs[:, :, 3].sum())
        seen_moves += int((obs[:, :, 2] != obs[:, :, 3]).sum())
        actions, _ = batch.choose(rng.random((3, batch.n_agents, 5)), return_masks=False)
        batch.step(actions)
    assert seen_others > 100 and seen_moves > 100  # the channels were exercised


def test_neighbours_keeps_the_relative_channels() -> None:
    a = WarehouseBatch("small", num_envs=2, observation="neighbours")
    r = WarehouseBatch("small", num_envs=2, observation="relative")
    a.reset(seed=1)
    r.reset(seed=1)
    np.testing.assert_array_equal(a.observations()[:, :, :2], r.observations())


def _priority_reference(batch: WarehouseBatch) -> np.ndarray:
    """``(B, N, 2, v, v)``: the ``priority`` observation's channels 2 (AGVs that go first:
    older leg, or the same leg start and earlier in the drawn order) and 3 (the others)."""
    B, N = batch.pos.shape
    v = batch.obs_shape[-1]
    rank = batch.drawn_rank
    on_leg = np.isin(batch.status, (TO_SHELF, TO_PSE, TO_STORAGE))
    start = np.where(on_leg, batch.metrics.leg_start, batch.t[:, None] + 1)  # the rest last
    ref = np.zeros((B, N, 2, v, v), dtype=np.float32)
    for b in range(B):
        for i in range(N):
            for j in range(N):
                if j != i:
                    first = (start[b, j], rank[b, j]) < (start[b, i], rank[b, i])
                    _mark(batch, ref[b, i, 0 if first else 1], b, i, int(batch.pos[b, j]))
    return ref


def test_priority_channels_match_the_literal_reference() -> None:
    batch = WarehouseBatch(
        "large", num_envs=3, observation="priority", agent_order="leaders-oldest"
    )
    batch.reset(seed=7)
    rng = np.random.default_rng(1)
    seen = [0, 0]
    for _ in range(120):
        obs = batch.observations()
        assert obs.shape[2] == 4
        np.testing.assert_array_equal(obs[:, :, 2:], _priority_reference(batch))
        # Every other AGV in view is in exactly one of the two channels.
        assert not (obs[:, :, 2] * obs[:, :, 3]).any()
        seen[0] += int(obs[:, :, 2].sum())
        seen[1] += int(obs[:, :, 3].sum())
        actions, _ = batch.choose(rng.random((3, batch.n_agents, 5)), return_masks=False)
        batch.step(actions)
    assert min(seen) > 100  # both channels were exercised


def test_load_channels_match_the_literal_reference() -> None:
    batch = WarehouseBatch("small", num_envs=3, observation="loads", pick_steps=3)
    batch.reset(seed=2)
    planner = make_planner("pibt")  # it delivers, so AGVs pick and carry shelves in view
    planner.reset(batch)
    B, N = batch.pos.shape
    v = batch.obs_shape[-1]
    seen = [0, 0]
    for _ in range(150):
        obs = batch.observations()
        ref = np.zeros((B, N, 2, v, v), dtype=np.float32)
        for b in range(B):
            for i in range(N):
                for j in range(N):
                    if j == i:
                        continue
                    cell = int(batch.pos[b, j])
                    if batch.loaded[b, j]:
                        _mark(batch, ref[b, i, 0], b, i, cell)
                    if batch.status[b, j] == PICKING:
                        _mark(batch, ref[b, i, 1], b, i, cell)
        np.testing.assert_array_equal(obs[:, :, 2:], ref)
        seen[0] += int(obs[:, :, 2].sum())
        seen[1] += int(obs[:, :, 3].sum())
        batch.step(*planner.act(batch))
    assert seen[0] > 100 and seen[1] > 20  # both channels were exercised
