"""Episode length and the task cycle of one AGV, step by step (SPEC §2, §7)."""

from __future__ import annotations

import numpy as np
import pytest
from simcheck import (
    PICKING,
    STOP,
    TO_PSE,
    TO_SHELF,
    TO_STORAGE,
    WAITING,
    Grid,
    greedy_scores,
    snap,
)

from agvmarl.sim.core import WarehouseBatch


def test_truncation_at_max_steps() -> None:
    core = WarehouseBatch("small", num_envs=3, max_steps=7)
    core.reset(seed=0)
    for t in range(1, 8):
        r = core.step(np.zeros((3, core.n_agents), dtype=np.int64))
        assert not r.terminated.any()
        assert r.truncated.tolist() == [t == 7] * 3
        np.testing.assert_array_equal(core.t, t)
    with pytest.raises(RuntimeError):
        core.step(np.zeros((3, core.n_agents), dtype=np.int64))
    core.reset()
    np.testing.assert_array_equal(core.t, 0)


def test_default_episode_is_500_steps() -> None:
    core = WarehouseBatch("small")
    assert core.config.max_steps == 500


@pytest.mark.parametrize("pick_steps", [0, 1, 3])
def test_task_cycle_of_a_single_agv(pick_steps: int) -> None:
    core = WarehouseBatch("small", num_envs=1, n_agents=1, pick_steps=pick_steps, max_steps=500)
    core.reset(seed=4)
    grid = Grid(core)
    lay = core.layout
    rng = np.random.default_rng(0)
    s = snap(core)
    assert s.status == [TO_SHELF], "assigned right after reset"
    shelf = s.target[0]
    assert shelf in s.shelves and not s.loaded[0]
    seen = [TO_SHELF]
    picking_steps = 0
    laid_down = None
    for _ in range(400):
        before = snap(core)
        actions, masks = core.choose(greedy_scores(grid, before, rng)[None])
        if before.status[0] == PICKING:
            # Only STOP is valid while picking, in both masks.
            assert masks[0, 0].tolist() == [True, False, False, False, False]
            assert core.state_mask()[0, 0].tolist() == [True, False, False, False, False]
            picking_steps += 1
        core.step(actions)
        after = snap(core)
        if after.status[0] != seen[-1]:
            seen.append(after.status[0])
        if before.status[0] == TO_SHELF and after.status[0] == TO_PSE:
            assert after.pos[0] == shelf and after.loaded[0] and shelf not in after.shelves
            pse = lay.cell(*after.target[0])
            assert pse in lay.pse_cells.tolist()
        if before.status[0] == TO_PSE and after.status[0] != TO_PSE:
            assert grid.ch(after.pos[0]) == "E" and after.pos[0] == before.target[0]
        if before.status[0] != TO_STORAGE and after.status[0] == TO_STORAGE:
            storage = after.target[0]
            assert grid.is_storage(storage) and storage not in after.shelves
        if before.status[0] == TO_STORAGE and after.status[0] != TO_STORAGE:
            laid_down = before.target[0]
            assert after.pos[0] == laid_down and laid_down in after.shelves
            assert not after.loaded[0] and after.status[0] in (WAITING, TO_SHELF)
            break
    assert laid_down is not None, f"cycle did not finish: {seen}"
    expected = [TO_SHELF, TO_PSE] + ([PICKING] if pick_steps else []) + [TO_STORAGE]
    assert seen[: len(expected)] == expected
    assert picking_steps == pick_steps
    m = core.episode_metrics()
    assert m["deliveries"][0] == 1
    assert m["collisions"][0] == 0
    assert m["avg_path_length"][0] > 0 and m["path_optimality"][0] >= 1.0


def test_idle_return_sends_waiting_agvs_to_chargers() -> None:
    # One shelf task at a time: the others wait; with idle="return" they head for a C.
    core = WarehouseBatch("small", num_envs=1, idle="return", station_capacity=1, max_steps=80)
    core.reset(seed=2)
    grid = Grid(core)
    rng = np.random.default_rng(0)
    for _ in range(80):
        s = snap(core)
        for i in range(core.n_agents):
            if s.status[i] == WAITING and s.target[i] is not None:
                assert grid.ch(s.target[i]) == "C"
        actions, _ = core.choose(greedy_scores(grid, s, rng)[None])
        if core.step(actions).truncated.all():
            break


def test_stop_everywhere_gives_minus_one_over_n() -> None:
    core = WarehouseBatch("large", num_envs=1)
    core.reset(seed=0)
    s = snap(core)
    r = core.step(np.full((1, core.n_agents), STOP))
    has = np.array([tgt is not None for tgt in s.target])
    np.testing.assert_allclose(r.rewards[0][has], -1 / core.n_agents)
    np.testing.assert_allclose(r.rewards[0][~has], 0.0)
