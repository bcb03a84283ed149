"""Run directories: their files, metric columns, seeds and states, in one place.

A run directory holds one learner or planner run::

    RUN/config.yaml            the run's config: a learner's resolved TrainConfig, or a
                               planner's ``planner``, ``planner_options``, ``layout``, ``seed``,
                               ``episodes``, ``episode_seeds`` and warehouse options (``env``)
    RUN/metrics.csv            training_step, env_steps, wall_time_s, then the metrics (each the
                               mean over one evaluation's episodes); one row per evaluation
    RUN/status.json            state (see STATES), counters, timings
    RUN/episodes.csv           every evaluation episode: training_step, env_steps, episode,
                               seed, then its metrics (a planner's at training step 0)
    RUN/tb/                    learners: TensorBoard scalars against training steps
    RUN/tb/by_env_steps/       learners: the evaluation scalars against environment steps
    RUN/checkpoints/model.pt   learners: the networks, their shapes and config (small)
    RUN/checkpoints/last.pt    learners: everything to continue training exactly (--resume)
    RUN/checkpoints/*.sha256   learners: the SHA-256 of model.pt and last.pt, checked on load
    RUN/.lock                  the lock of the process writing the run (see lock_run)

Learners, planners and the experiment layer all read and write run directories through this
module. It needs only the simulator's metric names, so every layer may import it.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import socket
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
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
# A TensorBoard run of its own (TensorBoard purges a resumed run's events by step, and these
# steps count environment steps, not training steps).
TENSORBOARD_ENV_STEPS_DIR = "by_env_steps"
CHECKPOINT_DIR = "checkpoints"
MODEL_FILE = "model.pt"
LAST_FILE = "last.pt"
LOCK_FILE = ".lock"
# What of a run directory is kept in a repository (agvmarl collect): small text files (a
# paper run's episodes.csv, 400 evaluations of 5 episodes, is about 200 kB).
KEPT_FILES = (CONFIG_FILE, METRICS_FILE, STATUS_FILE, EPISODES_FILE)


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
    def tensorboard_env_steps(self) -> Path:
        return self.root / TENSORBOARD_DIR / TENSORBOARD_ENV_STEPS_DIR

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


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``path`` through ``path.tmp`` and a rename: a reader never sees half a file, and
    a failed write (a full disk) leaves the old file and no temporary one."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise


# ------------------------------------------------------------------------------- metrics
# The first columns of every metrics.csv: where in training each evaluation was made.
BOOKKEEPING_COLUMNS = ("training_step", "env_steps", "wall_time_s")
# The columns of a warehouse run's metrics.csv: the bookkeeping, then the SPEC §7 scalars.
# (A learner on another environment has that environment's metrics after the bookkeeping.)
METRIC_COLUMNS = (*BOOKKEEPING_COLUMNS, *SCALAR_METRICS)
# What planner runs report after those, in metrics.csv and episodes.csv: the gridlocks their
# planners notice (agvmarl.planners.common.GridlockWatch). Planner runs written before these
# existed lack the columns; their cells read as absent (NaN), and figures do not plot them.
PLANNER_METRICS = ("gridlocks", "frozen_steps")
PLANNER_METRIC_COLUMNS = (*METRIC_COLUMNS, *PLANNER_METRICS)


def _cell(value: Any, digits: int | None) -> str:
    if isinstance(value, float):  # NumPy's too: str() of a Python float is its shortest repr
        value = float(value)
        return (
            "nan" if math.isnan(value) else str(value if digits is None else round(value, digits))
        )
    return str(value)


def _append_rows(
    path: Path,
    columns: Sequence[str],
    rows: Iterable[Mapping[str, Any]],
    digits: int | None,
) -> None:
    """Append ``rows`` to the CSV file ``path`` (the header ``columns`` first if it is missing
    or empty); a full disk's half row is cut back."""
    size = path.stat().st_size if path.is_file() else 0
    try:
        with path.open("a", newline="") as fh:
            writer = csv.writer(fh)
            if size == 0:
                writer.writerow(columns)
            for row in rows:
                writer.writerow([_cell(row.get(k, math.nan), digits) for k in columns])
    except BaseException:
        # A full disk may have let half a row in: cut the file back to its last whole row.
        with contextlib.suppress(OSError):
            os.truncate(path, size)
        raise


