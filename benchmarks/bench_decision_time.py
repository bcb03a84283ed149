"""Decision time per step of the learned controllers next to WHCA*'s and PIBT's (issue 14,
item 5), in one process on one core.

    taskset -c 1 python benchmarks/bench_decision_time.py [--layout large] [--steps 300]
                                                         [--run NAME=RUN_DIR ...]

Each controller plays ``--steps`` steps in one warehouse (``num_envs=1``, from seed 0;
an episode that ends is followed by a fresh one); each ``policy.act`` call is one decision
(a learned controller: every AGV's observation, one batched forward pass of the shared
network, the sequential masking of ``choose``; a planner: its whole plan for the step).
The first 5 steps are warm-up. CPU milliseconds (this process's, ``time.process_time``)
are the figure to read on a shared machine: wall times there include waiting for a core.
Learned controllers without ``--run`` are untrained networks of the presets' shapes (the
weights do not change the time): ``ppo`` is the PPO presets' actor (MLP encoder 64,
feed-forward 64, head 64), ``q`` the Q-learners' (CNN 16, MLP 64, GRU 64, head 64). One
torch thread. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from agvmarl.learn.config import resolve_config  # noqa: E402
from agvmarl.learn.learner import build_agent  # noqa: E402
from agvmarl.learn.policy import LearnedPolicy, load_learned_policy  # noqa: E402
from agvmarl.planners import make_planner  # noqa: E402
from agvmarl.sim.core import WarehouseBatch  # noqa: E402
from agvmarl.sim.episodes import Policy  # noqa: E402


def decision_ms(policy: Policy, layout: str, steps: int) -> tuple[list[float], float]:
    """Wall milliseconds of each ``act`` after 5 warm-up steps, and the mean CPU
    milliseconds of this process per ``act`` (immune to other processes' load)."""
    env = WarehouseBatch(layout, num_envs=1)
    env.reset(seed=0)
    policy.reset(env)
    times = []
    cpu = 0.0
    for k in range(steps + 5):
        start, c0 = time.perf_counter(), time.process_time()
        actions, order = policy.act(env)
        elapsed = time.perf_counter() - start
        if k >= 5:
            cpu += time.process_time() - c0
        result = env.step(actions, order=order)
        if result.truncated.all():  # the episode's end: the next decision starts another
            env.reset(seed=k)
            policy.reset(env)
        if k >= 5:
            times.append(1000 * elapsed)
    return times, 1000 * cpu / steps


def untrained(algo: str, layout: str) -> LearnedPolicy:
    cfg = resolve_config(algo)
    env = WarehouseBatch(layout, num_envs=1)
    torch.manual_seed(0)
    agent = build_agent(cfg, tuple(env.obs_shape), env.n_agents, env.n_actions)
    return LearnedPolicy(agent, name=algo)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", default="large")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--run", action="append", default=[], metavar="NAME=RUN_DIR")
    args = parser.parse_args()
    torch.set_num_threads(1)
    controllers: dict[str, Policy] = {
        "learned, PPO actor (mappo preset, untrained)": untrained("mappo", args.layout),
        "learned, Q agent network (qmix-local preset, untrained)": untrained(
            "qmix-local", args.layout
        ),
    }
    for text in args.run:
        name, _, path = text.partition("=")
        controllers[f"learned, {name}"] = load_learned_policy(path)
    controllers["WHCA*"] = make_planner("whca")
    controllers["PIBT"] = make_planner("pibt")
    n_agents = WarehouseBatch(args.layout, num_envs=1).n_agents
    print(f"layout {args.layout} ({n_agents} AGVs), {args.steps} steps after 5 warm-up, 1 thread")
    print()
    print("| controller | CPU ms per decision (mean) | wall ms: median | mean | 95th percentile |")
    print("|---|---:|---:|---:|---:|")
    for name, policy in controllers.items():
        t, cpu = decision_ms(policy, args.layout, args.steps)
        p95 = float(np.percentile(t, 95))
        print(
            f"| {name} | {cpu:.3f} | {statistics.median(t):.3f} | {statistics.mean(t):.3f} "
            f"| {p95:.3f} |"
        )


if __name__ == "__main__":
    main()
