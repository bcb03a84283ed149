"""Classical planners: deliveries per episode against the throughput bound, and planning time.

    python benchmarks/bench_planners.py [--seeds 20] [--layouts small large]
                                        [--big-planners pibt greedy] [--big-steps 500]
                                        [--json out.json]

Part 1, for each layout: every planner runs ``--seeds`` full episodes (seeds 0..n-1, one
batch), deliveries per episode as mean ± 95 % CI (Student t, n-1 degrees of freedom), next to
``throughput_bound``; planning time is the time in ``policy.act`` per warehouse step.

Part 2: a generated warehouse of 99 x 100 cells with 500 AGVs (``generate_layout`` with
32 x 33 blocks of 2 x 2 shelves and 25 stations; generate_layout puts chargers only on the top
row, so four aisle rows are turned into charging rows to start 500 AGVs), one episode of
``--big-steps`` steps: planning time per step (mean, median, 95th percentile, max) and the
warehouse's own step time, for the planners in ``--big-planners``.

Prints Markdown tables (for BENCHMARKS.md) and optionally writes everything as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from agvmarl.experiments.stats import t_ppf  # noqa: E402
from agvmarl.planners import make_planner, planner_names  # noqa: E402
from agvmarl.planners.bound import throughput_bound  # noqa: E402
from agvmarl.sim.config import WarehouseConfig  # noqa: E402
from agvmarl.sim.core import WarehouseBatch  # noqa: E402
from agvmarl.sim.layout import Layout, generate_layout, parse_layout  # noqa: E402

BIG_AGENTS = 500
BIG_CHARGER_ROWS = (1, 25, 49, 73)  # aisle rows of the generated layout made into 'C' rows


def big_layout() -> Layout:
    """The ~100 x 100 warehouse with room for 500 AGVs on charging cells."""
    base = generate_layout(block_rows=32, block_cols=33, stations=25, chargers=100, seed=0)
    rows = base.to_text().splitlines()
    for r in BIG_CHARGER_ROWS:
        assert set(rows[r]) <= {".", "C"}, f"row {r} is not an aisle"
        rows[r] = "C" * len(rows[r])
    return parse_layout("\n".join(rows), name="generated-99x100-500agv")


def mean_ci(values: np.ndarray) -> tuple[float, float]:
    """Mean and the half-width of its 95 % Student-t confidence interval."""
    n = values.size
    if n < 2:
        return float(values.mean()), math.nan
    half = t_ppf(0.975, n - 1) * values.std(ddof=1) / math.sqrt(n)
    return float(values.mean()), float(half)


def run_layout(layout: str, planner: str, seeds: int) -> dict[str, object]:
    env = WarehouseBatch(layout, num_envs=seeds)
    env.reset(seed=0)
    policy = make_planner(planner)
    policy.reset(env)
    plan_s = step_s = 0.0
    while True:
        t0 = time.perf_counter()
        actions, order = policy.act(env)
        t1 = time.perf_counter()
        result = env.step(actions, order=order)
        step_s += time.perf_counter() - t1
        plan_s += t1 - t0
        if result.truncated.all():
            break
    m = env.episode_metrics()
    steps = int(env.t[0])
    mean, half = mean_ci(m["deliveries"])
    return {
        "layout": layout,
        "planner": planner,
        "episodes": seeds,
        "deliveries_mean": mean,
        "deliveries_ci95": half,
        "avg_path_length": float(np.nanmean(m["avg_path_length"])),
        "path_optimality": float(np.nanmean(m["path_optimality"])),
        "collisions": float(m["collisions"].sum()),
        "plan_ms_per_env_step": 1e3 * plan_s / (steps * seeds),
        "plan_ms_per_batched_step": 1e3 * plan_s / steps,
        "env_ms_per_batched_step": 1e3 * step_s / steps,
    }


def run_big(planner: str, steps: int, layout: Layout) -> dict[str, object]:
    config = WarehouseConfig(
        n_agents=BIG_AGENTS, state_size=max(layout.rows, layout.cols), max_steps=steps
    )
    t0 = time.perf_counter()
    env = WarehouseBatch(layout, num_envs=1, config=config)
    env.reset(seed=0)
    setup_s = time.perf_counter() - t0
    policy = make_planner(planner)
    policy.reset(env)
    plan, stepping = [], []
    while True:
        t0 = time.perf_counter()
        actions, order = policy.act(env)
        t1 = time.perf_counter()
        result = env.step(actions, order=order)
        stepping.append(time.perf_counter() - t1)
        plan.append(t1 - t0)
        if result.truncated.all():
            break
    p, s = 1e3 * np.array(plan), 1e3 * np.array(stepping)
    m = env.episode_metrics()
    t0 = time.perf_counter()
    bound = throughput_bound(layout, config)
    bound_s = time.perf_counter() - t0
    return {
        "layout": layout.name,
        "cells": layout.n_cells,
        "planner": planner,
        "agents": BIG_AGENTS,
        "steps": len(plan),
        "plan_ms_mean": float(p.mean()),
        "plan_ms_median": float(np.median(p)),
        "plan_ms_p95": float(np.percentile(p, 95)),
        "plan_ms_max": float(p.max()),
        "env_step_ms_mean": float(s.mean()),
        "env_step_ms_max": float(s.max()),
        "env_setup_s": setup_s,
        "deliveries": float(m["deliveries"][0]),
        "collisions": float(m["collisions"][0]),
        "overridden": float(m["overridden_actions"][0]),
        "bound": bound.deliveries,
        "bound_s": bound_s,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--layouts", nargs="*", default=["small", "large"])
    parser.add_argument("--planners", nargs="*", default=list(planner_names()))
    parser.add_argument("--big-planners", nargs="*", default=["pibt", "greedy"])
    parser.add_argument("--big-steps", type=int, default=500)
    parser.add_argument("--json", help="write all results here")
    args = parser.parse_args()
    info = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu_count": os.cpu_count(),
        "load_average_start": os.getloadavg(),
    }
    layouts = []
    for layout in args.layouts:
        bound = throughput_bound(layout)
        rows = [run_layout(layout, p, args.seeds) for p in args.planners]
        layouts.append({"layout": layout, "bound": bound.to_dict(), "planners": rows})
    big = [run_big(p, args.big_steps, big_layout()) for p in args.big_planners]
    info["load_average_end"] = os.getloadavg()

    print(f"machine: {info}")
    print(
        f"\n{args.seeds} episodes of 500 steps per planner (seeds 0..{args.seeds - 1}); "
        "deliveries per episode, mean ± 95 % CI (Student t)\n"
    )
    print(
        "| layout | planner | deliveries | % of bound | avg path | path optimality | "
        "plan ms / warehouse step |"
    )
    print("|---|---|---|---|---|---|---|")
    for entry in layouts:
        b = entry["bound"]
        for r in entry["planners"]:
            share = 100 * r["deliveries_mean"] / b["deliveries"]
            print(
                f"| {entry['layout']} | {r['planner']} | {r['deliveries_mean']:.1f} ± "
                f"{r['deliveries_ci95']:.1f} | {share:.0f} "
                f"% | {r['avg_path_length']:.2f} | {r['path_optimality']:.3f} | "
                f"{r['plan_ms_per_env_step']:.3f} |"
            )
        print(
            f"| {entry['layout']} | **bound** | {b['deliveries']:.1f} ({b['binding']} bind) | "
            f"100 % | | | |"
        )
    if big:
        print(
            f"\n{big[0]['layout']}: {big[0]['cells']} cells, {BIG_AGENTS} AGVs, one "
            f"episode of {big[0]['steps']} steps\n"
        )
        print(
            "| planner | plan ms / step: mean | median | p95 | max | env step ms (mean / "
            "max) | deliveries | bound |"
        )
        print("|---|---|---|---|---|---|---|---|")
        for r in big:
            print(
                f"| {r['planner']} | {r['plan_ms_mean']:.1f} | {r['plan_ms_median']:.1f} | "
                f"{r['plan_ms_p95']:.1f} | {r['plan_ms_max']:.1f} | "
                f"{r['env_step_ms_mean']:.1f} / {r['env_step_ms_max']:.1f} | "
                f"{r['deliveries']:.0f} | {r['bound']:.0f} |"
            )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"machine": info, "layouts": layouts, "big": big}, fh, indent=2)


if __name__ == "__main__":
    main()
