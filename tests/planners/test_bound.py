"""The throughput bound: its parts, cases computable by hand, and no planner above it."""

from __future__ import annotations

import numpy as np
import pytest

from agvmarl.errors import LayoutError
from agvmarl.planners import make_planner
from agvmarl.planners.bound import throughput_bound
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.episodes import evaluate
from agvmarl.sim.layout import parse_layout

# One AGV, one shelf, two storage cells off a one-lane aisle. Every cycle is forced but for
# the storage cell the shelf goes back to (uniform over the two cells); the AGV then fetches
# the same shelf again.
LINE = parse_layout("#s#o#\nC...E\n####P\n", name="line")


def test_line_layout_by_hand() -> None:
    b = throughput_bound(LINE)
    # First delivery: charger -> shelf (2 steps) -> PSE (4 steps); then the PSE serves at
    # most one delivery every pick_steps + 1 = 4 steps.
    assert b.first_cycle_lower == 6.0
    assert b.service_bound == 1 + (500 - 6) // 4
    # Cycle: pick 3, to storage r (4 or 2 steps), lift the shelf there (1 step), to the
    # PSE (4 or 2): 12 or 8 steps, 10 on average -- exactly, here.
    assert b.cycle_lower == pytest.approx(10.0)
    assert b.min_cycle == 8
    assert b.binding == "agents"


def test_line_layout_bound_is_valid_and_tight() -> None:
    b = throughput_bound(LINE)
    # Without other AGVs, following shortest paths is optimal: the bound is within 10 %.
    for planner in ("greedy", "pibt"):
        results = evaluate(make_planner(planner), LINE, episodes=50, seed=0)
        mean = np.mean([e["deliveries"] for e in results.episodes])
        assert mean <= b.deliveries <= 1.1 * mean


def test_parts_are_consistent() -> None:
    for layout in ("small", "large"):
        b = throughput_bound(layout)
        assert b.deliveries == min(b.agent_bound, b.station_bound)
        assert b.station_bound <= min(b.service_bound, b.capacity_bound) + 1e-9
        assert b.agent_bound == pytest.approx(b.n_agents * b.per_agent)
        assert b.min_cycle <= b.cycle_lower
        assert b.exact_distances
        assert b.deliveries > 0


def test_more_time_allows_more_and_longer_picks_allow_less() -> None:
    base = throughput_bound("small")
    assert throughput_bound("small", max_steps=1000).deliveries > base.deliveries
    assert throughput_bound("small", pick_steps=10).deliveries < base.deliveries
    assert throughput_bound("small", max_steps=2).deliveries == 0.0


def test_long_picks_make_the_stations_bind_and_planners_stay_below() -> None:
    config = WarehouseConfig(pick_steps=40)
    b = throughput_bound("small", config)
    assert b.binding == "stations"
    # Three PSEs, each busy >= 41 steps per delivery.
    assert b.service_bound == pytest.approx(3 * (1 + (500 - 7) // 41), abs=3)
    results = evaluate(make_planner("pibt"), "small", episodes=10, seed=0, config=config)
    mean = np.mean([e["deliveries"] for e in results.episodes])
    assert 0.5 * b.deliveries < mean <= b.deliveries


def test_fewer_agvs_and_capacity() -> None:
    one = throughput_bound("small", n_agents=1)
    eight = throughput_bound("small")
    assert one.n_agents == 1 and one.deliveries < eight.deliveries
    tight = throughput_bound("small", station_capacity=1)
    assert tight.capacity_bound < eight.capacity_bound
    with pytest.raises(LayoutError, match="charging"):
        throughput_bound("small", n_agents=99)


def test_accepts_what_the_experiments_layer_passes() -> None:
    # plots call throughput_bound(layout name or path, WarehouseConfig) and read .deliveries
    b = throughput_bound("large", WarehouseConfig())
    assert float(b.deliveries) == b.to_dict()["deliveries"]
