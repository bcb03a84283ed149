"""Final models of a grid's runs on the same held-out episodes, greedy and with
``--unstick-after`` (docs/learners.md), next to the planners on those episodes.

    python benchmarks/final_models_eval.py --layout small --episodes 50 --unstick-after 2 \
        --out benchmarks/results/final-models-small.csv RUN_DIR ...

Each run's last saved network (``checkpoints/model.pt``) plays episodes of seeds ``--seed``
… ``--seed + episodes - 1`` (the planners': ``planner:whca`` and ``planner:pibt`` in their
own order), so the rows are paired episode by episode.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from rows import write_rows  # benchmarks/rows.py

from agvmarl.experiments.sources import resolve
from agvmarl.learn.api import load_run
from agvmarl.sim.episodes import evaluate


def summary(label: str, mode: str, deliveries: np.ndarray) -> dict[str, object]:
    half = 1.96 * deliveries.std(ddof=1) / np.sqrt(deliveries.size)
    return {
        "controller": label,
        "mode": mode,
        "episodes": deliveries.size,
        "deliveries": round(float(deliveries.mean()), 2),
        "ci95": round(float(half), 2),
        "min": float(deliveries.min()),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("runs", nargs="+", help="learner run directories")
    p.add_argument("--layout", default="small")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=10_000)
    p.add_argument("--unstick-after", type=int, default=2)
    p.add_argument("--planners", default="whca,pibt")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    rows = []
    for name in filter(None, args.planners.split(",")):
        src = resolve(f"planner:{name}", args.layout)
        result = evaluate(src.policy, src.layout, args.episodes, args.seed, src.config)
        rows.append(summary(f"planner:{name}", "own order", np.array(
            [e["deliveries"] for e in result.episodes])))  # fmt: skip
        print(rows[-1], flush=True)
    for run_dir in args.runs:
        run = load_run(run_dir)
        for mode, k in (("greedy", 0), (f"unstick-after {args.unstick_after}", args.unstick_after)):
            result = run.evaluate(args.episodes, seed=args.seed, unstick_after=k)
            d = np.array([e["deliveries"] for e in result.episodes])
            rows.append(summary(str(run_dir), mode, d))
            print(rows[-1], flush=True)
    write_rows(args.out, rows)


if __name__ == "__main__":
    main()
