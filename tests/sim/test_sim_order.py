"""Commit orders (``agent_order``, :mod:`agvmarl.sim.order`): ``leaders`` lets a column of
AGVs move as one, where a random order stalls some of them; ``random`` and ``fixed`` as
SPEC §4."""

from __future__ import annotations

import numpy as np
import pytest

from agvmarl.errors import ConfigError
from agvmarl.pettingzoo_env import env as aec_env
from agvmarl.pettingzoo_env import parallel_env
from agvmarl.sim.core import MOVE_DIR, N_ACTIONS, WarehouseBatch
from agvmarl.sim.order import LeadersFirst, LeadersOldestFirst, chain_depth, intended_cells
from agvmarl.sim.tasks import PICKING, TO_SHELF, WAITING

EAST = 1  # directions N, E, S, W = 0..3


def _occupant(pos: np.ndarray, cells: int) -> np.ndarray:
    occ = np.full((pos.shape[0], cells + 1), -1, dtype=np.int64)
    for b in range(pos.shape[0]):
        occ[b, pos[b]] = np.arange(pos.shape[1])
    return occ


class _Env:
    """What the orders read of a warehouse."""

    def __init__(
        self, pos: list[int], leg_start: list[int] | None = None, status: list[int] | None = None
    ) -> None:
        self.pos = np.array([pos])
        self._occ = _occupant(self.pos, 20)
        self.metrics = type("M", (), {"leg_start": np.array([leg_start or [0] * len(pos)])})()
        self.status = np.array([status or [TO_SHELF] * len(pos)])
        self.t = np.array([50])

    def occupancy(self) -> np.ndarray:
        return self._occ


def _refine(order: LeadersFirst, env: _Env, dest: list[int], drawn: list[int]) -> list[int]:
    rank = np.argsort(np.array([drawn]), axis=1)
    result: list[int] = order.refine(env, np.array([dest]), rank)[0].tolist()  # type: ignore[arg-type]
    return result


def test_chain_depth_counts_the_leaders_ahead() -> None:
    pos = np.array([[10, 11, 12, 13, 3, 4, 5]])
    # 0 -> 1 -> 2 -> 3 -> empty 14; 4 -> 5 -> 6 -> 4 (a rotation)
    dest = np.array([[11, 12, 13, 14, 4, 5, 3]])
    assert chain_depth(dest, pos, _occupant(pos, 20)).tolist() == [[3, 2, 1, 0, 7, 7, 7]]


def test_leaders_commit_before_the_agvs_that_enter_their_cells() -> None:
    # A column 0 -> 1 -> 2 -> 3 -> (empty 14): AGV i enters AGV i+1's cell.
    env = _Env([10, 11, 12, 13])
    for drawn in ([0, 1, 2, 3], [2, 0, 3, 1], [3, 2, 1, 0]):
        assert _refine(LeadersFirst(), env, [11, 12, 13, 14], drawn) == [3, 2, 1, 0], drawn


def test_leaders_keep_the_drawn_order_among_independent_agvs() -> None:
    # AGV 1 follows AGV 0; AGVs 2 and 3 stay or go to empty cells: depth 0 with AGV 0.
    env = _Env([5, 4, 8, 9])
    assert _refine(LeadersFirst(), env, [6, 5, 8, 15], [3, 1, 2, 0]) == [3, 2, 0, 1]


def test_a_rotation_keeps_the_drawn_order() -> None:
    # 0 -> 1 -> 2 -> 0: no member can go first (SPEC §4 cannot realise a rotation).
    env = _Env([1, 2, 3, 7])
    # AGV 3 (depth 0) first, then the cycle in the drawn order
    assert _refine(LeadersFirst(), env, [2, 3, 1, 7], [2, 0, 3, 1]) == [3, 2, 0, 1]


