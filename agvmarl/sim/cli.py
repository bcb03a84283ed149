"""``agvmarl simulate``: run a simple policy in the warehouse and print the metrics."""

from __future__ import annotations

import argparse
import json

from agvmarl.cli import add_overrides_argument
from agvmarl.policy import RandomPolicy, run_episodes
from agvmarl.sim.config import warehouse_config_from_overrides


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="run random valid actions and print SPEC §7 metrics")
    p.add_argument("--layout", default="small", help="built-in name or layout file")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    add_overrides_argument(p, "warehouse option, e.g. --set pick_steps=5")
    p.add_argument("--json", action="store_true", help="print per-episode metrics as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = warehouse_config_from_overrides(args.overrides)
    results = run_episodes(RandomPolicy(args.seed), args.layout, args.episodes, args.seed, config)
    if args.json:
        print(json.dumps({"episodes": results.episodes, "mean": results.mean()}, indent=2))
    else:
        print(f"random valid policy on {args.layout}, {args.episodes} episodes:")
        for key, value in results.mean().items():
            print(f"  {key:20s} {value:10.3f}")
    return 0
