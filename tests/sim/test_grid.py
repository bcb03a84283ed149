"""The static grid: the one breadth-first search and the distances built on it."""

from __future__ import annotations

from collections import deque

import numpy as np
from conftest import layouts
from hypothesis import HealthCheck, given, settings

from agvmarl.sim.grid import Grid, breadth_first, neighbour_table
from agvmarl.sim.layout import Layout


def _reference(layout: Layout, through: np.ndarray, sources: list[int]) -> dict[int, int]:
    """Plain queue BFS over (row, col): {cell: steps} of the cells reached."""
    rows, cols = layout.rows, layout.cols
    dist = {s: 0 for s in sources}
    queue = deque(sources)
    while queue:
        cell = queue.popleft()
        r, c = divmod(cell, cols)
        for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
            rr, cc = r + dr, c + dc
            nxt = rr * cols + cc
            if 0 <= rr < rows and 0 <= cc < cols and through[nxt] and nxt not in dist:
                dist[nxt] = dist[cell] + 1
                queue.append(nxt)
    return dist


def _as_dict(dist: np.ndarray, unreachable: int) -> dict[int, int]:
    return {int(c): int(d) for c, d in enumerate(dist) if d != unreachable}


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layout=layouts())
def test_breadth_first_matches_a_queue_search(layout: Layout) -> None:
    nbr = neighbour_table(layout.rows, layout.cols)
    HW = layout.n_cells
    assert (
        nbr.shape == (HW + 1, 5)
        and (nbr[HW] == HW).all()
        and (nbr[:, 4] == np.arange(HW + 1)).all()
    )
    free = layout.passable_unloaded & ~layout.is_storage
    for through, sources in (
        (layout.passable_unloaded, layout.charger_cells.tolist()),  # several sources
        (free, layout.pse_cells[:1].tolist()),
        (free, layout.storage_cells[:1].tolist()),  # a source that ``through`` excludes
    ):
        dist = breadth_first(nbr, np.append(through, False), sources, 10 * HW)
        assert dist.shape == (HW + 1,) and dist[HW] == 10 * HW
        assert _as_dict(dist[:HW], 10 * HW) == _reference(layout, through, sources)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layout=layouts())
def test_loaded_distances_use_storage_only_at_the_ends(layout: Layout) -> None:
    grid = Grid(layout, view_size=9)
    free = layout.passable_unloaded & ~layout.is_storage
    for target in (int(layout.pse_cells[0]), int(layout.storage_cells[-1])):
        unloaded = grid.shortest_distances(target, loaded=False)
        expected = _reference(layout, layout.passable_unloaded, [target])
        assert _as_dict(unloaded, grid.unreachable) == expected
        loaded = grid.shortest_distances(target, loaded=True)
        inner = _reference(layout, free, [target])  # paths inside the non-storage cells
        for cell in range(layout.n_cells):
            if cell in inner:
                assert loaded[cell] == inner[cell]
            elif layout.is_storage[cell]:  # a path's first cell: one step to its best neighbour
                steps = [
                    inner[n]
                    for n in grid.neighbours[cell, :4]
                    if n < layout.n_cells and int(n) in inner
                ]
                assert loaded[cell] == (min(steps) + 1 if steps else grid.unreachable)
            else:
                assert loaded[cell] == grid.unreachable
