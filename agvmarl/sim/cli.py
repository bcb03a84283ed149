"""``agvmarl simulate`` (a simple policy's metrics) and ``agvmarl layout`` (show, generate)."""

from __future__ import annotations

import argparse
import json

from agvmarl.cli import add_overrides_argument, seed_type
from agvmarl.errors import ConfigError
from agvmarl.sim.config import registry_help, warehouse_config_from_overrides
from agvmarl.sim.episodes import RandomPolicy, evaluate
from agvmarl.sim.layout import Layout, generate_layout, load_layout


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="run random valid actions and print SPEC §7 metrics")
    p.add_argument("--layout", default="small", help="built-in name or layout file")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--seed", type=seed_type, default=0)
    add_overrides_argument(
        p, f"warehouse option, e.g. --set pick_steps=5 or --set reward=delivery ({registry_help()})"
    )
    p.add_argument("--json", action="store_true", help="print per-episode metrics as JSON")
    p.set_defaults(func=run)

    lp = sub.add_parser("layout", help="show a layout, or generate a new one as a text file")
    lsub = lp.add_subparsers(dest="layout_command", metavar="show|generate", required=True)
    show = lsub.add_parser("show", help="print a layout and what it holds")
    show.add_argument("layout", help="built-in name or layout file")
    show.set_defaults(func=run_show)
    gen = lsub.add_parser(
        "generate",
        help="a Kiva-style grid of shelf blocks (agvmarl.sim.layout.generate_layout)",
    )
    gen.add_argument("--block-rows", type=int, default=3)
    gen.add_argument("--block-cols", type=int, default=3)
    gen.add_argument("--block-height", type=int, default=2)
    gen.add_argument("--block-width", type=int, default=2)
    gen.add_argument("--stations", type=int, default=2, help="picking stations")
    gen.add_argument("--chargers", type=int, default=4, help="charging cells = number of AGVs")
    gen.add_argument("--empty-fraction", type=float, default=0.15, help="storage without shelf")
    gen.add_argument("--seed", type=seed_type, default=0, help="which storage cells start empty")
    gen.add_argument("--out", default=None, help="write the layout here (default: print it)")
    gen.set_defaults(func=run_generate)


def run(args: argparse.Namespace) -> int:
    config = warehouse_config_from_overrides(args.overrides)
    if args.episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {args.episodes}")
    # The policy's draws depend on each episode's own seed: the same seed, the same episode.
    results = evaluate(RandomPolicy(), args.layout, args.episodes, args.seed, config)
    if args.json:
        print(json.dumps({"episodes": results.episodes, "mean": results.mean}, indent=2))
    else:
        print(f"random valid policy on {args.layout}, {args.episodes} episodes:")
        for key, value in results.mean.items():
            print(f"  {key:20s} {value:10.3f}")
    return 0


def describe(layout: Layout) -> str:
    """One line of what a layout holds."""
    storage = int(layout.storage_cells.size)
    return (
        f"{layout.name}: {layout.rows}x{layout.cols} cells, {layout.n_chargers} AGVs "
        f"(chargers), {layout.n_stations} picking stations, {storage} storage cells "
        f"({int(layout.shelf_cells.size)} with a shelf)"
    )


def run_show(args: argparse.Namespace) -> int:
    layout = load_layout(args.layout)
    print(layout.to_text(), end="")
    print(describe(layout))
    return 0


def run_generate(args: argparse.Namespace) -> int:
    layout = generate_layout(
        block_rows=args.block_rows,
        block_cols=args.block_cols,
        block_height=args.block_height,
        block_width=args.block_width,
        stations=args.stations,
        chargers=args.chargers,
        empty_fraction=args.empty_fraction,
        seed=args.seed,
    )
    if args.out is None:
        print(layout.to_text(), end="")
        return 0
    with open(args.out, "w") as fh:
        fh.write(layout.to_text())
    print(f"wrote {args.out}: {describe(layout).split(': ', 1)[1]}")
    return 0
