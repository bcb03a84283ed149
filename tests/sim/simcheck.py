"""Independent reference code for the simulator tests: written from SPEC.md, not from core.py.

Everything here reads the core's public state arrays (``pos``, ``heading``, ``status``,
``target``, ``loaded``, ``order``, ``shelf_cells()``) and recomputes what must hold with plain
Python loops over cells given as (row, col). :func:`run_checked` drives an episode with a
test policy and checks every step; the simulator tests and the randomized corpus
(``corpus.py``, ``benchmarks/invariant_corpus.py``) both use it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from agvmarl.sim.core import WarehouseBatch

STOP, FORWARD, RIGHT, LEFT, BACK = range(5)
WAITING, TO_SHELF, TO_PSE, PICKING, TO_STORAGE = range(5)
DELTA = ((-1, 0), (0, 1), (1, 0), (0, -1))  # N, E, S, W as (d_row, d_col)


def move_direction(heading: int, action: int) -> int | None:
    """SPEC §3: the direction an action moves in (None for STOP)."""
    if action == STOP:
        return None
    return (heading + {FORWARD: 0, RIGHT: 1, LEFT: 3, BACK: 2}[action]) % 4


@dataclass
class Snap:
    """One environment at one instant, in (row, col) terms. Lists are indexed by agent."""

    t: int
    pos: list[tuple[int, int]]
    heading: list[int]
    status: list[int]
    loaded: list[bool]
    target: list[tuple[int, int] | None]
    shelves: set[tuple[int, int]]
    order: list[int]


def snap(core: WarehouseBatch, b: int = 0) -> Snap:
    W = core.layout.cols

    def rc(cell: int) -> tuple[int, int]:
        return divmod(int(cell), W)

    return Snap(
        t=int(core.t[b]),
        pos=[rc(c) for c in core.pos[b]],
        heading=[int(h) for h in core.heading[b]],
        status=[int(s) for s in core.status[b]],
        loaded=[bool(x) for x in core.loaded[b]],
        target=[None if c < 0 else rc(c) for c in core.target[b]],
        shelves={rc(c) for c in core.shelf_cells(b)},
        order=[int(i) for i in core.order[b]],
    )


class Grid:
    """The static layout as characters, with passability rules of SPEC §1."""

    def __init__(self, core: WarehouseBatch) -> None:
        self.chars = core.layout.to_text().splitlines()
        self.rows, self.cols = len(self.chars), len(self.chars[0])
        # greedy_scores' breadth-first distances by (goal, loaded, shelves if loaded)
        self.distances: dict[tuple, dict] = {}

    def ch(self, rc: tuple[int, int]) -> str:
        return self.chars[rc[0]][rc[1]]

    def on_grid(self, rc: tuple[int, int]) -> bool:
        return 0 <= rc[0] < self.rows and 0 <= rc[1] < self.cols

    def is_storage(self, rc: tuple[int, int]) -> bool:
        return self.ch(rc) in "so"

    def passable(self, rc: tuple[int, int], loaded: bool, shelves: set) -> bool:
        if not self.on_grid(rc) or self.ch(rc) in "#P":
            return False
        return not (loaded and rc in shelves)

    def cells(self, chars: str) -> list[tuple[int, int]]:
        return [
            (r, c) for r in range(self.rows) for c in range(self.cols) if self.chars[r][c] in chars
        ]


def step_to(rc: tuple[int, int], direction: int) -> tuple[int, int]:
    return rc[0] + DELTA[direction][0], rc[1] + DELTA[direction][1]


def manhattan(a: tuple[int, int], b: tuple[int, int]) -> int:
    return abs(a[0] - b[0]) + abs(a[1] - b[1])


# ---------------------------------------------------------------------- reference mask
def reference_masks(
    grid: Grid, s: Snap, actions: list[int]
) -> tuple[list[list[bool]], list[tuple[int, int]]]:
    """SPEC §4 sequential masks, literally: agents in ``s.order``, each seeing the final
    cells of the agents before it. Returns per-agent masks (5 bools) and final cells, where an
    action invalid at its turn becomes STOP."""
    n = len(s.pos)
    start_occupant = {p: i for i, p in enumerate(s.pos)}
    final: dict[int, tuple[int, int]] = {}
    masks: list[list[bool]] = [[True] * 5 for _ in range(n)]
    for i in s.order:
        mask = [True] + [False] * 4
        for a in (FORWARD, RIGHT, LEFT, BACK):
            if s.status[i] == PICKING:
                break  # only STOP while picking (SPEC §2)
            d = step_to(s.pos[i], move_direction(s.heading[i], a))
            if not grid.passable(d, s.loaded[i], s.shelves):
                continue
            if d in final.values():  # (a) claimed by an earlier AGV
                continue
            j = start_occupant.get(d)
            if j is not None:  # (b) occupied at the start of the step
                earlier_moved_away = j in final and final[j] != d and final[j] != s.pos[i]
                if not earlier_moved_away:
                    continue
            mask[a] = True
        masks[i] = mask
        a = actions[i]
        if mask[a] and a != STOP:
            final[i] = step_to(s.pos[i], move_direction(s.heading[i], a))
        else:
            final[i] = s.pos[i]
    return masks, [final[i] for i in range(n)]


# ---------------------------------------------------------------------- invariants
def check_state(grid: Grid, s: Snap, n_shelves: int) -> None:
    """What must hold at every instant."""
    n = len(s.pos)
    assert len(set(s.pos)) == n, f"t={s.t}: two AGVs share a cell: {s.pos}"
    for i, p in enumerate(s.pos):
        assert grid.on_grid(p) and grid.ch(p) not in "#P", f"t={s.t}: agv {i} on {p}"
        if s.loaded[i]:
            assert p not in s.shelves, f"t={s.t}: loaded agv {i} on a resting shelf at {p}"
    # Shelves: each rests on a storage cell or is carried by exactly one loaded AGV.
    assert all(grid.is_storage(c) for c in s.shelves), f"t={s.t}: shelf off storage"
    assert len(s.shelves) + sum(s.loaded) == n_shelves, (
        f"t={s.t}: {len(s.shelves)} resting + {sum(s.loaded)} carried != {n_shelves}"
    )
    # Status and load agree (SPEC §2): loaded exactly from lifting to laying down.
    for i in range(n):
        assert s.loaded[i] == (s.status[i] in (TO_PSE, PICKING, TO_STORAGE)), (
            f"t={s.t}: agv {i} status {s.status[i]} loaded {s.loaded[i]}"
        )
        if s.status[i] == TO_SHELF:
            assert s.target[i] in s.shelves, f"t={s.t}: agv {i} fetches a shelf that is not there"
        elif s.status[i] == TO_PSE:
            assert s.target[i] is not None and grid.ch(s.target[i]) == "E"
        elif s.status[i] == TO_STORAGE:
            tgt = s.target[i]
            assert tgt is not None and grid.is_storage(tgt) and tgt not in s.shelves, (
                f"t={s.t}: agv {i} returns a shelf to {tgt}"
            )
        elif s.status[i] == PICKING:
            assert s.target[i] is None and grid.ch(s.pos[i]) == "E"
        elif s.target[i] is not None:  # WAITING: only heading home with idle="return"
            assert grid.ch(s.target[i]) == "C", f"t={s.t}: waiting agv {i} has a target"
    for kind in (TO_SHELF, TO_STORAGE):
        targets = [s.target[i] for i in range(n) if s.status[i] == kind]
        assert len(targets) == len(set(targets)), f"t={s.t}: two AGVs share a target {targets}"
    assert sorted(s.order) == list(range(n))


def expected_rewards(before: Snap, after: Snap) -> list[float]:
    """SPEC §6 with Manhattan distances, from positions before and after the step."""
    n = len(before.pos)
    out = []
    for i in range(n):
        tgt = before.target[i]
        if tgt is None:
            out.append(0.0)
            continue
        good = after.pos[i] == tgt or manhattan(after.pos[i], tgt) < manhattan(before.pos[i], tgt)
        out.append((1.0 if good else -1.0) / n)
    return out


def check_transition(
    grid: Grid,
    before: Snap,
    after: Snap,
    actions: list[int],
    overridden: list[bool],
    rewards: np.ndarray,
    pick_steps: int,
    picking_for: list[int],
    manhattan_rewards: bool = True,
) -> int:
    """What must hold between two instants; returns the number of deliveries it saw.

    ``picking_for`` counts, per agent, the steps it has spent PICKING (updated in place).
    """
    n = len(before.pos)
    masks, final = reference_masks(grid, before, actions)
    for i in range(n):
        assert final[i] == after.pos[i], (
            f"t={before.t}: agv {i} ended on {after.pos[i]}, the SPEC says {final[i]}"
        )
        should_override = actions[i] != STOP and not masks[i][actions[i]]
        assert overridden[i] == should_override, f"t={before.t}: agv {i} overridden flag"
        moved = after.pos[i] != before.pos[i]
        assert manhattan(after.pos[i], before.pos[i]) <= 1, f"t={before.t}: agv {i} jumped"
        if moved:
            assert after.heading[i] == move_direction(before.heading[i], actions[i]), (
                f"t={before.t}: agv {i} moved but heads {after.heading[i]}"
            )
        else:
            assert after.heading[i] == before.heading[i], (
                f"t={before.t}: agv {i} turned without moving"
            )
    # No swaps, checked from positions alone.
    for i in range(n):
        for j in range(i + 1, n):
            assert not (
                after.pos[i] == before.pos[j]
                and after.pos[j] == before.pos[i]
                and after.pos[i] != before.pos[i]
            ), f"t={before.t}: {i} and {j} swap"
    # A loaded AGV never drives onto a resting shelf.
    for i in range(n):
        if before.loaded[i] and after.pos[i] != before.pos[i]:
            assert after.pos[i] not in before.shelves, (
                f"t={before.t}: loaded agv {i} drove onto a resting shelf at {after.pos[i]}"
            )
    # Rewards.
    if manhattan_rewards:
        np.testing.assert_allclose(rewards, expected_rewards(before, after), atol=1e-6)
    assert -1.0 - 1e-6 <= float(np.sum(rewards)) <= 1.0 + 1e-6
    # The task cycle (SPEC §2).
    deliveries = 0
    for i in range(n):
        sb, sa = before.status[i], after.status[i]
        arrived = before.target[i] is not None and after.pos[i] == before.target[i]
        if sb == TO_SHELF:
            if arrived:  # lifts in the same step
                assert before.target[i] not in after.shelves and after.loaded[i]
                assert sa == TO_PSE
            else:
                assert sa == TO_SHELF and after.target[i] == before.target[i]
        elif sb == TO_PSE:
            if arrived:
                deliveries += 1
                assert sa == (TO_STORAGE if pick_steps == 0 else PICKING)
                picking_for[i] = 0
            else:
                assert sa == TO_PSE and after.target[i] == before.target[i]
        elif sb == PICKING:
            assert after.pos[i] == before.pos[i], "moved while picking"
            picking_for[i] += 1
            if sa != PICKING:
                assert sa == TO_STORAGE and picking_for[i] == pick_steps, (
                    f"agv {i} picked {picking_for[i]} steps, pick_steps={pick_steps}"
                )
        elif sb == TO_STORAGE:
            if arrived:
                assert before.target[i] in after.shelves and not after.loaded[i]
                assert sa in (WAITING, TO_SHELF)  # may be reassigned at once
            else:
                assert sa == TO_STORAGE and after.target[i] == before.target[i]
        elif sb == WAITING:
            assert sa in (WAITING, TO_SHELF)
        if sa == TO_SHELF and sb != TO_SHELF:
            assert not after.loaded[i] and after.target[i] in after.shelves
    return deliveries


# ---------------------------------------------------------------------- a greedy driver
def bfs(grid: Grid, goal: tuple[int, int], loaded: bool, shelves: set) -> dict:
    """Breadth-first distances to ``goal`` over the cells passable now (goal always allowed)."""
    dist = {goal: 0}
    queue = deque([goal])
    while queue:
        cur = queue.popleft()
        for d in range(4):
            nxt = step_to(cur, d)
            if nxt not in dist and grid.passable(nxt, loaded, shelves):
                dist[nxt] = dist[cur] + 1
                queue.append(nxt)
    return dist


def greedy_scores(grid: Grid, s: Snap, rng: np.random.Generator) -> np.ndarray:
    """``(N, 5)`` scores: minus the path length left after each action, plus tie noise."""
    n = len(s.pos)
    scores = rng.random((n, 5)) * 0.1
    shelves = frozenset(s.shelves)
    for i in range(n):
        if s.target[i] is None:
            continue
        # Unloaded AGVs pass under shelves: their distances depend on the goal alone.
        key = (s.target[i], s.loaded[i], shelves if s.loaded[i] else None)
        dist = grid.distances.get(key)
        if dist is None:
            dist = grid.distances[key] = bfs(grid, s.target[i], s.loaded[i], s.shelves)
        for a in range(5):
            d = s.pos[i] if a == STOP else step_to(s.pos[i], move_direction(s.heading[i], a))
            scores[i, a] -= dist.get(d, 10_000)
    return scores


# ---------------------------------------------------------------------- checked episodes
# Test policies: "random" ignores every mask, "crowd" and "swap" push AGVs into each other,
# "state_mask" is valid by the state alone, the others come from choose() (random scores,
# greedy path scores with ε = 0.3, greedy). "choose_epsilon" (random scores, ε = 0.5) is
# the corpus's (tests/sim/corpus.py) and not in this tuple, which the tests parametrize over.
POLICIES = ("random", "crowd", "swap", "state_mask", "choose", "epsilon", "greedy")


def policy_actions(
    policy: str, core: WarehouseBatch, grid: Grid, snaps: list, rng: np.random.Generator
) -> tuple[np.ndarray, bool]:
    """Joint actions ``(B, N)`` of a test policy, and whether ``choose`` made them."""
    B, N = core.num_envs, core.n_agents
    if policy == "random":  # ignores every mask
        return rng.integers(0, 5, size=(B, N)), False
    if policy in ("crowd", "swap"):
        out = np.zeros((B, N), dtype=np.int64)
        for b, s in enumerate(snaps):
            for i in range(N):
                if policy == "crowd":  # everyone pushes toward the same cell
                    goal = (grid.rows // 2, grid.cols // 2) if b % 2 == 0 else s.pos[0]
                else:  # everyone pushes into its nearest neighbour's cell
                    others = [s.pos[j] for j in range(N) if j != i]
                    goal = (
                        min(others, key=lambda p, i=i: manhattan(p, s.pos[i]))
                        if others
                        else s.pos[i]
                    )
                best = min(
                    range(5),
                    key=lambda a, i=i, goal=goal, s=s: (
                        manhattan(
                            s.pos[i]
                            if a == STOP
                            else step_to(s.pos[i], move_direction(s.heading[i], a)),
                            goal,
                        ),
                        rng.random(),
                    ),
                )
                out[b, i] = best
        return out, False
    if policy == "state_mask":  # valid by the state alone, not necessarily sequentially
        mask = core.state_mask()
        scores = np.where(mask, rng.random(mask.shape), -1.0)
        return scores.argmax(axis=2), False
    if policy == "choose":
        actions, _ = core.choose(rng.random((B, N, 5)))
        return actions, True
    if policy == "choose_epsilon":
        actions, _ = core.choose(rng.random((B, N, 5)), epsilon=0.5, rng=rng)
        return actions, True
    if policy not in ("epsilon", "greedy"):
        raise ValueError(f"unknown test policy {policy!r}")
    scores = np.stack([greedy_scores(grid, s, rng) for s in snaps])
    actions, _ = core.choose(scores, epsilon=0.3 if policy == "epsilon" else 0.0, rng=rng)
    return actions, True


def run_checked(
    core: WarehouseBatch, policy: str, steps: int, seed: int, orders: str = "core"
) -> dict:
    """Run ``steps`` steps of ``policy`` from ``reset(seed)``, checking every transition.

    ``orders="core"`` steps in the core's commit order; ``"random"`` passes a fresh random
    permutation per environment to ``step(order=...)``, so actions from ``choose`` may be
    overridden too. Returns ``(B,)`` arrays ``deliveries`` and ``overridden`` and the count of
    ``agent_steps`` checked (env steps x B x N).
    """
    if orders not in ("core", "random"):
        raise ValueError(f"orders must be 'core' or 'random', got {orders!r}")
    rng = np.random.default_rng(seed)
    core.reset(seed=seed)
    grid = Grid(core)
    B, N = core.num_envs, core.n_agents
    n_shelves = int(core.layout.shelf_cells.size)
    pick_steps = core.config.pick_steps
    snaps = [snap(core, b) for b in range(B)]
    for s in snaps:
        check_state(grid, s, n_shelves)
    visits = np.zeros((B, grid.rows, grid.cols))
    for b, s in enumerate(snaps):
        for p in s.pos:
            visits[b][p] += 1
    picking = [[0] * N for _ in range(B)]
    deliveries = np.zeros(B)
    total_overridden = np.zeros(B)
    reward_sum = np.zeros(B)  # in units of 1/n
    taken = 0
    for _ in range(steps):
        actions, chosen = policy_actions(policy, core, grid, snaps, rng)
        order = None
        if orders == "random":
            order = np.argsort(rng.random((B, N)), axis=1)
            for b, s in enumerate(snaps):
                s.order = order[b].tolist()  # the order the reference replays
        result = core.step(actions, order=order)
        taken += 1
        new = [snap(core, b) for b in range(B)]
        if chosen and order is None:
            assert not result.overridden.any(), "an action chosen by choose() was overridden"
        manhattan_rewards = core.config.reward == "paper"
        for b in range(B):
            check_state(grid, new[b], n_shelves)
            deliveries[b] += check_transition(
                grid,
                snaps[b],
                new[b],
                actions[b].tolist(),
                result.overridden[b].tolist(),
                result.rewards[b],
                pick_steps,
                picking[b],
                manhattan_rewards,
            )
            for p in new[b].pos:
                visits[b][p] += 1
        # SPEC §6: the global reward is the sum of the ±1/n rewards, in [-1, +1], rounded once.
        signs = np.rint(result.rewards.astype(np.float64) * N)
        np.testing.assert_array_equal(
            result.global_reward, (signs.sum(axis=1) / N).astype(np.float32)
        )
        assert np.abs(result.global_reward).max() <= 1.0
        reward_sum += signs.sum(axis=1)
        total_overridden += result.overridden.sum(axis=1)
        snaps = new
        if result.truncated.all():
            break
    metrics = core.episode_metrics()
    np.testing.assert_array_equal(metrics["deliveries"], deliveries)
    np.testing.assert_array_equal(metrics["overridden_actions"], total_overridden)
    np.testing.assert_allclose(metrics["episode_reward"], reward_sum / N, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(metrics["collisions"], 0)
    np.testing.assert_array_equal(metrics["visits"], visits)
    # State normalisation (SPEC §5): visits / (AGVs * (t + 1)), zero-padded.
    state = core.state()
    H, W = grid.rows, grid.cols
    t = core.t.astype(float)
    np.testing.assert_allclose(
        state[:, 0, :H, :W], visits / (N * (t[:, None, None] + 1)), rtol=1e-6
    )
    assert not state[:, 0, H:, :].any() and not state[:, 0, :, W:].any()
    np.testing.assert_allclose(state[:, 0].sum(axis=(1, 2)), 1.0, rtol=1e-5)
    return {
        "deliveries": deliveries,
        "overridden": total_overridden,
        "agent_steps": taken * B * N,
    }
