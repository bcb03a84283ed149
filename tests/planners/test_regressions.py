"""Small generated warehouses on which earlier versions of the planners stalled for good.

Found by a random sweep over ``generate_layout`` parameters; each case names the failure.
"""

from __future__ import annotations

import pytest

from agvmarl.planners import make_planner
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.layout import generate_layout

from .checking import checked_run

CASES = {
    # PIBT: the top AGV's goal is a storage cell held by a loaded AGV whose only way out is
    # the top AGV's own cell; plain PIBT keeps the order and nobody moves again.
    "dead-end-goal": (
        dict(
            block_rows=2,
            block_cols=2,
            block_height=3,
            block_width=2,
            stations=1,
            chargers=6,
            seed=4,
        ),
        {},
    ),
    # WHCA*: four loaded AGVs plan a rotation (each into the next one's cell), which the
    # sequential commit cannot execute, and they plan the same rotation every step.
    "rotation": (
        dict(
            block_rows=2,
            block_cols=3,
            block_height=1,
            block_width=2,
            stations=2,
            chargers=8,
            seed=0,
        ),
        {},
    ),
    # WHCA*: idle AGVs were planned first once the clock passed the number of cells and
    # reserved their cells for the whole window, in the way of the working AGV.
    "idle-first": (
        dict(
            block_rows=4,
            block_cols=2,
            block_height=2,
            block_width=1,
            stations=1,
            chargers=4,
            seed=11,
        ),
        {"station_capacity": 1},
    ),
    # WHCA*: two AGVs whose legs started in the same step took turns at the higher
    # priority (a tie-break that rotated every step) and pushed each other back for ever.
    "alternating-priority": (
        dict(
            block_rows=2,
            block_cols=1,
            block_height=3,
            block_width=2,
            stations=2,
            chargers=2,
            seed=7,
        ),
        {},
    ),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("planner", ["greedy", "whca", "pibt"])
def test_no_lasting_stall(planner: str, case: str) -> None:
    layout_args, options = CASES[case]
    layout = generate_layout(**layout_args)
    config = WarehouseConfig(max_steps=300, **options)
    result = checked_run(make_planner(planner), layout, num_envs=4, seed=0, config=config)
    assert result.violations == dict.fromkeys(result.violations, 0)
    assert result.overridden == 0
    assert (result.second_half > 0).all(), result.second_half
