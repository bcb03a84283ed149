"""Run directories: their files, metric columns, seeds and states, in one place.

A run directory holds one learner or planner run::

    RUN/config.yaml            the run's config: a learner's resolved TrainConfig, or a
                               planner's ``planner``, ``planner_options``, ``layout``, ``seed``,
                               ``episodes``, ``episode_seeds`` and warehouse options (``env``)
    RUN/metrics.csv            training_step, env_steps, wall_time_s, then the metrics (each the
                               mean over one evaluation's episodes); one row per evaluation
    RUN/status.json            state (see STATES), counters, timings
    RUN/episodes.csv           planners: the metrics of every episode, with its seed
    RUN/tb/                    learners: TensorBoard scalars
    RUN/checkpoints/model.pt   learners: the networks, their shapes and config (small)
    RUN/checkpoints/last.pt    learners: everything to continue training exactly (--resume)

Learners, planners and the experiment layer all read and write run directories through this
module. It needs only the simulator's metric names, so every layer may import it.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from agvmarl.config import load_yaml_mapping
from agvmarl.errors import AgvmarlError
from agvmarl.sim.core import SCALAR_METRICS

# ---------------------------------------------------------------------------------- files
CONFIG_FILE = "config.yaml"
METRICS_FILE = "metrics.csv"
STATUS_FILE = "status.json"
EPISODES_FILE = "episodes.csv"
TENSORBOARD_DIR = "tb"
CHECKPOINT_DIR = "checkpoints"
MODEL_FILE = "model.pt"
LAST_FILE = "last.pt"
# What of a run directory is kept in a repository (agvmarl collect): small text files.
KEPT_FILES = (CONFIG_FILE, METRICS_FILE, STATUS_FILE)


@dataclass(frozen=True)
class RunFiles:
    """The paths of one run directory's files (see the module docstring)."""

    root: Path

    @property
    def config(self) -> Path:
        return self.root / CONFIG_FILE

    @property
    def metrics(self) -> Path:
        return self.root / METRICS_FILE

    @property
    def status(self) -> Path:
        return self.root / STATUS_FILE

    @property
    def episodes(self) -> Path:
        return self.root / EPISODES_FILE

    @property
    def tensorboard(self) -> Path:
        return self.root / TENSORBOARD_DIR

    @property
    def checkpoints(self) -> Path:
        return self.root / CHECKPOINT_DIR

    @property
    def model(self) -> Path:
        return self.root / CHECKPOINT_DIR / MODEL_FILE

    @property
    def last(self) -> Path:
        return self.root / CHECKPOINT_DIR / LAST_FILE


def files(run_dir: str | Path) -> RunFiles:
    """The paths of the files of ``run_dir`` (nothing is read or created)."""
    return RunFiles(Path(run_dir))


# ------------------------------------------------------------------------------- metrics
# The first columns of every metrics.csv: where in training each evaluation was made.
BOOKKEEPING_COLUMNS = ("training_step", "env_steps", "wall_time_s")
# The columns of a warehouse run's metrics.csv: the bookkeeping, then the SPEC §7 scalars.
# (A learner on another environment has that environment's metrics after the bookkeeping.)
METRIC_COLUMNS = (*BOOKKEEPING_COLUMNS, *SCALAR_METRICS)


def _cell(value: Any, digits: int | None) -> str:
    if isinstance(value, float):  # NumPy's too: str() of a Python float is its shortest repr
        value = float(value)
        return (
            "nan" if math.isnan(value) else str(value if digits is None else round(value, digits))
        )
    return str(value)


def append_metrics(
    run_dir: str | Path,
    columns: Sequence[str],
    rows: Iterable[Mapping[str, Any]],
    digits: int | None = None,
) -> None:
    """Append ``rows`` to ``metrics.csv`` (writing the header ``columns`` first if the file
    is missing or empty). A column a row lacks is NaN; floats are written in full, or
    rounded to ``digits`` decimals."""
    path = files(run_dir).metrics
    new = not path.is_file() or path.stat().st_size == 0
    with path.open("a", newline="") as fh:
        writer = csv.writer(fh)
        if new:
            writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(k, math.nan), digits) for k in columns])