def append_metrics(
    run_dir: str | Path,
    columns: Sequence[str],
    rows: Iterable[Mapping[str, Any]],
    digits: int | None = None,
) -> None:
    """Append ``rows`` to ``metrics.csv`` (writing the header ``columns`` first if the file
    is missing or empty). A column a row lacks is NaN; floats are written in full, or
    rounded to ``digits`` decimals."""
    _append_rows(files(run_dir).metrics, columns, rows, digits)


def write_metrics(
    run_dir: str | Path,
    columns: Sequence[str],
    rows: Iterable[Mapping[str, Any]],
    digits: int | None = None,
) -> None:
    """Write ``metrics.csv`` anew with ``rows`` (see :func:`append_metrics`)."""
    files(run_dir).metrics.unlink(missing_ok=True)
    append_metrics(run_dir, columns, rows, digits)


def _truncate_rows(path: Path, last_step: int) -> list[str]:
    """Drop the rows of the CSV file ``path`` (first column: the training step) after
    ``last_step``, and its damaged rows; see :func:`truncate_metrics`."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        text = f.read()
    lines = text.splitlines(keepends=True)
    warnings = []
    if lines and not lines[-1].endswith(("\n", "\r")):
        warnings.append(f"{path}: line {len(lines)}: dropped a half-written row {lines[-1]!r}")
        lines.pop()
    rows = list(csv.reader(lines))
    if not rows:
        path.unlink()
        return warnings
    keep = [rows[0]]
    for number, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            step = int(row[0])
        except ValueError:
            step = None
        if step is None or len(row) != len(rows[0]):
            warnings.append(f"{path}: line {number}: dropped a damaged row {','.join(row)!r}")
        elif step <= last_step:
            keep.append(row)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with tmp.open("w", newline="") as f:
            csv.writer(f).writerows(keep)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise
    return warnings


def truncate_metrics(run_dir: str | Path, last_step: int) -> list[str]:
    """Drop the rows of ``metrics.csv`` after training step ``last_step`` (a resumed run
    recomputes them from its checkpoint), and any damaged row: a last line without its line
    end (a process killed while writing it), or one of the wrong width or without a step.

    Returns one warning per damaged row dropped. The file is rewritten atomically.
    """
    return _truncate_rows(files(run_dir).metrics, last_step)


def _to_float(text: str) -> float:
    """A metrics cell as a float: empty is NaN; ValueError if it is not a number."""
    text = text.strip()
    return float(text) if text else math.nan


def _read_columns(path: Path) -> tuple[list[str], dict[str, np.ndarray]]:
    """``(header, columns as float arrays)`` of a CSV file of numbers (see
    :func:`read_metrics`); ``([], {})`` for an empty file."""
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None:
                return [], {}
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
    return list(reader.fieldnames), columns


def read_metrics(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a ``metrics.csv`` as float arrays (empty cells and ``nan`` become NaN; any
    other cell that is not a number is an AgvmarlError naming its line and column).

    Rows are sorted by ``training_step`` and a repeated step keeps its last row, so a run that
    was resumed and re-evaluated a step does not count it twice.
    """
    path = Path(path)
    header, columns = _read_columns(path)
    if not header:
        return {}
    if "training_step" not in columns:
        raise AgvmarlError(f"{path}: no training_step column")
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


# -------------------------------------------------------------------------------- episodes
# The first columns of every episodes.csv: which evaluation an episode belongs to (its
# training step and environment steps; 0 and 0 for a planner), its number within that
# evaluation, and its environment seed. The episode's metrics follow: the SPEC §7 scalars
# for our warehouse (EPISODE_COLUMNS), what the environment reports otherwise.
EPISODE_BOOKKEEPING = ("training_step", "env_steps", "episode", "seed")
EPISODE_COLUMNS = (*EPISODE_BOOKKEEPING, *SCALAR_METRICS)


def append_episodes(
    run_dir: str | Path,
    columns: Sequence[str],
    rows: Iterable[Mapping[str, Any]],
    digits: int | None = None,
) -> None:
    """Append ``rows`` (one per episode: :data:`EPISODE_BOOKKEEPING`, then metrics) to
    ``episodes.csv``, as :func:`append_metrics` does to ``metrics.csv``."""
    _append_rows(files(run_dir).episodes, columns, rows, digits)


