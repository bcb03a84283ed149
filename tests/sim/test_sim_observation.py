"""Observations of hand-built situations against hand-written arrays (SPEC §5).

The warehouse (5 x 7, rows + cols - 2 = 10)::

    o...s..      AGV A stands on the upper C (2, 3), fetching the shelf at (0, 4);
    .#.....      AGV B waits on the lower C (3, 3) (station_capacity=1: one task at a time).
    ...C...
    s..C.E.
    #####P#

Channel 0 below: ``.`` = 1 (A could stand there), ``#`` = 0. Channel 1: Manhattan distance
to (0, 4) times 10, ``X`` = off the grid (1.0).
"""

from __future__ import annotations

import numpy as np
import pytest
from simcheck import STOP, TO_PSE, TO_SHELF, WAITING, Grid, greedy_scores, snap

from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.layout import parse_layout

TEXT = "o...s..\n.#.....\n...C...\ns..C.E.\n#####P#\n"
N, E, S, W = range(4)

CHANNEL0 = {
    N: """
        #########
        #########
        #.......#
        #.#.....#
        #.......#
        #...#...#
        #########
        #########
        #########""",
    E: """
        #########
        ##....###
        ##....###
        ##....###
        ##...####
        ##....###
        ##.#..###
        ##....###
        #########""",
    S: """
        #########
        #########
        #########
        #...#...#
        #.......#
        #.....#.#
        #.......#
        #########
        #########""",
    W: """
        #########
        ###....##
        ###..#.##
        ###....##
        ####...##
        ###....##
        ###....##
        ###....##
        #########""",
}

CHANNEL1 = {
    N: """
        X X X X X X X X X
        X X X X X X X X X
        X 4 3 2 1 0 1 2 X
        X 5 4 3 2 1 2 3 X
        X 6 5 4 3 2 3 4 X
        X 7 6 5 4 3 4 5 X
        X 8 7 6 5 4 5 6 X
        X X X X X X X X X
        X X X X X X X X X""",
    E: """
        X X X X X X X X X
        X X 2 3 4 5 6 X X
        X X 1 2 3 4 5 X X
        X X 0 1 2 3 4 X X
        X X 1 2 3 4 5 X X
        X X 2 3 4 5 6 X X
        X X 3 4 5 6 7 X X
        X X 4 5 6 7 8 X X
        X X X X X X X X X""",
    S: """
        X X X X X X X X X
        X X X X X X X X X
        X 6 5 4 5 6 7 8 X
        X 5 4 3 4 5 6 7 X
        X 4 3 2 3 4 5 6 X
        X 3 2 1 2 3 4 5 X
        X 2 1 0 1 2 3 4 X
        X X X X X X X X X
        X X X X X X X X X""",
    W: """
        X X X X X X X X X
        X X 8 7 6 5 4 X X
        X X 7 6 5 4 3 X X
        X X 6 5 4 3 2 X X
        X X 5 4 3 2 1 X X
        X X 4 3 2 1 0 X X
        X X 5 4 3 2 1 X X
        X X 6 5 4 3 2 X X
        X X X X X X X X X""",
}


def _channel0(art: str) -> np.ndarray:
    rows = [line.strip() for line in art.strip().splitlines()]
    return np.array([[1.0 if ch == "." else 0.0 for ch in row] for row in rows], np.float32)


def _channel1(art: str) -> np.ndarray:
    rows = [line.split() for line in art.strip().splitlines()]
    return np.array([[1.0 if v == "X" else int(v) / 10 for v in row] for row in rows], np.float32)


def _view_index(pos: tuple[int, int], heading: int, cell: tuple[int, int]) -> tuple[int, int]:
    """Where world ``cell`` appears in the 9 x 9 view of an AGV (row 0 = straight ahead)."""
    forward = ((-1, 0), (0, 1), (1, 0), (0, -1))[heading]
    right = ((0, 1), (1, 0), (0, -1), (-1, 0))[heading]
    dr, dc = cell[0] - pos[0], cell[1] - pos[1]
    return 4 - (dr * forward[0] + dc * forward[1]), 4 + (dr * right[0] + dc * right[1])


