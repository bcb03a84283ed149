"""Layouts of any size work with the default options (issue 15): the global state's grid
follows the layout where it exceeds the paper's 20x20, and the warehouse, its PettingZoo
and Gymnasium envs, the planners and the command line run on such layouts."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test

from agvmarl.cli import main
from agvmarl.errors import ConfigError, LayoutError
from agvmarl.gym_env import WarehouseGymEnv
from agvmarl.pettingzoo_env import env as aec_env
from agvmarl.pettingzoo_env import parallel_env
from agvmarl.planners import PLANNERS, make_planner
from agvmarl.sim.config import (
    PAPER_STATE_SIDE,
    WarehouseConfig,
    as_warehouse_config,
    warehouse_config_from_overrides,
)
from agvmarl.sim.core import WarehouseBatch, memory_estimate
from agvmarl.sim.episodes import RandomPolicy, evaluate
from agvmarl.sim.layout import Layout, generate_layout, load_layout
from agvmarl.sim.observe import STATES

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
# 14 x 22, 10 AGVs, four picking stations on the left and right walls.
SIDE = str(FIXTURES / "side_stations_14x22.txt")


def generated_30() -> Layout:
    """30 x 31 cells, 20 AGVs, 5 stations."""
    return generate_layout(block_rows=9, block_cols=10, stations=5, chargers=20, seed=0)


def generated_100() -> Layout:
    """100 x 100 cells, 500 charging cells (five rows), 25 stations."""
    return generate_layout(block_rows=31, block_cols=33, stations=25, chargers=500, seed=0)


LAYOUTS = {"side_14x22": lambda: load_layout(SIDE), "generated_30x31": generated_30}


@pytest.fixture(params=list(LAYOUTS))
def layout(request: pytest.FixtureRequest) -> Layout:
    return LAYOUTS[request.param]()


def play(env: WarehouseBatch, steps: int, seed: int = 0) -> None:
    policy = RandomPolicy(seed)
    for _ in range(steps):
        actions, order = policy.act(env)
        env.step(actions, order)


def expected_grid(layout: Layout) -> tuple[int, int]:
    """SPEC §5: the paper's 20 x 20 where the layout fits, else the layout's own size."""
    assert max(layout.rows, layout.cols) > PAPER_STATE_SIDE
    return layout.rows, layout.cols


# ---------------------------------------------------------------------- the state grid
def test_layout_sizes() -> None:
    side, g30 = load_layout(SIDE), generated_30()
    assert (side.rows, side.cols, side.n_chargers, side.n_stations) == (14, 22, 10, 4)
    assert (g30.rows, g30.cols, g30.n_chargers, g30.n_stations) == (30, 31, 20, 5)


@pytest.mark.parametrize("state", list(STATES))
def test_default_state_grid_follows_the_layout(layout: Layout, state: str) -> None:
    env = WarehouseBatch(layout, num_envs=2, state=state)
    rows, cols = expected_grid(layout)
    assert env.state_shape == (STATES[state].channels, rows, cols)
    env.reset(seed=[3, 4])
    play(env, 6)
    s = env.state()
    assert s.shape == (2, *env.state_shape) and s.dtype == np.float32
    H, W = layout.rows, layout.cols
    # The layout at the top-left corner, zeros around it.
    assert not s[:, :, H:, :].any() and not s[:, :, :, W:].any()
    # Every AGV is on one cell at each of the t + 1 visits counted: the visit plane sums to 1.
    np.testing.assert_allclose(s[:, 0].sum(axis=(1, 2)), 1.0, rtol=1e-5)
    visits = env.episode_metrics()["visits"]
    share = visits / visits.sum(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(s[:, 0, :H, :W], share, rtol=1e-5)


@pytest.mark.parametrize(
    "source",
    ["small", "large", "generated"],
)
def test_layouts_within_20x20_keep_the_paper_state(source: str) -> None:
    lay = generate_layout(block_rows=5, block_cols=6, seed=1) if source == "generated" else source
    default, explicit = WarehouseBatch(lay, num_envs=2), WarehouseBatch(lay, 2, state_size=20)
    assert WarehouseConfig().state_size is None
    assert default.state_shape == explicit.state_shape == (1, 20, 20)
    for env in (default, explicit):
        env.reset(seed=[5, 6])
        play(env, 8)
    np.testing.assert_array_equal(default.state(), explicit.state())


def test_explicit_state_size(layout: Layout) -> None:
    side = max(layout.rows, layout.cols)
    too_small = side - 1
    with pytest.raises(LayoutError, match=f"state_size={too_small}") as info:
        WarehouseBatch(layout, state_size=too_small)
    message = str(info.value)
    assert message.startswith(layout.name) and "\n" not in message
    assert f"{layout.rows}x{layout.cols}" in message and f">= {side}" in message
    # A larger square grid holds the same values at the top-left corner.
    bigger, default = WarehouseBatch(layout, state_size=side + 5), WarehouseBatch(layout)
    assert bigger.state_shape == (1, side + 5, side + 5)
    for env in (bigger, default):
        env.reset(seed=9)
        play(env, 4)
    rows, cols = default.state_shape[1:]
    np.testing.assert_array_equal(bigger.state()[:, :, :rows, :cols], default.state())
    assert not bigger.state()[:, :, rows:].any()


def test_state_size_option_values() -> None:
    assert warehouse_config_from_overrides(["state_size=null"]).state_size is None
    assert warehouse_config_from_overrides(["env.state_size=30"]).state_size == 30
    for bad in (0, -3, True, 2.5, "20"):
        with pytest.raises(ConfigError, match="state_size"):
            as_warehouse_config(state_size=bad)


def test_memory_estimate_counts_the_state_grid() -> None:
    lay = load_layout(SIDE)
    B, C = 3, STATES["rich"].channels
    default = memory_estimate(lay, B, as_warehouse_config(state="rich"))
    square = memory_estimate(lay, B, as_warehouse_config(state="rich", state_size=40))
    # One float32 state() output per environment: C x 14 x 22 floats, or C x 40 x 40.
    assert square["environments"] - default["environments"] == B * 4 * C * (40 * 40 - 14 * 22)
    with pytest.raises(LayoutError, match="state_size=21"):
        memory_estimate(lay, B, as_warehouse_config(state_size=21))


def test_saved_state_of_earlier_versions_loads() -> None:
    """Checkpoints of earlier versions record ``state_size: 20``, the default then: the same
    warehouse as the default ``None`` now on layouts of at most 20 x 20 (resumable), another
    one where the grids differ."""
    env = WarehouseBatch("small", num_envs=2)
    env.reset(seed=[1, 2])
    play(env, 5)
    saved = env.state_dict()
    assert saved["config"]["state_size"] is None
    old = {**saved, "config": {**saved["config"], "state_size": 20}}
    again = WarehouseBatch("small", num_envs=2)
    again.load_state_dict(old)
    np.testing.assert_array_equal(again.state(), env.state())
    with pytest.raises(ValueError, match="config"):
        again.load_state_dict({**saved, "config": {**saved["config"], "state_size": 21}})
    with pytest.raises(ValueError, match="config"):
        again.load_state_dict({**saved, "config": {**saved["config"], "max_steps": 7}})
    side = WarehouseBatch(SIDE)
    side_saved = side.state_dict()
    side.load_state_dict(side_saved)
    with pytest.raises(ValueError, match="config"):  # 20 does not hold a 14 x 22 layout
        side.load_state_dict({**side_saved, "config": {**side_saved["config"], "state_size": 20}})


# ---------------------------------------------------------------------- the APIs on them
def test_pettingzoo_envs(layout: Layout) -> None:
    par = parallel_env(layout, seed=0, max_steps=15)
    assert par.state_space.shape == (1, *expected_grid(layout))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # PettingZoo's generic hints (tests/sim/test_pettingzoo)
        parallel_api_test(par, num_cycles=20)
        api_test(aec_env(layout, seed=0, max_steps=8), num_cycles=10)
    par.reset(seed=1)
    assert par.state().shape == par.state_space.shape
    assert par.state() in par.state_space


def test_gymnasium_env(layout: Layout) -> None:
    env = WarehouseGymEnv(layout, max_steps=5)
    obs, _ = env.reset(seed=2)
    assert len(obs) == env.n_agents == layout.n_chargers
    rng = np.random.default_rng(0)
    truncated = False
    for _ in range(5):
        masks = env.action_masks()
        actions = [int(rng.choice(np.flatnonzero(m))) for m in masks]
        obs, rewards, _, truncated, _ = env.step(actions)
        assert len(rewards) == env.n_agents
    assert truncated
    assert env.state().shape == (1, *expected_grid(layout))


@pytest.mark.parametrize("planner", list(PLANNERS))
def test_planners(layout: Layout, planner: str) -> None:
    result = evaluate(make_planner(planner), layout, episodes=2, seed=4, config={"max_steps": 60})
    assert len(result.episodes) == 2
    assert all(ep["collisions"] == 0 for ep in result.episodes)
    # Every planner delivers within 60 steps on both layouts.
    assert all(ep["deliveries"] > 0 for ep in result.episodes), result.episodes
    assert result.visits is not None and result.visits.shape == (layout.rows, layout.cols)


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "--episodes", "2", "--seed", "1", "--set", "max_steps=30"],
        ["baseline", "--planner", "pibt", "--episodes", "2", "--set", "max_steps=30"],
        ["bound"],
    ],
    ids=["simulate", "baseline", "bound"],
)
def test_command_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*argv, "--layout", SIDE, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    if argv[0] == "bound":
        assert out["n_agents"] == 10 and out["n_stations"] == 4 and out["deliveries"] > 0
    else:
        assert len(out["episodes"]) == 2


# ---------------------------------------------------------------------- 100 x 100
def test_100x100_with_200_agvs() -> None:
    lay = generated_100()
    assert (lay.rows, lay.cols, lay.n_chargers) == (100, 100, 500)
    env = WarehouseBatch(lay, n_agents=200, max_steps=20)
    assert env.state_shape == (1, 100, 100)
    planner = make_planner("pibt")
    planner.reset(env)
    for _ in range(3):
        actions, order = planner.act(env)
        env.step(actions, order)
    assert env.episode_metrics()["collisions"].sum() == 0
    np.testing.assert_allclose(env.state()[:, 0].sum(), 1.0, rtol=1e-5)
    # Visits only where the AGVs are or have been: the 200 cells they stand on among them.
    visited = env.state()[0, 0].reshape(-1) > 0
    assert visited[env.pos[0]].all() and visited.sum() <= 200 * 4


@pytest.mark.slow
def test_100x100_with_500_agvs() -> None:
    lay = generated_100()
    par = parallel_env(lay, seed=0, max_steps=10)
    assert len(par.possible_agents) == 500 and par.state_space.shape == (1, 100, 100)
    par.reset(seed=0)
    for planner in PLANNERS:
        result = evaluate(make_planner(planner), lay, episodes=1, config={"max_steps": 5})
        assert result.episodes[0]["collisions"] == 0
