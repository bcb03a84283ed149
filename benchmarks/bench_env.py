"""Environment throughput: agent-steps per second with observations and random valid actions.

Runs on one core (pinned), for the built-in layouts: the batched core with B in {1, 16, 256,
1024}, the PettingZoo parallel env (one warehouse, dict API), and, if installed
(``pip install -e .[bench]``), the RWARE 2.0 warehouse in the same run for the ratio; then
one generated 100 x 100 warehouse with 500 AGVs as a single environment (its build time
too: in a fresh process, split into the imports, Numba's start, the layout's generation, the
first build, first observations and first step; and the best of three later builds),
against RWARE's medium 14-agent map.

    python benchmarks/bench_env.py [--seconds 2] [--repeats 3] [--big] [--json out.json]

``AGVMARL_KERNELS=numpy`` measures the NumPy reference instead of the compiled kernels.

Each figure is the best of ``--repeats`` timed runs of at least ``--seconds`` each (the best
is the least disturbed by other processes on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from agvmarl.sim import kernels  # noqa: E402
from agvmarl.sim.core import N_ACTIONS, WarehouseBatch  # noqa: E402
from agvmarl.sim.layout import generate_layout  # noqa: E402

# The 100 x 100 warehouse of the fleet-size study (benchmarks/bench_inference_scale.py).
BIG = {"block_rows": 31, "block_cols": 33, "stations": 25, "chargers": 500, "seed": 0}


def _best_rate(run_chunk, agent_steps_per_chunk: int, seconds: float, repeats: int) -> float:
    """Best agent-steps/s over ``repeats`` runs of ``run_chunk`` lasting >= ``seconds``."""
    best = 0.0
    run_chunk()  # warm-up (lazy tables, allocations)
    for _ in range(repeats):
        chunks, start = 0, time.perf_counter()
        while True:
            run_chunk()
            chunks += 1
            elapsed = time.perf_counter() - start
            if elapsed >= seconds:
                break
        best = max(best, chunks * agent_steps_per_chunk / elapsed)
    return best


def bench_core(layout: str, num_envs: int, seconds: float, repeats: int) -> float:
    env = WarehouseBatch(layout, num_envs=num_envs)
    return _run_core(env, seconds, repeats)


def bench_big(seconds: float, repeats: int) -> dict[str, float]:
    """The 100 x 100 warehouse with 500 AGVs: build times (s) and agent-steps/s. A fresh
    process times, one after the other: importing the simulator, Numba's start (importing
    it, its one-time set-up on the first compiled call, one cached kernel loaded),
    generating the layout, the first build (the other cached kernels it calls loaded), the
    first observations and the first step; the others are later builds in this process."""
    fresh = subprocess.run(
        [sys.executable, "-c", _FRESH_BUILD, json.dumps(BIG)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    parts = dict(zip(_FRESH_PARTS, (float(x) for x in fresh), strict=True))
    builds = []
    for _ in range(4):
        start = time.perf_counter()
        env = WarehouseBatch(generate_layout(**BIG), num_envs=1)
        builds.append(time.perf_counter() - start)
    return {
        **{f"big/fresh-process-{name}-s": value for name, value in parts.items()},
        "big/fresh-process-import-and-build-s": sum(
            parts[k] for k in ("import", "numba-start", "generate", "build")
        ),
        "big/build-first-s": builds[0],
        "big/build-s": min(builds[1:]),
        "big/core-B1": _run_core(env, seconds, repeats),
    }


_FRESH_PARTS = ("import", "numba-start", "generate", "build", "first-observations", "first-step")
_FRESH_BUILD = """
import json, sys, time
t = [time.perf_counter()]
import numpy as np
from agvmarl.sim import grid, kernels
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.layout import generate_layout
t.append(time.perf_counter())
if kernels.compiled() is not None:  # Numba's start: a one-cell breadth-first search
    grid.breadth_first(grid.neighbour_table(1, 1), np.array([True, False]), [0], 1)
