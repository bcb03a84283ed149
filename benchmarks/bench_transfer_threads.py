"""One run's transfer cells (its policy on several layouts, 10 greedy episodes each, one
batch per cell) with torch's default threads against one thread, alternating, in one
process, so that both see the same load.

    python benchmarks/bench_transfer_threads.py RUN_DIR [--layouts small,large,...]
                                                [--episodes 10] [--repeats 2]

Prints, per repeat and thread count, the wall and CPU seconds of the whole cell set and the
wall seconds spent in the network (``LearnedPolicy.net_time``), and checks that both thread
counts give the same deliveries. Run it unpinned on a busy machine: pinned to one core, two
threads cannot spin against each other and the difference shrinks.
"""

from __future__ import annotations

import argparse
import os
import time

import torch

from agvmarl.experiments.sources import from_run
from agvmarl.learn.policy import LearnedPolicy
from agvmarl.rundir import HELD_OUT_SEED
from agvmarl.sim.episodes import evaluate


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", help="a learner run directory with checkpoints/model.pt")
    p.add_argument("--layouts", default="small,large")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args()
    source = from_run(args.run)
    policy = source.policy
    assert isinstance(policy, LearnedPolicy)
    layouts = args.layouts.split(",")
    default = min(2, os.cpu_count() or 1)  # what torch takes on this 2-core machine
    results: dict[int, list[float]] = {}
    print("| repeat | torch threads | wall s | CPU s | network wall s |")
    print("|---|---:|---:|---:|---:|")
    for repeat in range(args.repeats):
        for threads in (default, 1):
            policy.threads, policy.net_time = threads, 0.0  # set at each evaluate's reset
            t0, c0 = time.perf_counter(), time.process_time()
            deliveries = [
                evaluate(
                    policy, source.on(ref).layout, args.episodes, HELD_OUT_SEED, source.config
                ).mean["deliveries"]
                for ref in layouts
            ]
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            assert torch.get_num_threads() == threads
            print(f"| {repeat} | {threads} | {wall:.1f} | {cpu:.1f} | {policy.net_time:.1f} |")
            assert results.setdefault(threads, deliveries) == deliveries
    same = results[default] == results[1]
    print(f"\ndeliveries {results[1]}; the same with {default} threads: {same}")


if __name__ == "__main__":
    main()
