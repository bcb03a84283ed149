"""Learning curves of learner runs next to a uniformly random valid policy.

    python benchmarks/plot_learning_curve.py RUN [RUN ...] --out curve.png
        [--labels A B ...] [--smooth 5] [--random-episodes 20]

Plots the three metrics of the paper (deliveries, episode reward, average path length) from
each run's ``metrics.csv`` against training steps; the random policy's mean (over
``--random-episodes`` episodes on the first run's layout) is a dashed line.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from agvmarl.sim.config import WarehouseConfig  # noqa: E402
from agvmarl.sim.episodes import RandomPolicy, evaluate  # noqa: E402

METRICS = (
    ("deliveries", "deliveries / episode"),
    ("episode_reward", "episode reward"),
    ("avg_path_length", "average path length"),
)


def read(run: Path) -> dict[str, np.ndarray]:
    with (run / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def smooth(y: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return y
    kernel = np.ones(n) / n
    pad = np.concatenate([np.full(n - 1, y[0]), y])
    return np.convolve(pad, kernel, mode="valid")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--labels", nargs="*", default=None, help="one label per run")
    ap.add_argument("--smooth", type=int, default=5, help="moving average over N evaluations")
    ap.add_argument("--random-episodes", type=int, default=20)
    args = ap.parse_args()
    labels = args.labels or [r.name for r in args.runs]
    cfg = yaml.safe_load((args.runs[0] / "config.yaml").read_text())
    env = WarehouseConfig(**cfg.get("env", {}))
    rnd = evaluate(
        RandomPolicy(0), cfg["layout"], args.random_episodes, seed=99_000, config=env
    ).mean
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for run, label in zip(args.runs, labels, strict=True):
        m = read(run)
        for ax, (key, _) in zip(axes, METRICS, strict=True):
            ax.plot(m["training_step"], smooth(m[key], args.smooth), label=label)
    for ax, (key, title) in zip(axes, METRICS, strict=True):
        ax.axhline(rnd[key], color="gray", ls="--", label="random valid policy")
        ax.set_xlabel("training step")
        ax.set_title(f"{title} ({cfg['layout']})")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}; random policy: " + ", ".join(f"{k} {rnd[k]:.2f}" for k, _ in METRICS))


if __name__ == "__main__":
    main()