t.append(time.perf_counter())
layout = generate_layout(**json.loads(sys.argv[1]))
t.append(time.perf_counter())
env = WarehouseBatch(layout, num_envs=1)
t.append(time.perf_counter())
env.observations()
t.append(time.perf_counter())
env.step(env.choose(np.zeros((1, env.n_agents, 5)), return_masks=False)[0])
t.append(time.perf_counter())
print(*(b - a for a, b in zip(t, t[1:])))
"""


def _run_core(env: WarehouseBatch, seconds: float, repeats: int) -> float:
    num_envs = env.num_envs
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    chunk = 20
    out = np.empty((num_envs, env.n_agents, *env.obs_shape), dtype=np.float32)

    def run_chunk() -> None:
        for _ in range(chunk):
            env.observations(out=out)
            actions, _ = env.choose(
                rng.random((num_envs, env.n_agents, N_ACTIONS)), return_masks=False
            )
            if env.step(actions).truncated.all():
                env.reset()

    return _best_rate(run_chunk, chunk * num_envs * env.n_agents, seconds, repeats)


def bench_pettingzoo(layout: str, seconds: float, repeats: int) -> float | None:
    try:
        from agvmarl import parallel_env
    except ImportError:
        return None
    env = parallel_env(layout=layout)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    n = len(env.possible_agents)
    chunk = 20

    def run_chunk() -> None:
        nonlocal obs
        for _ in range(chunk):
            actions = {}
            for agent, o in obs.items():
                valid = np.flatnonzero(o["action_mask"])
                actions[agent] = int(valid[rng.integers(valid.size)])
            obs, _, _, truncations, _ = env.step(actions)
            if not env.agents:
                obs, _ = env.reset()

    return _best_rate(run_chunk, chunk * n, seconds, repeats)


def bench_rware(name: str, seconds: float, repeats: int) -> float | None:
    try:
        import gymnasium as gym
        import rware  # noqa: F401
    except ImportError:
        return None
    env = gym.make(name, disable_env_checker=True).unwrapped
    env.reset(seed=0)
    n = env.n_agents
    rng = np.random.default_rng(0)
    chunk = 20

    def run_chunk() -> None:
        for _ in range(chunk):
            _, _, done, trunc, _ = env.step(tuple(rng.integers(0, 5, n).tolist()))
            if done or trunc:
                env.reset()

    return _best_rate(run_chunk, chunk * n, seconds, repeats)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batches", default="1,16,256,1024")
    parser.add_argument("--layouts", default="small,large")
    parser.add_argument("--json", default=None)
    parser.add_argument("--big", action="store_true", help="also the 100x100, 500-AGV warehouse")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    results: dict[str, float | None] = {}
    rware_envs = {"small": "rware-small-8ag-v2", "large": "rware-medium-14ag-v2"}
    for layout in args.layouts.split(","):
        rw = bench_rware(rware_envs[layout], args.seconds, args.repeats)
        results[f"rware/{rware_envs[layout]}"] = rw
        pz = bench_pettingzoo(layout, args.seconds, args.repeats)
        results[f"{layout}/pettingzoo-parallel"] = pz
        for b in (int(x) for x in args.batches.split(",")):
            results[f"{layout}/core-B{b}"] = bench_core(layout, b, args.seconds, args.repeats)
        for key in list(results):
            if key.startswith(layout) and rw and results[key]:
                results[f"{key} / rware"] = results[key] / rw
    if args.big:
        results.update(bench_big(args.seconds, args.repeats))
        rw = results.get("rware/rware-medium-14ag-v2") or bench_rware(
            "rware-medium-14ag-v2", args.seconds, args.repeats
        )
        if rw:
            results["big/core-B1 / rware"] = results["big/core-B1"] / rw
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, one core, "
        f"kernels {kernels.active()}"
    )
    for key, value in results.items():
        if value is None:
            print(f"{key:45s} (not installed)")
        elif "/ rware" in key:
            print(f"{key:45s} {value:10.1f}x")
        elif key.endswith("-s"):
            print(f"{key:45s} {value:12.3f} s")
        else:
            print(f"{key:45s} {value:12,.0f} agent-steps/s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
