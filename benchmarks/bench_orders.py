"""What a commit order costs: agent-steps per second of ``choose(scores)`` + ``step`` with
observations, for every entry of ``sim.order.ORDERS``, and each one's ratio to ``random``.

    python benchmarks/bench_orders.py [--layout large] [--envs 64] [--seconds 2] [--repeats 3]

The orders are timed in turns within one process (each figure the best of ``--repeats``
runs of at least ``--seconds``), so the ratios hold on a shared, noisy machine; pin it with
``taskset -c 1`` for absolute figures. The scores are random, as a policy's would be.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from agvmarl.sim.core import N_ACTIONS, WarehouseBatch  # noqa: E402
from agvmarl.sim.order import ORDERS  # noqa: E402


def rate(env: WarehouseBatch, seconds: float, rng: np.random.Generator) -> float:
    """Agent-steps per second of observations + choose + step over ``seconds``."""
    shape = (env.num_envs, env.n_agents, N_ACTIONS)
    steps, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        env.observations()
        actions, _ = env.choose(rng.random(shape), return_masks=False)
        env.step(actions)
        steps += 1
        if env.t[0] >= env.config.max_steps:
            env.reset()
    return steps * env.num_envs * env.n_agents / elapsed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--layout", default="large")
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    envs = {}
    for name in ORDERS:
        env = WarehouseBatch(args.layout, num_envs=args.envs, agent_order=name)
        env.reset(seed=0)
        rate(env, 0.2, np.random.default_rng(0))  # warm the caches and kernels
        envs[name] = env
    best = dict.fromkeys(ORDERS, 0.0)
    for k in range(args.repeats):
        for name, env in envs.items():
            best[name] = max(best[name], rate(env, args.seconds, np.random.default_rng(k)))
    print(f"{args.layout}, B = {args.envs}: agent-steps/s (observations + choose + step)")
    for name, value in best.items():
        print(f"  {name:15s} {value:12,.0f}   {value / best['random']:.2f}x random")


if __name__ == "__main__":
    main()
