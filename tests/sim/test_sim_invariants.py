"""Episodes under random, adversarial and chosen actions, checked step by step against SPEC.md
by the independent checker of ``simcheck`` (positions, shelves, targets, rewards, task cycle,
sequential mask, deliveries)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import layouts
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from simcheck import (
    DELTA,
    POLICIES,
    STOP,
    Grid,
    greedy_scores,
    move_direction,
    reference_masks,
    run_checked,
    snap,
    step_to,
)

from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.layout import Layout, parse_layout

SLOW = settings(
    max_examples=12,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@SLOW
@given(
    layout=layouts(),
    policy=st.sampled_from(POLICIES),
    seed=st.integers(0, 2**31 - 1),
    pick_steps=st.integers(0, 3),
    order=st.sampled_from(["random", "fixed"]),
    idle=st.sampled_from(["stay", "return"]),
)
def test_invariants_hold_on_any_layout(
    layout: Layout, policy: str, seed: int, pick_steps: int, order: str, idle: str
) -> None:
    core = WarehouseBatch(
        layout, num_envs=2, pick_steps=pick_steps, agent_order=order, idle=idle, max_steps=40
    )
    run_checked(core, policy, 40, seed)


@pytest.mark.parametrize("layout", ["small", "large"])
@pytest.mark.parametrize("policy", POLICIES)
def test_invariants_builtin_layouts(layout: str, policy: str) -> None:
    core = WarehouseBatch(layout, num_envs=2, max_steps=60, pick_steps=2)
    out = run_checked(core, policy, 60, seed=11)
    if policy == "greedy":
        assert out["deliveries"].sum() > 0, "a greedy controller should deliver in 60 steps"
    if policy in ("random", "crowd", "swap"):
        assert out["overridden"].sum() > 0, "adversarial actions should get overridden"


def test_invariants_shortest_distance_and_rich_state() -> None:
    core = WarehouseBatch(
        "small", num_envs=2, observation="shortest", reward="shortest", state="rich", max_steps=50
    )
    run_checked(core, "greedy", 50, seed=5)
    state = core.state()
    assert state.shape == (2, 5, 20, 20)
    H, W = core.layout.rows, core.layout.cols
    for b in range(2):
        s = snap(core, b)
        pos = np.zeros((20, 20))
        for p in s.pos:
            pos[p] = 1
        np.testing.assert_array_equal(state[b, 1], pos)
        loaded = np.zeros((20, 20))
        for p, ld in zip(s.pos, s.loaded, strict=True):
            loaded[p] = float(ld)
        np.testing.assert_array_equal(state[b, 2], loaded)
        targets = np.zeros((20, 20))
        for tgt in s.target:
            if tgt is not None:
                targets[tgt] = 1
        np.testing.assert_array_equal(state[b, 3], targets)
        shelves = np.zeros((20, 20))
        for c in s.shelves:
            shelves[c] = 1
        np.testing.assert_array_equal(state[b, 4], shelves)
        assert not state[b, :, H:, :].any() and not state[b, :, :, W:].any()


# ---------------------------------------------------------------------- sequential mask
def _reference_state_mask(grid: Grid, s) -> np.ndarray:
    """SPEC §4 state mask: STOP; a move onto the grid, passable for this AGV, unoccupied."""
    n = len(s.pos)
    out = np.zeros((n, 5), dtype=bool)
    occupied = set(s.pos)
    for i in range(n):
        out[i, STOP] = True
        if s.status[i] == 3:  # PICKING: only STOP
            continue
        for a in range(1, 5):
            d = step_to(s.pos[i], move_direction(s.heading[i], a))
            out[i, a] = grid.passable(d, s.loaded[i], s.shelves) and d not in occupied
    return out


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    layout=layouts(),
    seed=st.integers(0, 2**31 - 1),
    warmup=st.integers(0, 25),
    explicit_order=st.booleans(),
)
def test_masks_agree_with_brute_force(
    layout: Layout, seed: int, warmup: int, explicit_order: bool
) -> None:
    """choose(), sequential_masks(), state_mask() and step() against the literal SPEC §4."""
    core = WarehouseBatch(layout, num_envs=1, max_steps=100)
    core.reset(seed=seed)
    grid = Grid(core)
    rng = np.random.default_rng(seed)
    for _ in range(warmup):  # reach a crowded, mid-episode state
        s = snap(core)
        core.step(core.choose(greedy_scores(grid, s, rng)[None], epsilon=0.2, rng=rng)[0])
    N = core.n_agents
    for _ in range(6):
        s = snap(core)
        # State mask.
        np.testing.assert_array_equal(core.state_mask()[0], _reference_state_mask(grid, s))
        # choose(): the masks it returns are the literal sequential masks of its actions.
        scores = rng.random((1, N, 5))
        actions, masks = core.choose(scores)
        ref_masks, _ = reference_masks(grid, s, actions[0].tolist())
        np.testing.assert_array_equal(masks[0], np.array(ref_masks))
        for i in range(N):  # and each AGV took its best-scoring valid action
            valid = np.flatnonzero(ref_masks[i])
            assert actions[0, i] == valid[np.argmax(scores[0, i, valid])]
        # sequential_masks() with the first k agents of the order committed (the AEC view).
        adversarial = rng.integers(0, 5, size=N)
        for k in range(N + 1):
            committed = np.full((1, N), -1)
            committed[0, s.order[:k]] = adversarial[s.order[:k]]
            acts = [int(a) if a >= 0 else STOP for a in committed[0]]
            ref_k, _ = reference_masks(grid, s, acts)
            if k < N:
                i = s.order[k]
                np.testing.assert_array_equal(core.sequential_masks(committed)[0, i], ref_k[i])
        # step(): which adversarial actions are overridden, and where everyone ends.
        order = None
        if explicit_order:  # planners may fix the commit order themselves
            order = rng.permutation(N)
            s.order = order.tolist()
        ref_masks, ref_final = reference_masks(grid, s, adversarial.tolist())
        result = core.step(adversarial[None], order=None if order is None else order[None])
        expected = [a != STOP and not ref_masks[i][a] for i, a in enumerate(adversarial)]
        np.testing.assert_array_equal(result.overridden[0], expected)
        assert snap(core).pos == ref_final


def test_fixed_order_is_identity_and_random_order_changes() -> None:
    core = WarehouseBatch("small", num_envs=2, agent_order="fixed")
    core.reset(seed=0)
    orders = set()
    for _ in range(5):
        np.testing.assert_array_equal(core.order, np.tile(np.arange(core.n_agents), (2, 1)))
        core.step(np.zeros((2, core.n_agents), dtype=np.int64))
    core = WarehouseBatch("small", num_envs=1)
    core.reset(seed=0)
    for _ in range(5):
        orders.add(tuple(core.order[0]))
        assert sorted(core.order[0]) == list(range(core.n_agents))
        core.step(np.zeros((1, core.n_agents), dtype=np.int64))
    assert len(orders) > 1, "agent_order='random' should draw a fresh permutation each step"


def _toward(s, i: int, cell: tuple[int, int]) -> int:
    """The action that moves agent ``i`` onto the neighbouring ``cell``."""
    d = DELTA.index((cell[0] - s.pos[i][0], cell[1] - s.pos[i][1]))
    return next(a for a in range(1, 5) if move_direction(s.heading[i], a) == d)


def test_swaps_blocked_and_following_depends_on_order() -> None:
    """Hand-made SPEC §4 situations: two AGVs side by side on the charging row."""
    layout = parse_layout("CC..\n....\n.so.\n.E..\n.P##\n", name="line")
    core = WarehouseBatch(layout, num_envs=1, station_capacity=1)
    grid = Grid(core)
    core.reset(seed=0)
    s = snap(core)
    left, right = sorted(range(2), key=lambda i: s.pos[i][1])
    assert s.pos[left] == (0, 0) and s.pos[right] == (0, 1)

    def run(acts: list[int], order: list[int]) -> tuple[list, np.ndarray]:
        core.reset(seed=0)
        before = snap(core)
        before.order = order
        _, final = reference_masks(grid, before, acts)
        result = core.step(np.array([acts]), order=np.array([order]))
        assert snap(core).pos == final
        return final, result.overridden[0]

    # A swap attempt: both blocked, whatever the order.
    swap = [0, 0]
    swap[left], swap[right] = _toward(s, left, (0, 1)), _toward(s, right, (0, 0))
    for order in ([left, right], [right, left]):
        final, overridden = run(swap, order)
        assert final[left] == (0, 0) and final[right] == (0, 1)
        assert overridden.all(), "a swap must never happen (SPEC §4 b)"
    # Following: right moves on to (0, 2), left into right's old cell.
    follow = [0, 0]
    follow[left], follow[right] = _toward(s, left, (0, 1)), _toward(s, right, (0, 2))
    final, overridden = run(follow, [right, left])  # leader first: allowed
    assert final[left] == (0, 1) and final[right] == (0, 2) and not overridden.any()
    final, overridden = run(follow, [left, right])  # held by a later AGV: blocked
    assert final[left] == (0, 0) and final[right] == (0, 2)
    assert overridden[left] and not overridden[right]


@pytest.mark.parametrize("first", [0, 1])
def test_contended_cell_goes_to_the_first_in_order(first: int) -> None:
    layout = parse_layout("C.C.\n....\n.so.\n.E..\n.P##\n", name="fork")
    core = WarehouseBatch(layout, num_envs=1, station_capacity=1)
    core.reset(seed=1)
    s = snap(core)
    acts = [_toward(s, i, (0, 1)) for i in range(2)]
    order = [first, 1 - first]
    result = core.step(np.array([acts]), order=np.array([order]))
    after = snap(core)
    assert after.pos[first] == (0, 1) and after.pos[1 - first] == s.pos[1 - first]
    assert result.overridden[0].tolist() == [i != first for i in range(2)]


def test_step_with_a_new_order_after_choose_uses_the_new_order() -> None:
    """Regression: step(order=...) must not reuse the fixed point choose() found under the
    previous order for the same actions."""
    layout = parse_layout("CC..\n....\n.so.\n.E..\n.P##\n", name="line")
    core = WarehouseBatch(layout, num_envs=1, station_capacity=1)
    grid = Grid(core)
    for seed in range(200):
        core.reset(seed=seed)
        s = snap(core)
        left, right = sorted(range(2), key=lambda i: s.pos[i][1])
        if s.order == [right, left]:
            break
    scores = np.zeros((1, 2, 5))
    scores[0, left, _toward(s, left, (0, 1))] = 1.0  # follow the leader ...
    scores[0, right, _toward(s, right, (0, 2))] = 1.0  # ... who moves on
    actions, _ = core.choose(scores)  # valid in the core's order [right, left]
    s.order = [left, right]  # but the step is executed with the follower first
    masks, final = reference_masks(grid, s, actions[0].tolist())
    result = core.step(actions, order=np.array([s.order]))
    assert snap(core).pos == final  # left must STOP: (0, 1) is held by a later AGV
    assert result.overridden[0, left]
