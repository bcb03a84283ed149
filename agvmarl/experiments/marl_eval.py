"""Runs in the raw-data layout of marl-eval (instadeepai/marl-eval), the JSON its
``data_process_pipeline`` reads, so its rliable-based plots and tables apply to our runs::

    {"agvmarl": {LAYOUT: {ALGO: {"run_SEED": {
        "step_0": {"step_count": ENV_STEPS, METRIC: [per-episode values], ...},
        ...
        "step_K": {...},
        "absolute_metrics": {METRIC: [values], ...}}}}}}

* environment ``agvmarl``, one task per layout, one algorithm per learner, one run per seed;
  ``step_k`` is the k-th evaluation, ``step_count`` its environment steps (its training step
  where a run did not record them);
* the metrics are the columns of ``metrics.csv`` after the bookkeeping (the SPEC §7 scalars
  for our warehouse); a metric's list holds the evaluation's episodes from ``episodes.csv``,
  or, for an evaluation it does not have (the runs kept in docs/results have only
  ``metrics.csv``), the evaluation's mean as a list of one value. Undefined values
  (``avg_path_length`` of an episode that finished no leg) are left out of a list, so a
  list's mean is the mean in ``metrics.csv``, and a list may be empty;
* ``absolute_metrics`` are the values behind a run's final performance in our tables: its
  last ``final_window`` evaluations, pooled (not marl-eval's absolute metric, the best
  policy evaluated again on ten times the episodes).

Planner runs are left out: marl-eval needs the same evaluation steps for every algorithm of
a task, and a planner is evaluated once. So are unfinished runs and runs without
evaluations, as in the tables.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agvmarl import rundir
from agvmarl.experiments.runs import Run

ENV_NAME = "agvmarl"
FILE_NAME = "marl_eval.json"


def _finite(values: np.ndarray) -> list[float]:
    return [float(v) for v in values if math.isfinite(v)]


def run_data(run: Run, final_window: int = 5) -> tuple[dict[str, Any], bool]:
    """One run in marl-eval's layout (the module docstring), and whether its lists hold
    per-episode values (from ``episodes.csv``) rather than per-evaluation means."""
    metrics = [m for m in run.metrics if m not in rundir.BOOKKEEPING_COLUMNS]
    path = rundir.files(run.path).episodes
    episodes = rundir.read_episodes(path) if path.is_file() else {}
    steps = run.metrics["training_step"]
    env_steps = run.metrics.get("env_steps", np.full(steps.size, math.nan))
    out: dict[str, Any] = {}
    values: list[dict[str, list[float]]] = []
    per_episode = True
    for k, step in enumerate(steps):
        rows = episodes["training_step"] == step if episodes else np.zeros(0, dtype=bool)
        if rows.any() and all(m in episodes for m in metrics):
            at = {m: _finite(episodes[m][rows]) for m in metrics}
        else:  # no episodes kept of this evaluation: its mean
            at = {m: _finite(run.metrics[m][k : k + 1]) for m in metrics}
            per_episode = False
        values.append(at)
        count = env_steps[k] if math.isfinite(env_steps[k]) else step
        out[f"step_{k}"] = {"step_count": int(count), **at}
    tail = values[-final_window:]
    out["absolute_metrics"] = {m: [v for at in tail for v in at[m]] for m in metrics}
    return out, per_episode


def marl_eval_data(
    runs: Sequence[Run], final_window: int = 5
) -> tuple[dict[str, Any], list[Run], list[Run]]:
    """``(data, per_episode, per_evaluation)``: the finished learner runs with evaluations in
    marl-eval's layout, and which of them gave per-episode values and which only means."""
    tasks: dict[str, Any] = {}
    episodes: list[Run] = []
    means: list[Run] = []
    for i, run in enumerate(runs):
        if run.is_planner or run.unfinished or not run.n_evals:
            continue
        data, per_episode = run_data(run, final_window)
        name = f"run_{run.seed if run.seed is not None else i}"
        tasks.setdefault(run.layout, {}).setdefault(run.algo, {})[name] = data
        (episodes if per_episode else means).append(run)
    return {ENV_NAME: tasks}, episodes, means


def write_marl_eval(
    runs: Sequence[Run], tables_dir: str | Path, final_window: int = 5
) -> tuple[Path, list[Run], list[Run]]:
    """Write ``marl_eval.json`` into ``tables_dir`` (strict JSON: no NaN); returns its path
    and the runs given per episode and per evaluation (see :func:`marl_eval_data`)."""
    data, episodes, means = marl_eval_data(runs, final_window)
    path = Path(tables_dir) / FILE_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(data, separators=(",", ":"), allow_nan=False)  # compact: MBs otherwise
    rundir.write_text_atomic(path, text + "\n")
    return path, episodes, means
