"""Headless rendering: shapes, and that what is drawn matches the state."""

from __future__ import annotations

import numpy as np
import pytest
from simcheck import snap

from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.render import AGENT_COLOURS, STATUS_COLOURS, render_ansi, render_rgb

S = 32  # cell pixels


def _cell(img: np.ndarray, rc: tuple[int, int]) -> np.ndarray:
    return img[rc[0] * S : (rc[0] + 1) * S, rc[1] * S : (rc[1] + 1) * S].astype(int)


@pytest.fixture(scope="module")
def midway() -> WarehouseBatch:
    core = WarehouseBatch("large", num_envs=2, max_steps=100)
    core.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(40):
        core.step(core.choose(rng.random((2, core.n_agents, 5)))[0])
    return core


@pytest.mark.parametrize("legend", [True, False])
def test_shape_and_dtype(midway: WarehouseBatch, legend: bool) -> None:
    img = render_rgb(midway, 1, cell_px=S, legend=legend)
    H, W = midway.layout.rows * S, midway.layout.cols * S
    assert img.dtype == np.uint8 and img.shape[1:] == (W, 3)
    assert img.shape[0] == H if not legend else img.shape[0] > H
    small = render_rgb(midway, 0, cell_px=10, legend=False)
    assert small.shape == (midway.layout.rows * 10, midway.layout.cols * 10, 3)
    with pytest.raises(ValueError):
        render_rgb(midway, 0, cell_px=4)
    with pytest.raises(IndexError):
        render_rgb(midway, 2)


def test_agvs_drawn_in_status_colour_with_heading(midway: WarehouseBatch) -> None:
    img = render_rgb(midway, 0, cell_px=S, legend=False)
    s = snap(midway, 0)
    checked = 0
    for i, p in enumerate(s.pos):
        if p in s.shelves:
            continue  # an unloaded AGV under a shelf is drawn half hidden
        cell = _cell(img, p)
        fy, fx = ((-1, 0), (0, 1), (1, 0), (0, -1))[s.heading[i]]
        behind = cell[int(S / 2 - fy * 0.22 * S), int(S / 2 - fx * 0.22 * S)]
        ahead = cell[int(S / 2 + fy * 0.05 * S), int(S / 2 + fx * 0.05 * S)]
        np.testing.assert_allclose(behind, STATUS_COLOURS[s.status[i]], atol=2)
        np.testing.assert_allclose(ahead, (255, 255, 255), atol=2)  # the arrowhead
        # The ring is in the AGV's own colour.
        ring = cell[S // 2, int(S / 2 - 0.37 * S)]
        np.testing.assert_allclose(ring, AGENT_COLOURS[i % 20], atol=40)
        # Loaded AGVs carry a shelf: brownish corners; unloaded ones leave the floor visible.
        corner = cell[int(0.1 * S), int(0.9 * S)]
        is_brown = corner[0] > corner[2] + 30 and corner[0] < 200
        assert is_brown == s.loaded[i], f"agv {i}: corner {corner}"
        checked += 1
    assert checked >= 3


def test_targets_marked_in_agent_colour(midway: WarehouseBatch) -> None:
    img = render_rgb(midway, 0, cell_px=S, legend=False)
    s = snap(midway, 0)
    firsts: dict = {}
    for i, tgt in enumerate(s.target):
        if tgt is not None and tgt not in s.pos:
            firsts.setdefault(tgt, i)
    assert firsts
    for tgt, i in firsts.items():
        edge = _cell(img, tgt)[S // 2, 2]  # on the outermost marker
        np.testing.assert_allclose(edge, AGENT_COLOURS[i % 20], atol=3)


def test_shelves_follow_current_positions() -> None:
    core = WarehouseBatch("small", num_envs=1, n_agents=1)
    core.reset(seed=0)
    before = render_rgb(core, legend=False)
    shelf = snap(core).target[0]
    assert shelf in snap(core).shelves
    rng = np.random.default_rng(0)
    from simcheck import Grid, greedy_scores

    grid = Grid(core)
    while snap(core).target[0] == shelf:
        core.step(core.choose(greedy_scores(grid, snap(core), rng)[None])[0])
    after = render_rgb(core, legend=False)
    assert snap(core).pos[0] == shelf  # the AGV lifted it and now stands there, loaded
    assert shelf not in snap(core).shelves
    assert not np.array_equal(_cell(before, shelf), _cell(after, shelf))


def test_kinds_of_cells_have_distinct_looks() -> None:
    core = WarehouseBatch("small", num_envs=1)
    img = render_rgb(core, legend=False, cell_px=S)
    text = core.layout.to_text().splitlines()
    pos = set(snap(core).pos)
    looks = {}
    for r, row in enumerate(text):
        for c, ch in enumerate(row):
            if (r, c) not in pos and ch not in looks:
                looks[ch] = _cell(img, (r, c)).mean(axis=(0, 1))
    assert set(looks) >= {".", "#", "s", "o", "E", "P"}
    values = list(looks.values())
    for a in range(len(values)):
        for b in range(a + 1, len(values)):
            assert np.abs(values[a] - values[b]).max() > 3


def test_ansi(midway: WarehouseBatch) -> None:
    text = render_ansi(midway, 1)
    lines = text.splitlines()
    H, W = midway.layout.rows, midway.layout.cols
    assert lines[0].startswith("t=40/100")
    grid = lines[1 : 1 + H]
    assert all(len(line) == 2 * W for line in grid)
    s = snap(midway, 1)
    for i, p in enumerate(s.pos):
        cell = grid[p[0]][2 * p[1] : 2 * p[1] + 2]
        assert cell[1] == np.base_repr(i, 36).lower()[-1]
        arrows = "\u25b2\u25b6\u25bc\u25c0" if s.loaded[i] else "^>v<"
        assert cell[0] == arrows[s.heading[i]]
    assert len(lines) == 1 + H + midway.n_agents
    assert "##" in text and "[]" in text
