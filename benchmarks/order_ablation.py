"""Deliveries under each commit order (docs/simulator.md "Commit orders"): planners in their
own order and in the warehouse's, learned runs under every entry of ``ORDERS``.

    python benchmarks/order_ablation.py --layout small --episodes 50 \
        --runs results/long/mlr-small-s0-2M --out benchmarks/results/order-ablation-small.csv

A planner passes its own leaders-first order to ``step()``; "warehouse order" drops it, so
its moves are executed in the warehouse's order (``random``: overridden where an AGV's turn
comes before its leader's). A learned run only scores actions, so the warehouse's
``agent_order`` is its order. Episodes use seeds ``--seed`` … ``--seed + episodes - 1``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
from rows import write_rows  # benchmarks/rows.py

from agvmarl.experiments.sources import resolve
from agvmarl.sim.episodes import evaluate
from agvmarl.sim.order import ORDERS


class WarehouseOrder:
    """A planner whose order is dropped: its moves run in the warehouse's commit order."""

    def __init__(self, planner: Any) -> None:
        self.planner = planner
        self.name = planner.name

    def reset(self, env: Any) -> None:
        self.planner.reset(env)

    def act(self, env: Any) -> tuple[np.ndarray, None]:
        actions, _ = self.planner.act(env)
        return actions, None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--layout", default="small")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=10_000)
    p.add_argument("--planners", default="whca,pibt", help="comma-separated ('' for none)")
    p.add_argument("--runs", nargs="*", default=[], help="learner run directories")
    p.add_argument("--out", type=Path, required=True, help="CSV to write")
    args = p.parse_args()
    rows = []

    def measure(label: str, policy: Any, layout: Any, config: Any, order: str) -> None:
        cfg = dataclasses.replace(config, agent_order=order)
        result = evaluate(policy, layout, episodes=args.episodes, seed=args.seed, config=cfg)
        d = np.array([e["deliveries"] for e in result.episodes])
        half = 1.96 * d.std(ddof=1) / np.sqrt(d.size)
        rows.append(
            {
                "controller": label,
                "agent_order": order,
                "deliveries": round(float(d.mean()), 2),
                "ci95": round(float(half), 2),
                "min": float(d.min()),
                "avg_path_length": round(
                    float(np.mean([e["avg_path_length"] for e in result.episodes])), 3
                ),
            }
        )
        print(rows[-1], flush=True)

    for name in filter(None, args.planners.split(",")):
        src = resolve(f"planner:{name}", args.layout)
        measure(f"planner:{name} (own order)", src.policy, src.layout, src.config, "random")
        for order in ORDERS:
            measure(f"planner:{name}", WarehouseOrder(src.policy), src.layout, src.config, order)
    for run in args.runs:
        src = resolve(run, args.layout)
        for order in ORDERS:
            measure(run, src.policy, src.layout, src.config, order)
    write_rows(args.out, rows)


if __name__ == "__main__":
    main()
