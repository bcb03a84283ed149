"""The compiled kernels (agvmarl/sim/jit.py) give bit-identical trajectories to the NumPy
reference: every step's observations, state, state and sequential masks, chosen actions,
final cells, rewards, flags and metrics, on built-in, generated and 100 x 100 layouts,
under several warehouse options, for random, raw (often invalid) and planner actions."""

from __future__ import annotations

import numpy as np
import pytest

from agvmarl.errors import ConfigError
from agvmarl.sim import grid, jit, kernels, tasks
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.layout import generate_layout

GENERATED = {"block_rows": 3, "block_cols": 4, "stations": 3, "chargers": 10, "seed": 4}
BIG = {"block_rows": 31, "block_cols": 33, "stations": 25, "chargers": 500, "seed": 0}

# (id, layout, generate_layout arguments or None, num_envs, options, controller, steps)
CASES = [
    ("small", "small", None, 3, {}, "choose", 60),
    ("large-raw", "large", None, 2, {}, "raw", 60),
    ("large-order", "large", None, 2, {"agent_order": "fixed"}, "raw-order", 40),
    (
        "small-options",
        "small",
        None,
        2,
        {"state": "rich", "idle": "return", "observation": "shortest", "reward": "shortest"},
        "choose",
        60,
    ),
    (
        "generated",
        None,
        GENERATED,
        3,
        {"reward": "delivery", "pick_steps": 1, "station_capacity": 1},
        "choose",
        60,
    ),
    (
        "leaders-small",
        "small",
        None,
        3,
        {"agent_order": "leaders-oldest", "observation": "priority"},
        "choose",
        60,
    ),
    ("leaders-large-raw", "large", None, 2, {"agent_order": "leaders"}, "raw", 60),
    ("pibt-small", "small", None, 2, {}, "pibt", 60),
    ("greedy-large", "large", None, 1, {"idle": "return"}, "greedy", 40),
    ("big-500", None, BIG, 1, {}, "choose", 4),
]


def _trajectory(case: tuple, backend: str) -> list[np.ndarray]:
    """Every array a trajectory produces under the kernels ``backend``."""
    _, name, generated, num_envs, options, controller, steps = case
    with kernels.use(backend):
        layout = generate_layout(**generated) if generated else name
        env = WarehouseBatch(layout, num_envs=num_envs, **options)
        env.reset(seed=5)
        rng = np.random.default_rng(1)
        policy = None
        if controller in ("pibt", "greedy"):
            from agvmarl.planners import make_planner

            policy = make_planner(controller, seed=2)
            policy.reset(env)
        B, N = env.num_envs, env.n_agents
        seen: list[np.ndarray] = []
        out = np.empty((B, N, *env.obs_shape), dtype=np.float32)
        for _ in range(steps):
            seen += [env.observations(), env.observations(out=out).copy(), env.state()]
            seen += [env.state_mask(), env.sequential_masks()]
            # A random prefix of the commit order has committed random actions.
            prefix = rng.integers(0, N + 1, size=B)
            committed = np.where(
                np.argsort(env.order, axis=1) < prefix[:, None], rng.integers(0, 5, (B, N)), -1
            )
            seen.append(env.sequential_masks(committed))
            order = None
            if controller == "choose":
                actions, masks = env.choose(rng.normal(size=(B, N, 5)).astype(np.float32))
                seen += [actions, masks, env.order.copy()]  # the order the intents made
                seen.append(env.choose(rng.integers(0, 3, (B, N, 5)), epsilon=0.3)[0])
            elif controller in ("raw", "raw-order"):
                actions = rng.integers(0, 5, (B, N))
                if controller == "raw-order":
                    order = np.argsort(rng.random((B, N)), axis=1)
            else:
                assert policy is not None
                actions, order = policy.act(env)
            result = env.step(actions, order=order)
            seen += [result.rewards, result.global_reward, result.overridden, result.truncated]
            seen += [env.pos, env.heading, env.status, env.target, env.loaded, env.shelf]
            seen += [env.order, env.t]
            metrics = env.episode_metrics()
            seen += [metrics[k] for k in sorted(metrics)]
            if result.truncated.all():
                env.reset()
        return [np.array(a, copy=True) for a in seen]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_compiled_kernels_match_numpy(case: tuple) -> None:
    reference, compiled = _trajectory(case, "numpy"), _trajectory(case, "numba")
    assert len(reference) == len(compiled)
    for k, (a, b) in enumerate(zip(reference, compiled, strict=True)):
        assert a.dtype == b.dtype and a.shape == b.shape, k
        assert a.tobytes() == b.tobytes(), f"array {k} differs"