def truncate_episodes(run_dir: str | Path, last_step: int) -> list[str]:
    """Drop the rows of ``episodes.csv`` after training step ``last_step`` and its damaged
    rows, as :func:`truncate_metrics` does: a resumed run plays those evaluations again."""
    return _truncate_rows(files(run_dir).episodes, last_step)


def read_episodes(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of an ``episodes.csv`` as float arrays, rows sorted by ``training_step`` (in
    file order within a step), cells read as :func:`read_metrics` reads them.

    Files written before the learners kept their episodes (planner runs: ``episode``,
    ``seed``, metrics) read with ``training_step`` and ``env_steps`` 0.
    """
    path = Path(path)
    header, columns = _read_columns(path)
    if not header:
        return {}
    n = len(next(iter(columns.values())))
    for name in ("training_step", "env_steps"):
        columns.setdefault(name, np.zeros(n))
    order = np.argsort(columns["training_step"], kind="stable")
    first = [k for k in EPISODE_BOOKKEEPING if k in columns]
    return {k: columns[k][order] for k in first + [k for k in header if k not in first]}


def write_episodes(
    run_dir: str | Path, first_seed: int, episodes: Sequence[Mapping[str, float]]
) -> None:
    """Write a planner run's ``episodes.csv`` (:data:`EPISODE_COLUMNS`, then the
    :data:`PLANNER_METRICS`): its one evaluation at training step 0, episode ``i`` played on
    seed ``first_seed + i``."""
    rows = [
        {"training_step": 0, "env_steps": 0, "episode": i, "seed": first_seed + i, **ep}
        for i, ep in enumerate(episodes)
    ]
    files(run_dir).episodes.unlink(missing_ok=True)
    append_episodes(run_dir, (*EPISODE_COLUMNS, *PLANNER_METRICS), rows)


# --------------------------------------------------------------------------------- status
# The states a run's status.json names.
STATES = {
    "running": "training now, or killed without saying so (then RUN/.lock has no holder)",
    "interrupted": "stopped (Ctrl-C, SIGTERM) after checkpointing, or found killed; resumable",
    "failed": "stopped by an error (divergence, a full disk, ...), named by 'reason'; "
    "resumable from its last good checkpoint",
    "finished": "done: its last evaluations are final performance",
}
# What read_status reports for a status.json that is there but damaged.
UNREADABLE = "unreadable"
# States whose last evaluations are not final performance.
UNFINISHED_STATES = ("running", "interrupted", "failed", UNREADABLE)
# Exit codes of `agvmarl train` stopped by SIGINT (Ctrl-C) or SIGTERM: 128 + the signal's
# number, as shells report a process a signal ended.
INTERRUPTED_EXIT_CODES = (130, 143)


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
    write_text_atomic(files(run_dir).status, json.dumps(status, indent=2) + "\n")


# ----------------------------------------------------------------------------------- lock
# The environment variable through which a process hands the lock it holds to the command it
# starts (a sweep to its `agvmarl train`): the descriptor number of the open lock file.
LOCK_FD_ENV = "AGVMARL_RUN_LOCK_FD"


class RunInUse(AgvmarlError):
    """A run directory another live process writes (it holds ``RUN/.lock``)."""


@dataclass
class RunLock:
    """The lock on a run directory this process holds (see :func:`lock_run`).

    ``previous``: what the lock file said of the process that held it last (``pid``,
    ``host``, ``command``, ``started``; empty if none); ``found_killed``: the warning when
    that process was found to have died while its ``status.json`` said ``running``.
    """

    run_dir: Path
    fd: int
    previous: dict[str, Any] = field(default_factory=dict)
    found_killed: str | None = None

    def release(self) -> None:
        """Close the lock file. Closing, not unlocking: a child given the descriptor
        (:data:`LOCK_FD_ENV`) keeps the lock for as long as it runs."""
        if self.fd >= 0:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = -1

    def __del__(self) -> None:  # a lock forgotten (e.g. a Trainer never run) goes with it
        self.release()

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _holder(info: Mapping[str, Any]) -> str:
    """``pid 12 on host, agvmarl train since 2024-05-01 10:00:00`` from a lock file's info."""
    if not info.get("pid"):
        return "a process that has not yet said which"
    text = f"pid {info['pid']} on {info.get('host', '?')}"
    if info.get("command"):
        text += f", {info['command']}"
    if info.get("started"):
        text += f" since {info['started']}"
    return text


