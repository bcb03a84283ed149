"""Where a batched step's time goes: observations, choose() and step(), min and median.

python benchmarks/bench_env_phases.py [--layout large] [--num-envs 256] [--steps 300]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from agvmarl.sim.core import N_ACTIONS, WarehouseBatch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", default="large")
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    env = WarehouseBatch(args.layout, num_envs=args.num_envs)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    out = np.empty((env.num_envs, env.n_agents, *env.obs_shape), dtype=np.float32)
    times: dict[str, list[float]] = {"observations": [], "choose": [], "step": []}
    for _ in range(args.steps):
        scores = rng.random((env.num_envs, env.n_agents, N_ACTIONS))
        t0 = time.perf_counter()
        env.observations(out=out)
        t1 = time.perf_counter()
        actions, _ = env.choose(scores, return_masks=False)
        t2 = time.perf_counter()
        result = env.step(actions)
        t3 = time.perf_counter()
        times["observations"].append(t1 - t0)
        times["choose"].append(t2 - t1)
        times["step"].append(t3 - t2)
        if result.truncated.all():
            env.reset()
    agent_steps = env.num_envs * env.n_agents
    total_min = sum(min(v) for v in times.values())
    for name, values in times.items():
        print(
            f"{name:14s} min {min(values) * 1e3:7.3f} ms   median {np.median(values) * 1e3:7.3f} ms"
        )
    print(f"sum of minima: {total_min * 1e3:.2f} ms = {agent_steps / total_min:,.0f} agent-steps/s")


if __name__ == "__main__":
    main()