def test_breadth_first_matches_numpy() -> None:
    rng = np.random.default_rng(3)
    for rows, cols in [(1, 1), (5, 7), (30, 20)]:
        nbr = grid.neighbour_table(rows, cols)
        through = np.append(rng.random(rows * cols) < 0.7, False)
        sources = rng.integers(0, rows * cols, size=rng.integers(1, 4))
        with kernels.use("numpy"):
            expected = grid.breadth_first(nbr, through, sources, 999)
        with kernels.use("numba"):
            got = grid.breadth_first(nbr, through, list(sources), 999)
        assert got.dtype == expected.dtype and np.array_equal(got, expected)


def test_kernel_constants_are_the_simulators() -> None:
    assert jit.STOP == grid.STOP
    statuses = (tasks.WAITING, tasks.TO_SHELF, tasks.TO_PSE, tasks.PICKING, tasks.TO_STORAGE)
    assert (jit.WAITING, jit.TO_SHELF, jit.TO_PSE, jit.PICKING, jit.TO_STORAGE) == statuses


def test_kernels_are_chosen_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    with kernels.use("numpy"):
        assert kernels.active() == "numpy" and kernels.compiled() is None
    with kernels.use("numba"):
        assert kernels.compiled() is jit
    with (
        pytest.raises(ConfigError, match="kernels must be one of numba, numpy"),
        kernels.use("fortran"),
    ):
        pass
    monkeypatch.setattr(kernels, "_active", None)
    monkeypatch.setenv(kernels.ENV_VAR, "c")
    with pytest.raises(ConfigError, match="AGVMARL_KERNELS must be one of"):
        kernels.active()
    monkeypatch.setenv(kernels.ENV_VAR, "numpy")
    assert kernels.active() == "numpy"


def test_a_kernel_without_a_writable_cache_still_compiles(monkeypatch: pytest.MonkeyPatch) -> None:
    from numba.core import caching

    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])  # nowhere to write

    def double(x):
        return 2 * x

    with pytest.warns(RuntimeWarning, match="without a disk cache"):
        compiled = jit.kernel(double)
    assert compiled(21) == 42


def test_random_keys_match_numpy() -> None:
    from agvmarl.sim import rng

    seeds = np.array([0, 1, 2**63 - 1, 12345], dtype=np.uint64)
    episode, t = np.array([0, 3, 2**31, 7]), np.array([0, 499, 12, 2**33])
    for shape in [(), (1,), (5,), (3, 4)]:
        with kernels.use("numpy"):
            expected = rng.keys(seeds, episode, t, rng.Draw.SHELF, shape, sub=9)
        with kernels.use("numba"):
            got = rng.keys(seeds, episode, t, rng.Draw.SHELF, shape, sub=9)
        assert got.dtype == expected.dtype and np.array_equal(got, expected)


# ---------------------------------------------------------------------- one kernel at a time
def _mid_episode(layout: str, steps: int, seed: int, **options: object) -> WarehouseBatch:
    """A batch after ``steps`` random valid steps (NumPy kernels), mid task cycle."""
    with kernels.use("numpy"):
        env = WarehouseBatch(layout, num_envs=4, **options)
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(steps):
            env.step(env.choose(rng.random((4, env.n_agents, 5)), return_masks=False)[0])
    return env


def _state(env: WarehouseBatch) -> list[np.ndarray]:
    arrays = [getattr(env, name) for name in env._STATE_ARRAYS]
    arrays += [env.rank, env.metrics.leg_start, env.metrics.leg_optimal]
    return [np.array(a, copy=True) for a in arrays + list(env.metrics.sums.values())]


def _same(a: list[np.ndarray], b: list[np.ndarray]) -> None:
    assert len(a) == len(b)
    for k, (x, y) in enumerate(zip(a, b, strict=True)):
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), k


@pytest.mark.parametrize(
    "layout, options",
    [
        ("small", {}),
        ("large", {"idle": "return", "pick_steps": 0, "station_capacity": 1}),
        ("small", {"station_capacity": 1}),
    ],
)
def test_task_cycle_kernels_match_numpy(layout: str, options: dict) -> None:
    """advance, assign and send_idle_home change the state as their NumPy references do,
    round after round of AGVs put on their targets: every kind of arrival (lifts,
    deliveries, storage returns, idle AGVs home), picking ends, new tasks."""
    import copy

    seen = np.zeros(5, dtype=np.int64)
    for seed in range(3):
        env = _mid_episode(layout, 3 + seed, seed, **options)
        rng = np.random.default_rng(seed)
        for _ in range(15):
            status_before = env.status.copy()
            arrived = (env.target >= 0) & (rng.random(env.pos.shape) < 0.5)
            np.add.at(seen, status_before[arrived], 1)
            env.pos = np.where(arrived, env.target, env.pos)  # may share cells: no matter
            env.t += 1
            twins = [copy.deepcopy(env), copy.deepcopy(env)]
            for backend, twin in zip(("numpy", "numba"), twins, strict=True):
                with kernels.use(backend):
                    twin.occupancy()
                    tasks.advance(twin, status_before, arrived, twin.config.pick_steps)
                    tasks.assign(twin)
                    if twin.config.idle == "return":
                        tasks.send_idle_home(twin)
            _same(_state(twins[0]), _state(twins[1]))
            env = twins[0]
    assert seen[[tasks.TO_SHELF, tasks.TO_PSE, tasks.TO_STORAGE]].min() > 0, seen
    if options.get("idle") == "return":
        assert seen[tasks.WAITING] > 0, seen