def _read_lock_info(fd: int) -> dict[str, Any]:
    with contextlib.suppress(OSError, ValueError):
        data = json.loads(os.pread(fd, 4096, 0).decode())
        if isinstance(data, dict):
            return data
    return {}


def _inherited_lock_fd(path: Path) -> int | None:
    """The descriptor of ``path`` that the process which started us handed down, if any."""
    text = os.environ.get(LOCK_FD_ENV, "")
    if not text.isdigit():
        return None
    with contextlib.suppress(OSError):
        mine, ours = os.fstat(int(text)), os.stat(path)
        if (mine.st_dev, mine.st_ino) == (ours.st_dev, ours.st_ino):
            return int(text)
    return None


def lock_run(run_dir: str | Path, command: str) -> RunLock:
    """Lock ``run_dir`` (created if missing) for this process, so that no two processes write
    one run directory; RunInUse, naming the holder, if another live process has it.

    The lock is an advisory ``flock`` on ``RUN/.lock`` (Linux; other POSIX systems too): the
    kernel drops it when its holder exits, however it exits, so a killed run never leaves a
    stale lock. Its holder writes its pid, host, ``command`` and start time into the file.
    A process started with :data:`LOCK_FD_ENV` naming its parent's descriptor of this file
    takes the lock over instead (the lock stays held in between).

    A ``status.json`` that says ``running`` while nobody held the lock belongs to a process
    that was killed (SIGKILL, out of memory): it is rewritten as ``interrupted``, and
    :attr:`RunLock.found_killed` says so.
    """
    import fcntl

    root = Path(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    path = root / LOCK_FILE
    inherited = _inherited_lock_fd(path) if path.exists() else None
    # Not opened with truncation: the holder's details must stay readable to the refused.
    fd = inherited if inherited is not None else os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        holder = _holder(_read_lock_info(fd))
        os.close(fd)
        raise RunInUse(
            f"{root} is in use by another process ({holder}); a second one writing there "
            "would mix up both runs: wait for it to end, or stop it"
        ) from None
    lock = RunLock(root, fd, _read_lock_info(fd))
    try:
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": command,
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        if inherited is None and read_status(root).get("state") == "running":
            who = f" ({_holder(lock.previous)})" if lock.previous.get("pid") else ""
            lock.found_killed = (
                f"{root}: the process that ran it{who} ended without updating status.json "
                "(killed: SIGKILL, out of memory, a reboot?)"
            )
            status = read_status(root)
            write_status(root, {**status, "state": "interrupted", "reason": lock.found_killed})
    except OSError:
        pass  # the lock is what matters; a read-only or full disk fails the writes to come
    except BaseException:
        lock.release()
        raise
    return lock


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
    write_text_atomic(files(root).config, config_text(config))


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
    "EPISODE_BOOKKEEPING",
    "EPISODE_COLUMNS",
    "EVAL_OFFSET",
    "FINAL_EVAL_EPISODE",
    "HELD_OUT_SEED",
    "INTERRUPTED_EXIT_CODES",
    "KEPT_FILES",
    "LAST_FILE",
    "LOCK_FD_ENV",
    "LOCK_FILE",
    "MAX_RUN_SEED",
    "METRICS_FILE",
    "METRIC_COLUMNS",
    "PLANNER_METRICS",
    "PLANNER_METRIC_COLUMNS",
    "MODEL_FILE",
    "SEED_STRIDE",
    "STATES",
    "STATUS_FILE",
    "TENSORBOARD_DIR",
    "TENSORBOARD_ENV_STEPS_DIR",
    "UNFINISHED_STATES",
    "UNREADABLE",
    "RunFiles",
    "RunInUse",
    "RunLock",
    "append_episodes",
    "append_metrics",
    "eval_seeds",
    "files",
    "first_episode_seed",
    "lock_run",
    "read_config",
    "read_episodes",
    "read_metrics",
    "read_status",
    "train_seeds",
    "truncate_episodes",
    "truncate_metrics",
    "config_text",
    "write_config",
    "write_episodes",
    "write_metrics",
    "write_status",
    "write_text_atomic",
]
