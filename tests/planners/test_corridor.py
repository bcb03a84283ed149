"""Two AGVs in a one-lane corridor that they must share in both directions."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from agvmarl.planners import make_planner
from agvmarl.planners.bound import throughput_bound
from agvmarl.sim.layout import parse_layout

from .checking import CheckedRun, checked_run

# The station is at the west end, the storage at the east end: every AGV drives the
# corridor (row 2) east unloaded and west loaded, so the two meet head-on again and again.
# The only places to pass are the bay at the top, the charging pockets and the storage
# cells at the east end.
CORRIDOR = parse_layout(
    "#####.##sos\nPE.........\n#C#####Csss\n",
    name="corridor",
)
SEEDS = 10


@functools.cache
def run(planner: str, **options: object) -> CheckedRun:
    return checked_run(make_planner(planner, **options), CORRIDOR, num_envs=SEEDS, seed=0)


@pytest.mark.parametrize("planner", ["whca", "pibt"])
def test_cooperative_planners_pass_each_other(planner: str) -> None:
    result = run(planner)
    assert result.violations == dict.fromkeys(result.violations, 0)
    assert result.overridden == 0
    assert (result.second_half > 0).all()
    # Both AGVs keep cycling: well over one delivery per AGV and 25 steps.
    assert result.deliveries.min() >= 30
    assert result.deliveries.mean() <= throughput_bound(CORRIDOR).deliveries


def test_pure_greedy_descent_deadlocks_head_on() -> None:
    # Without giving way, the first head-on meeting ends the episode's deliveries.
    result = run("greedy", patience=None, recover=False)
    assert result.violations == dict.fromkeys(result.violations, 0)
    assert (result.second_half == 0).all()
    assert result.deliveries.max() <= 2


def test_pure_greedy_descent_recovers_from_the_deadlock_as_a_gridlock() -> None:
    # The head-on meeting freezes both AGVs: a gridlock, which PIBT resolves for a while.
    result = run("greedy", patience=None)
    assert result.violations == dict.fromkeys(result.violations, 0)
    assert result.overridden == 0
    assert (result.second_half > 0).all()


def test_greedy_that_gives_way_gets_through_but_slower() -> None:
    result = run("greedy")  # default patience: give way after one blocked step
    assert (result.second_half > 0).all()
    cooperative = min(run("whca").deliveries.mean(), run("pibt").deliveries.mean())
    assert result.deliveries.mean() < cooperative
    assert np.isfinite(result.deliveries).all()
