"""What each finished learner run of a results directory cost, as a Markdown table.

    python benchmarks/run_costs.py docs/results [--csv out.csv]

Reads only the run directories' ``status.json`` (written by ``agvmarl train``): wall time,
CPU time, seconds per training step (wall, and the main thread's CPU), env steps per second,
the simulator's share of wall and CPU time, replay bytes per episode and the last
evaluation's deliveries. Planner runs are left out. The machine and its load are not in the
files: say them next to the table.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from agvmarl.experiments.runs import find_runs

COLUMNS = (
    ("layout", "layout"),
    ("algo", "algo"),
    ("seed", "seed"),
    ("wall_min", "wall (min)"),
    ("cpu_min", "CPU (min)"),
    ("s_per_step", "s / training step"),
    ("update_cpu_s", "update CPU s / step"),
    ("env_steps_per_s", "env-steps / s"),
    ("sim_wall", "simulator share (wall)"),
    ("sim_cpu", "simulator share (CPU)"),
    ("replay_kb", "replay KB / episode"),
    ("deliveries", "deliveries (last eval)"),
)


def rows(results: Path) -> list[dict[str, object]]:
    out = []
    for run in find_runs(results):
        s = run.status
        if run.is_planner or s.get("state") != "finished":
            continue
        main = s.get("main_thread_cpu_s", {})
        out.append(
            {
                "layout": run.layout,
                "algo": run.algo,
                "seed": run.seed,
                "wall_min": round(s["wall_time_s"] / 60, 1),
                "cpu_min": round(s["cpu_time_s"] / 60, 1),
                "s_per_step": round(s["seconds_per_training_step"], 3),
                "update_cpu_s": round(main.get("update_per_training_step", float("nan")), 3),
                "env_steps_per_s": s["env_steps_per_s"],
                "sim_wall": f"{100 * s['sim_fraction']:.1f} %",
                "sim_cpu": f"{100 * main.get('sim_fraction', float('nan')):.1f} %",
                # On-policy (PPO) runs keep no replay buffer.
                "replay_kb": round(s.get("replay_bytes_per_episode", 0) / 1000),
                "deliveries": s.get("last_eval", {}).get("deliveries"),
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", type=Path)
    parser.add_argument("--csv", type=Path, default=None)
    args = parser.parse_args(argv)
    table = rows(args.results)
    if not table:
        print(f"{args.results}: no finished learner runs", file=sys.stderr)
        return 1
    print("| " + " | ".join(label for _, label in COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    for row in table:
        print("| " + " | ".join(str(row[key]) for key, _ in COLUMNS) + " |")
    if args.csv:
        with args.csv.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, [key for key, _ in COLUMNS])
            writer.writeheader()
            writer.writerows(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
