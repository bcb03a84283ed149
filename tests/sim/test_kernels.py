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
                seen += [actions, masks]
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
    assert (jit.STOP, jit.PICKING) == (grid.STOP, tasks.PICKING)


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