def write_metrics(
    run_dir: str | Path,
    columns: Sequence[str],
    rows: Iterable[Mapping[str, Any]],
    digits: int | None = None,
) -> None:
    """Write ``metrics.csv`` anew with ``rows`` (see :func:`append_metrics`)."""
    files(run_dir).metrics.unlink(missing_ok=True)
    append_metrics(run_dir, columns, rows, digits)


def truncate_metrics(run_dir: str | Path, last_step: int) -> None:
    """Drop the rows of ``metrics.csv`` after training step ``last_step`` (a resumed run
    recomputes them from its checkpoint)."""
    path = files(run_dir).metrics
    if not path.exists():
        return
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) <= last_step]
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(keep)


def _to_float(text: str) -> float:
    """A metrics cell as a float: empty is NaN; ValueError if it is not a number."""
    text = text.strip()
    return float(text) if text else math.nan


def read_metrics(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a ``metrics.csv`` as float arrays (empty cells and ``nan`` become NaN; any
    other cell that is not a number is an AgvmarlError naming its line and column).

    Rows are sorted by ``training_step`` and a repeated step keeps its last row, so a run that
    was resumed and re-evaluated a step does not count it twice.
    """
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None:
                return {}
            if "training_step" not in reader.fieldnames:
                raise AgvmarlError(f"{path}: no training_step column")
            rows = list(reader)
    except OSError as exc:
        raise AgvmarlError(f"{path}: cannot read ({exc.strerror})") from exc
    except (UnicodeDecodeError, csv.Error) as exc:
        raise AgvmarlError(f"{path}: not a text CSV file ({type(exc).__name__})") from None
    columns: dict[str, np.ndarray] = {}
    for name in reader.fieldnames:
        values = np.empty(len(rows))
        for i, row in enumerate(rows):
            cell = row.get(name) or ""
            try:
                values[i] = _to_float(cell)
            except ValueError:
                raise AgvmarlError(
                    f"{path}: line {i + 2}, column {name}: {cell!r} is not a number"
                ) from None
        columns[name] = values
    steps = columns["training_step"]
    keep = np.isfinite(steps)
    if not keep.all():
        columns = {k: v[keep] for k, v in columns.items()}
        steps = columns["training_step"]
    # Last occurrence of each step wins; then sort by step.
    _, last_rev = np.unique(steps[::-1], return_index=True)
    idx = np.sort(steps.size - 1 - last_rev)
    idx = idx[np.argsort(steps[idx], kind="stable")]
    return {k: v[idx] for k, v in columns.items()}


def write_episodes(
    run_dir: str | Path, first_seed: int, episodes: Sequence[Mapping[str, float]]
) -> None:
    """Write ``episodes.csv``: episode index, its seed (``first_seed + index``) and its SPEC
    §7 metrics, one row per episode."""
    with files(run_dir).episodes.open("w", newline="") as fh:
        fields = ["episode", "seed", *SCALAR_METRICS]
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for i, ep in enumerate(episodes):
            writer.writerow({"episode": i, "seed": first_seed + i, **ep})


# --------------------------------------------------------------------------------- status
# The states a run's status.json names.
STATES = {
    "running": "training now, or died without saying so",
    "interrupted": "stopped (Ctrl-C, SIGTERM, an error) after checkpointing; can be resumed",
    "finished": "done: its last evaluations are final performance",
}
# What read_status reports for a status.json that is there but damaged.
UNREADABLE = "unreadable"
# States whose last evaluations are not final performance.
UNFINISHED_STATES = ("running", "interrupted", UNREADABLE)


def read_status(run_dir: str | Path) -> dict[str, Any]:
    """``status.json`` of a run directory; ``{}`` if it is missing.

    One that is there but cannot be read, or is not a JSON object, reads as
    ``{"state": "unreadable", "problem": "<path>: <why>"}``: such a run may or may not have
    finished, so it is left out of tables (and named) rather than taken as final. Trainers
    write the file atomically, so this is damage, not a run caught mid-write.
    """
    path = files(run_dir).status
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
    except (UnicodeDecodeError, ValueError):
        why = "not valid JSON"
    else:
        if isinstance(data, dict):
            return data
        why = f"not a JSON object ({type(data).__name__})"
    return {"state": UNREADABLE, "problem": f"{path}: {why}"}


def write_status(run_dir: str | Path, status: Mapping[str, Any]) -> None:
    """Write ``status.json`` atomically: a reader (a sweep, a report) never sees half a file.
    ``status["state"]`` must be one of :data:`STATES`."""
    if status.get("state") not in STATES:
        raise ValueError(f"status state must be one of {', '.join(STATES)}: {status!r}")
    path = files(run_dir).status
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(status, indent=2) + "\n")
    os.replace(tmp, path)


# --------------------------------------------------------------------------------- config
def read_config(run_dir: str | Path) -> dict[str, Any]:
    """``config.yaml`` of a run directory; AgvmarlError if it is missing or not a mapping."""
    path = files(run_dir).config
    if not path.is_file():
        raise AgvmarlError(f"{run_dir}: not a run directory (no config.yaml)")
    return load_yaml_mapping(path)


def config_text(config: Mapping[str, Any]) -> str:
    """The YAML text of ``config.yaml`` for ``config`` (keys in the order given)."""
    return yaml.safe_dump(dict(config), sort_keys=False)


def write_config(run_dir: str | Path, config: Mapping[str, Any]) -> None:
    """Write ``config.yaml`` (:func:`config_text`) into ``run_dir``, creating it."""
    root = Path(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    files(root).config.write_text(config_text(config))


# ---------------------------------------------------------------------------------- seeds
# A learner run's seed: its episode seeds are seed * SEED_STRIDE + k, which must stay within
# int64 (agvmarl.config.MAX_SEED).
MAX_RUN_SEED = 2**31 - 1
# Learner run seed K plays the episodes K·10⁷ + k: training episode k at k, evaluation k
# (eval_episodes per evaluation, counted over the run) at EVAL_OFFSET + k, so no two runs and
# no training and evaluation episode share a seed.
SEED_STRIDE = 10_000_000
EVAL_OFFSET = 5_000_000
# First evaluation index of a trained run's own evaluate() (agvmarl eval): past every
# evaluation made during training.
FINAL_EVAL_EPISODE = 4_000_000
# First episode seed of heat maps, replays and transfer tables: above the episodes that
# learner runs of seed 0 … 98 train and evaluate on (docs/learners.md), so a trained run is
# shown episodes it has never seen, every run the same.
HELD_OUT_SEED = 999_000_000


def train_seeds(run_seed: int, first_episode: int, count: int) -> list[int]:
    """Environment seeds of training episodes ``first_episode .. first_episode+count-1``."""
    base = run_seed * SEED_STRIDE + first_episode
    return [base + i for i in range(count)]


def eval_seeds(run_seed: int, first_episode: int, count: int) -> list[int]:
    """Environment seeds of evaluation episodes (never used for training)."""
    base = run_seed * SEED_STRIDE + EVAL_OFFSET + first_episode
    return [base + i for i in range(count)]


def first_episode_seed(run_seed: int, episodes: int) -> int:
    """Environment seed of a planner run's first episode: runs ``K`` play the disjoint blocks
    ``K*episodes … K*episodes+episodes-1``, so their spread is a spread over episodes."""
    return run_seed * episodes


__all__ = [
    "BOOKKEEPING_COLUMNS",
    "CHECKPOINT_DIR",
    "CONFIG_FILE",
    "EPISODES_FILE",
    "EVAL_OFFSET",
    "FINAL_EVAL_EPISODE",
    "HELD_OUT_SEED",
    "KEPT_FILES",
    "LAST_FILE",
    "MAX_RUN_SEED",
    "METRICS_FILE",
    "METRIC_COLUMNS",
    "MODEL_FILE",
    "SEED_STRIDE",
    "STATES",
    "STATUS_FILE",
    "TENSORBOARD_DIR",
    "UNFINISHED_STATES",
    "UNREADABLE",
    "RunFiles",
    "append_metrics",
    "eval_seeds",
    "files",
    "first_episode_seed",
    "read_config",
    "read_metrics",
    "read_status",
    "train_seeds",
    "truncate_metrics",
    "config_text",
    "write_config",
    "write_episodes",
    "write_metrics",
    "write_status",
]