def _find(heading: int) -> tuple[WarehouseBatch, int, int]:
    """A reset where A is on (2, 3) fetching (0, 4) with ``heading``, and B waits."""
    core = WarehouseBatch(parse_layout(TEXT, "obs"), num_envs=1, station_capacity=1)
    for seed in range(2000):
        core.reset(seed=seed)
        s = snap(core)
        a = s.pos.index((2, 3))
        b = 1 - a
        if s.target[a] == (0, 4) and s.heading[a] == heading and s.status[b] == WAITING:
            return core, a, b
    raise AssertionError("no reset with the wanted situation")


def test_hand_written_tables_agree_with_the_view_formula() -> None:
    """The tables and _view_index describe the same rotation (a check on the tables)."""
    for h in range(4):
        i, j = _view_index((2, 3), h, (0, 4))
        assert _channel1(CHANNEL1[h])[i, j] == 0.0  # the target
        i, j = _view_index((2, 3), h, (3, 3))
        assert _channel0(CHANNEL0[h])[i, j] == 0.0  # B's cell


@pytest.mark.parametrize("heading", [N, E, S, W], ids="NESW")
def test_observation_matches_hand_written_arrays(heading: int) -> None:
    core, a, b = _find(heading)
    obs = core.observations()
    assert obs.shape == (1, 2, 2, 9, 9) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[0, a, 0], _channel0(CHANNEL0[heading]))
    np.testing.assert_allclose(obs[0, a, 1], _channel1(CHANNEL1[heading]), atol=1e-6)
    # B has no target: channel 1 all zero. B sees A's cell as blocked and its own as free.
    assert not obs[0, b, 1].any()
    s = snap(core)
    assert obs[0, b, 0][_view_index(s.pos[b], s.heading[b], (2, 3))] == 0.0
    assert obs[0, b, 0, 4, 4] == 1.0


def test_loaded_agv_sees_resting_shelves_as_blocked() -> None:
    core, a, b = _find(N)
    grid = Grid(core)
    rng = np.random.default_rng(0)
    for _ in range(10):
        s = snap(core)
        scores = greedy_scores(grid, s, rng)
        scores[b] = 0.0
        scores[b, STOP] = 1.0  # B stays where it is
        core.step(core.choose(scores[None])[0])
        if snap(core).status[a] == TO_PSE:
            break
    s = snap(core)
    assert s.status[a] == TO_PSE and s.loaded[a] and s.pos[a] == (0, 4)
    assert s.status[b] in (WAITING, TO_SHELF)  # B got the other shelf, or is still waiting
    assert (3, 0) in s.shelves
    obs = core.observations()[0]
    va = obs[a]
    at = _view_index(s.pos[a], s.heading[a], (3, 0))
    assert va[0][at] == 0.0, "a resting shelf blocks a loaded AGV"
    assert va[0][_view_index(s.pos[a], s.heading[a], (0, 0))] == 1.0  # empty storage: free
    assert va[0][_view_index(s.pos[a], s.heading[a], (1, 3))] == 1.0  # aisle
    assert va[0, 4, 4] == 1.0
    # Channel 1 now measures toward the PSE (3, 5).
    for cell in [(0, 4), (3, 5), (2, 2), (1, 3)]:
        expected = (abs(cell[0] - 3) + abs(cell[1] - 5)) / 10
        assert va[1][_view_index(s.pos[a], s.heading[a], cell)] == pytest.approx(expected)
    # The unloaded B can drive under that shelf.
    assert obs[b][0][_view_index(s.pos[b], s.heading[b], (3, 0))] == 1.0


def test_state_counts_visits_and_normalises() -> None:
    core, a, b = _find(E)
    visits = np.zeros((20, 20))
    for p in snap(core).pos:
        visits[p] += 1
    np.testing.assert_allclose(core.state()[0, 0], visits / 2)  # 2 AGVs, t = 0
    rng = np.random.default_rng(1)
    for t in range(1, 8):
        core.step(rng.integers(0, 5, size=(1, 2)))
        for p in snap(core).pos:
            visits[p] += 1
        state = core.state()
        assert state.shape == (1, 1, 20, 20) and state.dtype == np.float32
        np.testing.assert_allclose(state[0, 0], visits / (2 * (t + 1)), rtol=1e-6)
