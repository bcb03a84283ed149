"""Reading run directories and results directories (docs/ARCHITECTURE.md, "Run directories").

A *run directory* (:mod:`agvmarl.rundir`) holds ``config.yaml`` (keys include ``algo`` or
``planner``, ``layout``, ``seed``), ``metrics.csv`` (one row per evaluation) and
``status.json``. A *results directory* is any folder with run directories below it;
``agvmarl sweep`` lays them out as ``RESULTS/runs/<layout>/<algo>/seed<k>/``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agvmarl import rundir
from agvmarl.config import from_mapping
from agvmarl.errors import AgvmarlError, ConfigError
from agvmarl.sim.config import WarehouseConfig

# The paper's three metrics (Fig. 4), in its order.
PAPER_METRICS = ("episode_reward", "avg_path_length", "deliveries")
METRIC_LABELS = {
    "episode_reward": "episode reward",
    "avg_path_length": "average path length (steps)",
    "deliveries": "shelves arrived at PSEs",
    "path_optimality": "path optimality (steps / shortest)",
    "idle_fraction": "idle fraction",
    "overridden_actions": "overridden actions",
    "collisions": "collisions",
}
# Values a metric can take (None: unbounded); confidence bands are drawn within them.
METRIC_RANGE: dict[str, tuple[float | None, float | None]] = {
    "episode_reward": (None, None),
    "deliveries": (0.0, None),
    "avg_path_length": (0.0, None),
    "path_optimality": (0.0, None),
    "idle_fraction": (0.0, 1.0),
    "overridden_actions": (0.0, None),
    "collisions": (0.0, None),
}
# Whether a larger value is better (for tables); path length is a cost.
HIGHER_IS_BETTER = {
    "episode_reward": True,
    "deliveries": True,
    "avg_path_length": False,
    "path_optimality": False,
    "idle_fraction": False,
    "overridden_actions": False,
    "collisions": False,
}


@dataclass
class Run:
    """One run directory, read.

    Attributes:
        path: the run directory.
        config: the parsed ``config.yaml``.
        algo: the learner's algorithm, or ``planner:NAME`` for a planner baseline.
        layout: the layout name (a file path's stem for custom layouts).
        seed: the run's seed, or None if the config has none.
        status: ``status.json`` parsed (empty when missing; see
            :func:`agvmarl.rundir.read_status`).
        metrics: column name → float array, one value per evaluation row.
    """

    path: Path
    config: dict[str, Any]
    algo: str
    layout: str
    seed: int | None
    status: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def is_planner(self) -> bool:
        return self.algo.startswith("planner:")

    @property
    def state(self) -> str:
        return str(self.status.get("state", "unknown"))

    @property
    def unfinished(self) -> bool:
        """Still training or stopped early: its last evaluations are not final performance."""
        return self.state in rundir.UNFINISHED_STATES

    @property
    def n_evals(self) -> int:
        steps = self.metrics.get("training_step")
        return 0 if steps is None else int(steps.size)

    @property
    def synthetic(self) -> bool:
        return bool(self.config.get("synthetic", False))


def final_values(run: Run, metric: str, window: int = 5) -> float:
    """A run's final performance: the mean of its last ``window`` evaluations (planners: all)."""
    y = run.metrics.get(metric)
    if y is None or y.size == 0:
        return math.nan
    tail = y if run.is_planner else y[-window:]
    tail = tail[np.isfinite(tail)]
    return float(tail.mean()) if tail.size else math.nan


def layout_name(value: Any) -> str:
    """How a layout is named in tables and figures: a built-in name, or a file's stem."""
    text = str(value)
    if os.sep in text or text.endswith(".txt"):
        return Path(text).stem
    return text


def algo_label(config: Mapping[str, Any]) -> str | None:
    """``algo`` of a config, ``planner:NAME`` for planner runs, or None."""
    if config.get("planner"):
        return f"planner:{config['planner']}"
    algo = config.get("algo")
    return None if algo is None else str(algo)


def check_path_name(name: str, what: str, source: Path) -> str:
    """``name`` if it can be one folder or file-name part: ``collect``, ``plot`` and
    ``reproduce`` build paths from run files' algorithm and layout names, so a name from a
    run directory received from elsewhere must not climb out of the destination (``..``,
    ``a/b``), hide itself (``.x``) or hold control characters. AgvmarlError naming it."""
    bad = (
        not name
        or name in (".", "..")
        or name.startswith(".")
        or any(sep in name for sep in ("/", "\\", os.sep))
        or any(ord(ch) < 32 or ord(ch) == 127 for ch in name)
    )
    if bad:
        raise AgvmarlError(
            f"{source}: {what} {name!r} cannot name a folder or file (it would leave the "
            "destination, hide the file, or holds a path separator or control character)"
        )
    return name


def read_run(run_dir: str | Path) -> Run:
    """Read one run directory; AgvmarlError when it is not one (or when its algorithm or
    layout name could not be a path component: see :func:`check_path_name`)."""
    run_dir = Path(run_dir)
    config = rundir.read_config(run_dir)
    # Fall back on the sweep's folder names runs/<layout>/<algo>/seed<k> for missing keys.
    parts = run_dir.resolve().parts
    algo = algo_label(config)
    if algo is None and len(parts) >= 2:
        algo = parts[-2]
    layout = config.get("layout")
    if layout is None and len(parts) >= 3:
        layout = parts[-3]
    if algo is None or layout is None:
        raise AgvmarlError(f"{run_dir}/config.yaml: needs keys algo (or planner) and layout")
    seed = config.get("seed")
    if seed is None and parts[-1].startswith("seed") and parts[-1][4:].isdigit():
        seed = int(parts[-1][4:])
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise AgvmarlError(f"{run_dir}/config.yaml: seed must be an integer, got {seed!r}")
    config_path = rundir.files(run_dir).config
    algo = check_path_name(str(algo), "algorithm", config_path)
    layout = check_path_name(layout_name(layout), "layout name", config_path)
    metrics_path = rundir.files(run_dir).metrics
    metrics = rundir.read_metrics(metrics_path) if metrics_path.is_file() else {}
    return Run(
        run_dir,
        config,
        algo,
        layout,
        None if seed is None else int(seed),
        rundir.read_status(run_dir),
        metrics,
    )


def find_runs(root: str | Path) -> list[Run]:
    """All run directories under ``root`` (or ``root`` itself), sorted by layout, algo, seed.

    A run directory is a folder with both ``config.yaml`` and ``metrics.csv``. Raises
    AgvmarlError when ``root`` is missing or holds none.
    """
    root = Path(root)
    if not root.is_dir():
        what = "a file, not a results folder" if root.exists() else "no such directory"
        raise AgvmarlError(f"{root}: {what}")
    found: list[Run] = []
    for dirpath, dirnames, filenames in os.walk(root):
        if rundir.CONFIG_FILE in filenames and rundir.METRICS_FILE in filenames:
            found.append(read_run(dirpath))
            dirnames[:] = []  # a run directory's own sub-folders (checkpoints, tb) hold no runs
            continue
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
    if not found:
        raise AgvmarlError(
            f"{root}: not a results directory (no run directory with config.yaml and "
            "metrics.csv below it)"
        )
    found.sort(
        key=lambda r: (
            layout_order(r.layout),
            r.is_planner,
            algo_order(r.algo),
            -1 if r.seed is None else r.seed,
            str(r.path),
        )
    )
    return found


def check_unique(runs: Sequence[Run]) -> None:
    """Refuse two runs of one (layout, algorithm, seed): pooled as two "seeds", they would
    shrink every interval (e.g. a results folder holding two grids)."""
    seen: dict[tuple[str, str, int], Path] = {}
    for run in runs:
        if run.seed is None:
            continue
        key = (run.layout, run.algo, run.seed)
        if key in seen:
            raise AgvmarlError(
                f"two runs of {run.layout}/{run.algo} seed {run.seed}: {seen[key]} and "
                f"{run.path}; point the command at one grid (e.g. RESULTS/runs)"
            )
        seen[key] = run.path


def layout_order(name: str) -> tuple[int, str]:
    """Sort key: the paper's layouts first (small, large), then by name."""
    known = ("small", "large")
    return (known.index(name) if name in known else len(known), name)


# The paper's learners, its own algorithm first: the default grid of a sweep and the order
# (and colours) of tables and figures. Any other algorithm preset or planner may be run too.
PAPER_LEARNERS = ("qmix-local", "qmix", "vdn", "iql")


def algo_order(name: str) -> tuple[int, str]:
    """Sort key: the paper's algorithm first, then its baselines, then the rest by name."""
    known = PAPER_LEARNERS
    return (known.index(name) if name in known else len(known), name)


def group_runs(runs: list[Run]) -> dict[str, dict[str, list[Run]]]:
    """``{layout: {algo: [runs]}}`` preserving the sorted order of ``find_runs``."""
    out: dict[str, dict[str, list[Run]]] = {}
    for run in runs:
        out.setdefault(run.layout, {}).setdefault(run.algo, []).append(run)
    return out


# Options a run may record: today's, and replaced ones (refused by name, not dropped).
_WAREHOUSE_FIELDS = set(WarehouseConfig.__dataclass_fields__) | set(WarehouseConfig.REPLACED_KEYS)


def warehouse_config(config: Mapping[str, Any]) -> WarehouseConfig:
    """The :class:`WarehouseConfig` a run was trained and evaluated with.

    Looks for a nested ``env``/``warehouse``/``sim`` section first, then for top-level keys
    that are warehouse options; anything else in the run's config is the learner's business.
    """
    for key in ("env", "warehouse", "sim"):
        section = config.get(key)
        if isinstance(section, Mapping) and set(section) & _WAREHOUSE_FIELDS:
            data = {k: v for k, v in section.items() if k in _WAREHOUSE_FIELDS}
            break
    else:
        data = {k: v for k, v in config.items() if k in _WAREHOUSE_FIELDS}
    try:
        return from_mapping(WarehouseConfig, data)
    except ConfigError as exc:
        raise ConfigError(f"warehouse options of the run: {exc}") from exc


def collect_runs(
    source: str | Path, dest: str | Path, include_unfinished: bool = False, force: bool = False
) -> list[tuple[Run, str]]:
    """Copy the small files (:data:`agvmarl.rundir.KEPT_FILES`) of each run under ``source``
    into ``dest/runs/<layout>/<algo>/seed<k>/``, so figures can be rebuilt from ``dest`` alone.

    Only finished runs are copied unless ``include_unfinished``. A run already in ``dest``
    with other contents is left alone unless ``force``. Returns ``(run, action)`` pairs,
    action one of ``copied``, ``same``, ``unfinished``, ``differs``, ``unreadable`` (its
    ``status.json`` is damaged: ``run.status["problem"]`` says how).
    """
    import shutil

    dest = Path(dest)
    src, dst = Path(source).resolve(), dest.resolve()
    if dst != src and dst.is_relative_to(src):  # the copies would be found as a second grid
        raise AgvmarlError(f"collect: {dest} lies inside {source}; collect into another folder")
    out: list[tuple[Run, str]] = []
    for run in find_runs(source):
        if run.state == rundir.UNREADABLE:  # not even --unfinished copies a damaged file
            out.append((run, rundir.UNREADABLE))
            continue
        if run.state != "finished" and not include_unfinished:
            out.append((run, "unfinished"))
            continue
        if run.seed is None:
            raise AgvmarlError(f"{run.path}: no seed in config.yaml; cannot place it")
        target = dest / "runs" / run.layout / run.algo.replace(":", "-") / f"seed{run.seed}"
        if target.resolve() == run.path.resolve():
            out.append((run, "same"))
            continue
        present = [name for name in rundir.KEPT_FILES if (run.path / name).is_file()]
        same = all(
            (target / name).is_file()
            and (target / name).read_bytes() == (run.path / name).read_bytes()
            for name in present
        )
        if same:
            out.append((run, "same"))
            continue
        if (target / "metrics.csv").is_file() and not force:
            out.append((run, "differs"))
            continue
        target.mkdir(parents=True, exist_ok=True)
        for name in present:
            shutil.copyfile(run.path / name, target / name)
        out.append((run, "copied"))
    return out
