"""Synthetic run directories: made-up learning curves in the run-directory format.

For tests and for trying the plotting and report pipeline (``agvmarl sweep --synthetic``)
before any learner exists. Every config written here has ``synthetic: true``, and the report
says so in a banner; nothing here is a result.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agvmarl import rundir
from agvmarl.experiments.runs import PAPER_LEARNERS

# How well each made-up algorithm ends up (fraction of the way from random to good), so the
# curves look like the paper's ordering; unknown names get a middling value.
_QUALITY = dict(zip(PAPER_LEARNERS, (0.95, 0.8, 0.7, 0.45), strict=True))


def _curve(algo: str, layout: str, seed: int, steps: np.ndarray, total: int) -> dict[str, Any]:
    rng = np.random.default_rng(zlib.crc32(f"{algo}|{layout}|{seed}".encode()))
    q = _QUALITY.get(algo, 0.6)
    scale = 1.6 if layout == "large" else 1.0
    progress = 1.0 - np.exp(-4.0 * steps / max(total, 1))
    noise = 1.0 + (1.0 - q) * 2.0
    reward = scale * (-40 + 170 * q * progress) + rng.normal(0, 6 * noise, steps.size)
    deliveries = np.maximum(
        0, scale * (4 + 40 * q * progress) + rng.normal(0, 2 * noise, steps.size)
    )
    path = 40 - 18 * q * progress + rng.normal(0, 1.5 * noise, steps.size)
    return {
        "episode_reward": reward,
        "deliveries": np.round(deliveries),
        "avg_path_length": path,
        "path_optimality": path / 12.0,
        "idle_fraction": np.clip(0.5 - 0.3 * q * progress, 0, 1),
        "overridden_actions": np.zeros(steps.size),
        "collisions": np.zeros(steps.size),
    }


def write_synthetic_run(
    run_dir: str | Path,
    algo: str,
    layout: str,
    seed: int,
    total_steps: int = 2000,
    eval_every: int = 100,
    stop_after: int | None = None,
    extra_config: Mapping[str, Any] | None = None,
) -> str:
    """Write (or continue) a synthetic run; returns its final state.

    Continues after the last ``training_step`` already in ``metrics.csv``, like a resumed
    run. ``stop_after``: write at most that many new evaluation rows, then mark the run
    ``interrupted`` (to test resuming). Planner algos (``planner:NAME``) get one row.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    planner = algo.startswith("planner:")
    config: dict[str, Any] = {"layout": layout, "seed": int(seed), "synthetic": True}
    if planner:
        config["planner"] = algo.split(":", 1)[1]
    else:
        config.update(algo=algo, total_steps=total_steps, eval_every=eval_every)
    config.update(extra_config or {})
    rundir.write_config(run_dir, config)
    metrics_path = rundir.files(run_dir).metrics
    done = -1
    if metrics_path.is_file():
        done_steps = rundir.read_metrics(metrics_path).get("training_step", np.empty(0))
        done = int(done_steps.max()) if done_steps.size else -1
    status = rundir.read_status(run_dir)
    resumed = int(status.get("resumed", 0)) + (1 if done >= 0 else 0)
    all_steps = np.array([0]) if planner else np.arange(0, total_steps + 1, eval_every)
    if planner:
        # A planner is evaluated once: one row of constant, decent values.
        q = 0.9 if algo.endswith("pibt") else 0.75
        curve = _curve(f"planner-{q}", layout, seed, np.array([total_steps]), total_steps)
        scale = 1.6 if layout == "large" else 1.0
        curve.update(
            episode_reward=np.array([scale * (-40 + 170 * q)]),
            deliveries=np.array([round(scale * (4 + 40 * q))]),
            avg_path_length=np.array([40 - 18 * q]),
        )
    else:
        curve = _curve(algo, layout, seed, all_steps, total_steps)
    todo = np.flatnonzero(all_steps > done)
    state = "finished"
    if stop_after is not None and todo.size > stop_after:
        todo, state = todo[:stop_after], "interrupted"
    rows = []
    for i in todo:
        step = int(all_steps[i])
        row = {"training_step": step, "env_steps": step * 8, "wall_time_s": step * 0.01}
        rows.append({**row, **{k: float(v[i]) for k, v in curve.items()}})
    rundir.append_metrics(run_dir, rundir.METRIC_COLUMNS, rows)
    rundir.write_status(run_dir, {"state": state, "resumed": resumed, "updated": time.time()})
    return state


def synthetic_run_fn(spec: Any) -> str:
    """A sweep ``run_fn`` that writes synthetic runs instead of training.

    Reads ``total_steps``, ``eval_every`` and ``stop_after`` from the spec's ``--set``
    overrides when given (``stop_after`` interrupts the run, to exercise resuming).
    """
    from agvmarl.config import parse_override

    opts: dict[str, Any] = dict(parse_override(o) for o in getattr(spec, "overrides", ()))
    return write_synthetic_run(
        spec.run_dir,
        spec.algo,
        spec.layout,
        spec.seed,
        total_steps=int(opts.get("total_steps", 2000)),
        eval_every=int(opts.get("eval_every", 100)),
        stop_after=opts.get("stop_after"),
        extra_config={"preset": spec.preset} if getattr(spec, "preset", None) else None,
    )


def make_results(
    root: str | Path, algos: Sequence[str], layouts: Sequence[str], seeds: int, **kwargs: Any
) -> Path:
    """A whole synthetic results directory in the sweep's layout; returns ``root``."""
    root = Path(root)
    for layout in layouts:
        for algo in algos:
            for seed in range(seeds):
                write_synthetic_run(
                    root / "runs" / layout / algo / f"seed{seed}", algo, layout, seed, **kwargs
                )
    return root