def test_oldest_leg_first_among_agvs_of_the_same_depth() -> None:
    # AGVs 0 and 2 both want the free cell 9; AGV 2's leg is older, so it commits first
    # and gets it, whatever the drawn order. AGV 1 follows AGV 0 and still comes after it.
    env = _Env([8, 7, 10, 15], leg_start=[40, 3, 12, 12])
    for drawn in ([0, 1, 2, 3], [3, 1, 0, 2]):
        order = _refine(LeadersOldestFirst(), env, [9, 8, 9, 15], drawn)
        assert order.index(2) < order.index(0) < order.index(1), (drawn, order)
        assert order[:2] == ([2, 3] if drawn[0] == 0 else [3, 2]), (drawn, order)


def test_agvs_without_a_leg_come_after_those_on_one() -> None:
    # AGV 0 waits for a task (its last leg started at step 1), AGV 1 picks, AGV 2 is on a
    # leg since step 30: AGV 2 first, then the others in the drawn order.
    env = _Env([3, 6, 9], leg_start=[1, 2, 30], status=[WAITING, PICKING, TO_SHELF])
    assert _refine(LeadersOldestFirst(), env, [3, 6, 10], [0, 1, 2]) == [2, 0, 1]
    assert _refine(LeadersOldestFirst(), env, [3, 6, 10], [1, 0, 2]) == [2, 1, 0]


def test_intents_are_the_best_action_the_layout_allows() -> None:
    cand = np.array([[[7, 3, 8, 6, 11]]])
    ok = np.array([[[True, False, True, True, True]]])
    scores = np.array([[[0.0, 9.0, 1.0, 5.0, 2.0]]])  # FORWARD scores best but is a wall
    assert intended_cells(cand, ok, scores).tolist() == [[6]]


def _east_scores(env: WarehouseBatch) -> np.ndarray:
    """``(B, N, 5)`` scores that make every AGV want to move east."""
    scores = np.zeros((env.num_envs, env.n_agents, N_ACTIONS))
    east = MOVE_DIR[env.heading] == EAST  # (B, N, 5)
    scores[east] = 1.0
    return scores


def _row_of_agvs(order: str, seed: int) -> WarehouseBatch:
    # small's 8 AGVs start on the 8 charging cells of row 0, side by side; east of the last
    # one the row is free.
    env = WarehouseBatch("small", num_envs=1, agent_order=order)
    env.reset(seed=seed)
    assert sorted(env.pos[0] % env.layout.cols) == list(range(4, 12))
    return env


@pytest.mark.parametrize("seed", range(5))
def test_a_row_moves_as_one_with_leaders_first(seed: int) -> None:
    env = _row_of_agvs("leaders", seed)
    before = env.pos.copy()
    actions, _ = env.choose(_east_scores(env))
    result = env.step(actions)
    assert (env.pos == before + 1).all()
    assert not result.overridden.any()
    # The same moves given to step() directly: the order follows them as well.
    env = _row_of_agvs("leaders", seed)
    result = env.step(_east_scores(env).argmax(axis=-1))
    assert (env.pos == before + 1).all() and not result.overridden.any()


def test_a_random_order_stalls_part_of_the_row() -> None:
    moved, overridden = [], []
    for seed in range(5):
        env = _row_of_agvs("random", seed)
        before = env.pos.copy()
        actions, _ = env.choose(_east_scores(env))
        env.step(actions)
        moved.append(int((env.pos != before).sum()))
        env = _row_of_agvs("random", seed)
        east = _east_scores(env).argmax(axis=-1)  # every AGV tries, whatever its turn
        overridden.append(int(env.step(east).overridden.sum()))
    assert max(moved) < 8 and min(overridden) > 0, (moved, overridden)


def test_the_aec_env_refuses_an_order_that_needs_every_intent() -> None:
    with pytest.raises(ConfigError, match="leaders"):
        aec_env("small", agent_order="leaders")
    par = parallel_env("small", agent_order="leaders")
    par.reset(seed=0)
    _, _, _, _, infos = par.step(dict.fromkeys(par.agents, 0))
    assert set(infos) == set(par.possible_agents)