def test_shortest_paths_and_manhattan_distances_match_numpy() -> None:
    """The compiled shortest paths equal the NumPy ones; the Manhattan distances the
    kernels compute equal the planes NumPy fills, on every cell for every target."""
    lay = generate_layout(**GENERATED)
    targets = np.concatenate([lay.storage_cells[:5], lay.pse_cells, lay.charger_cells[:3]])
    found = {}
    for backend in ("numpy", "numba"):
        with kernels.use(backend):
            g = grid.Grid(lay, 5)
            found[backend] = [g._compute_paths(int(c), li) for c in targets for li in (0, 1)]
    for a, b in zip(found["numpy"], found["numba"], strict=True):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    cells = np.arange(g.n_cells + 1)  # the sentinel too
    target = np.repeat(targets[:, None], cells.size, axis=1)  # (targets, cells+1)
    where = np.ascontiguousarray(np.broadcast_to(cells, target.shape))
    now, planes = [], []
    for backend in ("numpy", "numba"):
        with kernels.use(backend):
            table = grid.ManhattanDistances(g)
            table.update(target, np.zeros(target.shape, dtype=bool))
            now.append(table.now(where))
            table.fill()  # the planes an observation reads (compiled: filled by a kernel)
            planes.append(table.values)
    _same(now, now[::-1])
    _same(planes, planes[::-1])


def test_draw_order_matches_numpy_argsort() -> None:
    from agvmarl.sim import rng

    seeds = np.arange(5, dtype=np.uint64) * np.uint64(977)
    episode, t = np.arange(5), np.arange(5) * 31
    for n in (1, 2, 14, 16, 17, 300):
        keys = rng.keys(seeds, episode, t, rng.Draw.ORDER, (n,))
        order, rank = jit.draw_order(seeds, episode, t, rng.Draw.ORDER, n)
        assert np.array_equal(order, np.argsort(keys, axis=1))
        assert np.array_equal(rank, np.argsort(order, axis=1))


def test_collisions_occupancy_visits_and_distances_match_numpy() -> None:
    from agvmarl.sim.metrics import count_collisions

    rng = np.random.default_rng(0)
    env = _mid_episode("small", 10, 1)
    B, N = env.pos.shape
    cells = env.n_cells + 1
    for _ in range(20):
        old = env.pos
        # Random moves onto neighbours, some shared cells and swaps, some impassable cells.
        new = env.neighbours[old, rng.integers(0, 5, (B, N))]
        new[:, 1] = np.where(rng.random(B) < 0.3, new[:, 0], new[:, 1])
        new[:, 2], new[:, 3] = np.where(
            rng.random(B) < 0.3, (old[:, 3], old[:, 2]), (new[:, 2], new[:, 3])
        )
        loaded = rng.random((B, N)) < 0.5
        under = rng.random((B, N)) < 0.5
        got = []
        for backend in ("numpy", "numba"):
            twin = __import__("copy").deepcopy(env)
            with kernels.use(backend):
                occ = twin.occupancy().copy()
                twin.pos = new
                occ_new = twin.occupancy().copy()
                twin._count_visits()
                now = twin.distances["manhattan"].now(new)
                hits = count_collisions(occ, old, new, loaded, under, twin.passable)
            got.append([occ, occ_new, twin.visits, now, hits])
        _same(*got)
        assert got[0][1].shape == (B, cells)


def test_kernels_can_change_mid_episode() -> None:
    """The compiled moves repaint only heading N's planes; NumPy code after them (and
    compiled code after NumPy moves) still sees the same observations."""
    rng = np.random.default_rng(2)
    env = WarehouseBatch("small", num_envs=2, observation="shortest")
    env.reset(seed=3)
    for k in range(24):
        backend = ("numba", "numpy", "numba", "numba", "numpy", "numpy")[k % 6]
        with kernels.use(backend):
            env.step(env.choose(rng.random((2, env.n_agents, 5)), return_masks=False)[0])
        with kernels.use("numpy"):
            expected = env.observations()
        with kernels.use("numba"):
            got = env.observations()
        assert expected.tobytes() == got.tobytes(), k
