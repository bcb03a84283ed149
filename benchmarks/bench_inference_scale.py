"""Decision time of a learned controller as the fleet grows (issue 15, item 4).

One step of ``LearnedPolicy.act``: every AGV's observation, all agent networks in one batched
forward pass (the default paper-sized network: CNN 16, MLP 64, GRU 64, head 64), and the
simulator's sequential masking (``choose``). The weights do not change the time, so an
untrained network is used. One torch thread (``torch.set_num_threads(1)``).

    python benchmarks/bench_inference_scale.py [--agvs 50,100,200,500] [--steps 50]

Prints, per fleet size, the mean and median milliseconds per decision (observations +
forward + choose), measured over ``--steps`` steps after 5 warm-up steps.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from agvmarl.learn.networks import AgentNetwork
from agvmarl.learn.policy import LearnedPolicy
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.layout import generate_layout


def decision_ms(agvs: int, steps: int) -> list[float]:
    """Milliseconds of each ``act`` call on a 100 x 100 warehouse with ``agvs`` AGVs."""
    layout = generate_layout(block_rows=31, block_cols=33, stations=25, chargers=500, seed=0)
    env = WarehouseBatch(layout, num_envs=1, n_agents=agvs)
    env.reset(seed=0)
    net = AgentNetwork(env.obs_shape, env.n_agents, env.n_actions)
    policy = LearnedPolicy(net)
    policy.reset(env)
    times = []
    for k in range(steps + 5):
        start = time.perf_counter()
        actions, order = policy.act(env)
        elapsed = time.perf_counter() - start
        env.step(actions, order=order)
        if k >= 5:
            times.append(1000 * elapsed)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agvs", default="50,100,200,500")
    parser.add_argument("--steps", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print("layout: generated 100x100 (31x33 blocks, 25 stations, 500 chargers), 1 torch thread")
    for agvs in (int(x) for x in args.agvs.split(",")):
        times = decision_ms(agvs, args.steps)
        print(
            f"{agvs:4d} AGVs: {statistics.mean(times):6.2f} ms mean, "
            f"{statistics.median(times):6.2f} ms median per decision ({args.steps} steps)"
        )


if __name__ == "__main__":
    main()
