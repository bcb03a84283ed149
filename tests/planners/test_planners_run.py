"""Every planner, 10^4 environment steps per layout: no collision, no lasting deadlock,
nothing overridden by the sequential check, and never above the throughput bound."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from agvmarl.planners import PLANNERS, make_planner
from agvmarl.planners.bound import throughput_bound
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.layout import generate_layout

from .checking import CheckedRun, checked_run

# A generated warehouse where stations take one task at a time, so that most AGVs are idle
# (WAITING without a target), parked on shelves and in the way of the working ones.
GENERATED = generate_layout(block_rows=3, block_cols=3, stations=2, chargers=6, seed=3)
SETUPS = {
    # name: (layout, warehouse config, environments); environments x max_steps = 10^4
    "small": ("small", WarehouseConfig(), 20),
    "large": ("large", WarehouseConfig(), 20),
    "generated": (GENERATED, WarehouseConfig(station_capacity=1, pick_steps=2, max_steps=250), 40),
}


@functools.cache
def run(planner: str, setup: str) -> CheckedRun:
    layout, config, envs = SETUPS[setup]
    return checked_run(make_planner(planner), layout, num_envs=envs, seed=0, config=config)


@pytest.mark.parametrize("setup", list(SETUPS))
@pytest.mark.parametrize("planner", PLANNERS)
def test_planner_is_collision_free_and_keeps_delivering(planner: str, setup: str) -> None:
    result = run(planner, setup)
    assert result.env_steps >= 10_000
    assert result.violations == dict.fromkeys(result.violations, 0)
    assert result.overridden == 0  # the planners' moves are valid at their turn
    # No deadlock that lasts the episode: every warehouse still delivers in its second half.
    assert (result.second_half > 0).all(), result.second_half


@pytest.mark.parametrize("setup", ["small", "large"])
@pytest.mark.parametrize("planner", PLANNERS)
def test_planner_mean_stays_below_the_bound(planner: str, setup: str) -> None:
    layout, config, _ = SETUPS[setup]
    bound = throughput_bound(layout, config)
    result = run(planner, setup)
    assert result.deliveries.mean() <= bound.deliveries
    # ...and the planners are not trivially far from it either (a sanity check of both).
    assert result.deliveries.mean() >= 0.3 * bound.deliveries


def test_generated_setup_really_has_idle_agvs_in_the_way() -> None:
    layout, config, _ = SETUPS["generated"]
    bound = throughput_bound(layout, config)
    assert bound.binding == "stations"  # one task per station at a time
    for planner in PLANNERS:
        assert run(planner, "generated").deliveries.mean() <= bound.deliveries


def test_planner_beats_greedy_where_it_matters() -> None:
    # Not a law, but a regression alarm: the cooperative planners should deliver more.
    for setup in ("small", "large"):
        greedy = run("greedy", setup).deliveries.mean()
        for planner in ("whca", "pibt"):
            assert run(planner, setup).deliveries.mean() > greedy
    assert np.isfinite(greedy)
