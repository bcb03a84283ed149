"""Sweeps: the grid of (algorithm, layout, seed) runs, run locally or on a Ray cluster.

Each run is one run directory ``OUT/runs/<layout>/<algo>/seed<k>/`` made by one call of
:func:`run_one`, which shells out to the learners' ``agvmarl train`` (or the planners'
``agvmarl baseline`` for algos named ``planner:NAME``). A run whose ``status.json`` says
``finished`` is skipped; one that exists but did not finish is resumed (``--resume``), except
a learner run that stopped before its first checkpoint, which is moved aside and started
again. The backend only decides where ``run_one`` executes, so the results are the same
either way.

``<layout>`` is the layout's name in tables and figures (:func:`layout_key`), so two layouts
of one name are refused, and so is an existing run directory that was run on another layout.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import yaml

from agvmarl.config import load_yaml_mapping, parse_override, warehouse_key
from agvmarl.errors import AgvmarlError, ConfigError
from agvmarl.experiments import signals
from agvmarl.experiments.runs import layout_name
from agvmarl.learn.cli import train_argv
from agvmarl.learn.config import KNOWN_KEYS, preset_names, resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.planners import PLANNERS
from agvmarl.planners.cli import baseline_argv
from agvmarl.rundir import (
    INTERRUPTED_EXIT_CODES,
    LOCK_FD_ENV,
    LOCK_FILE,
    MAX_RUN_SEED,
    files,
    lock_run,
    read_config,
    read_status,
)
from agvmarl.sim.config import warehouse_config_from_overrides
from agvmarl.sim.layout import BUILTIN_LAYOUTS, load_layout

# The paper's grid (`agvmarl reproduce`): its four learners, and every planner.
PAPER_PLANNERS = tuple(PLANNERS)
BACKENDS = ("local", "ray")


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep. Picklable, so it can travel to a worker process or a Ray node.

    ``overrides`` are ``key=value`` strings for the train command's ``--set``; ``threads``
    caps the BLAS/torch threads of the run (None: leave the environment as it is).
    """

    algo: str
    layout: str
    seed: int
    run_dir: str
    preset: str | None = None
    overrides: tuple[str, ...] = ()
    resume: bool = False
    threads: int | None = None

    @property
    def is_planner(self) -> bool:
        return self.algo.startswith("planner:")

    @property
    def name(self) -> str:
        return f"{layout_name(self.layout)}/{self.algo}/seed{self.seed}"


RunFn = Callable[[RunSpec], str]


# ---------------------------------------------------------------------------- grid
def parse_list(text: str, what: str) -> list[str]:
    """``"a,b, c"`` → ``["a", "b", "c"]``; an empty list is a ConfigError."""
    items = [t.strip() for t in text.split(",")]
    if not any(items):
        raise ConfigError(f"--{what}: empty list")
    if not all(items):  # "iql,,vdn" or a trailing comma: a name went missing
        raise ConfigError(f"--{what}: {text!r} has an empty item")
    if len(set(items)) != len(items):
        raise ConfigError(f"--{what}: {text!r} names something twice")
    return items


MAX_SEED_COUNT = 10_000


def parse_seeds(text: str) -> list[int]:
    """``"5"`` → seeds 0…4; ``"0,3,7"`` → those; ``"2-4"`` → 2, 3, 4."""
    text = text.strip()
    try:
        if text.isdigit():
            count = int(text)
            if count < 1:
                raise ConfigError("--seeds: need at least one seed")
            if count > MAX_SEED_COUNT:
                raise ConfigError(f"--seeds: {count} runs per cell; at most {MAX_SEED_COUNT}")
            return list(range(count))
        seeds: list[int] = []
        for part in parse_list(text, "seeds"):
            if "-" in part[1:]:
                lo, hi = (int(v) for v in part.split("-", 1))
                if hi - lo + 1 > MAX_SEED_COUNT:
                    raise ConfigError(f"--seeds: {part} is over {MAX_SEED_COUNT} seeds")
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
    except ConfigError:  # a ValueError too, but its message already says what is wrong
        raise
    except ValueError as exc:  # int() of something that is not a number
        raise ConfigError(f"--seeds: {text!r} is not a count, a list or a range of seeds") from exc
    if len(set(seeds)) != len(seeds) or not seeds:
        raise ConfigError(f"--seeds: {text!r} repeats a seed or is empty")
    if min(seeds) < 0:
        raise ConfigError(f"--seeds: {text!r}: seeds must be >= 0 (got {min(seeds)})")
    if max(seeds) > MAX_RUN_SEED:  # a learner's episode seeds are seed * 10**7 + k (int64)
        raise ConfigError(f"--seeds: {text!r}: run seeds must be <= 2**31-1")
    return seeds


def learner_algos() -> tuple[str, ...]:
    """The algorithms ``agvmarl train --algo`` accepts: the learners' algorithm presets."""
    return tuple(preset_names()[0])


def learner_presets() -> tuple[str, ...]:
    """The run presets the learners ship (``quick``, ``paper``…)."""
    return tuple(preset_names()[1])


def check_preset(preset: str | None) -> None:
    """ConfigError for a run preset the learners do not have (before any run starts)."""
    known = learner_presets()
    if preset is not None and preset not in known:
        raise ConfigError(
            f"unknown preset {preset!r}; the learners offer: {', '.join(known) or 'none'}"
        )


def check_algos(algos: Sequence[str]) -> None:
    """ConfigError for an algorithm or planner name nobody provides."""
    known = learner_algos()
    for algo in algos:
        if algo.startswith("planner:"):
            name = algo.split(":", 1)[1]
            if name not in PLANNERS:
                raise ConfigError(f"unknown planner {name!r}; known: {', '.join(PLANNERS)}")
        elif algo not in known:
            raise ConfigError(f"unknown algo {algo!r}; known: {', '.join(known)} or planner:NAME")


def check_overrides(
    algos: Sequence[str], layouts: Sequence[str], preset: str | None, overrides: Sequence[str]
) -> None:
    """ConfigError naming a ``--set`` key or value that a run of the grid would reject.

    Checked once per algorithm before anything starts, so a typo fails the sweep at once
    instead of every run one after the other.
    """
    pairs = [parse_override(text) for text in overrides]
    learner_algos_here = [a for a in algos if not a.startswith("planner:")]
    for algo in learner_algos_here:
        try:
            cfg = resolve_config(algo=algo, preset=preset, overrides=dict(pairs))
            for layout in layouts:  # env.* options are checked by the warehouse
                env_factory(layout, cfg.env)
        except ConfigError as exc:
            raise ConfigError(f"--set for {algo}: {exc}") from None
    if not learner_algos_here:
        # Planner-only grid: learner keys are kept for learners added to this folder later
        # (the manifest wants the same --set each time); anything else would be dropped.
        for text, (key, _) in zip(overrides, pairs, strict=True):
            if warehouse_key(key) is None and key.split(".")[0] not in KNOWN_KEYS:
                raise ConfigError(
                    f"--set {text.strip()}: no run of this grid uses it (planners take only "
                    "env.KEY=VALUE, e.g. --set env.max_steps=200)"
                )
    if any(a.startswith("planner:") for a in algos):
        try:  # planners take the env.* keys only (see _overrides_for)
            warehouse_config_from_overrides(_overrides_for_planners(overrides))
        except ConfigError as exc:
            raise ConfigError(f"--set for the planners: {exc}") from None


def algo_dirname(algo: str) -> str:
    """Folder name of an algorithm: ``planner:pibt`` → ``planner-pibt`` (no colons in paths)."""
    return algo.replace(":", "-")


def layout_key(layout: str) -> str:
    """Folder name of a layout's runs, ``OUT/runs/<key>/``: its name in tables and figures
    (a built-in's name, or a file's stem). ConfigError for a name ``find_runs`` would skip."""
    key = layout_name(layout)
    if not key or key.startswith("."):  # a hidden folder holds no runs (runs.find_runs)
        raise ConfigError(f"layout {layout!r}: its name {key!r} cannot name a runs/ folder")
    return key


def layout_keys(layouts: Sequence[str]) -> dict[str, str]:
    """``{layout: key}`` for a grid's layouts, or a ConfigError naming two that would share
    a key: their runs would mix in one folder and one line of every table.

    A layout file named like a built-in layout (``x/small.txt``) is refused too, even with the
    built-in's cells: tables and figures could not tell it from the built-in's runs.
    """
    keys: dict[str, str] = {}  # layout -> key
    by_key: dict[str, str] = {}  # key -> layout
    for layout in layouts:
        key = layout_key(layout)
        if key in by_key:
            raise ConfigError(
                f"--layouts: {by_key[key]!r} and {layout!r} are both named {key!r} "
                f"(runs/{key}/); rename one of the files"
            )
        if key in BUILTIN_LAYOUTS and layout != key:
            raise ConfigError(
                f"--layouts: the file {layout!r} is named {key!r} like the built-in layout "
                f"(runs/{key}/); rename the file"
            )
        keys[layout], by_key[key] = key, layout
    return keys


def _same_cells(recorded: str, layout: str) -> str | None:
    """None when layout spec ``recorded`` gives the cells of ``layout`` (a valid layout);
    otherwise why not, for a message."""
    if recorded == layout:  # the same name, or the same file named the same way
        return None
    if recorded in BUILTIN_LAYOUTS or layout in BUILTIN_LAYOUTS:
        return "another layout"
    try:
        old = load_layout(recorded)
    except AgvmarlError:
        return "a layout that cannot be read from here to compare"
    new = load_layout(layout)
    if old.codes.shape == new.codes.shape and (old.codes == new.codes).all():
        return None  # another path to the same cells (./x.txt, an absolute path, a copy)
    return "other cells"


def recorded_layout_problem(spec: RunSpec) -> str | None:
    """Why the run directory of ``spec`` cannot be continued or skipped: its ``config.yaml``
    records another layout than ``spec.layout``. None when it records this one, or none.

    A finished run would be skipped and a started one resumed as if it were this layout's.
    """
    run_dir = Path(spec.run_dir)
    if not (run_dir / "config.yaml").is_file():
        return None
    try:
        recorded = read_config(run_dir).get("layout")
    except AgvmarlError:  # unreadable: run_state/--resume say what is wrong with it
        return None
    if recorded is None:
        return None
    why = _same_cells(str(recorded), spec.layout)
    if why is None:
        return None
    return (
        f"{run_dir} was run on layout {str(recorded)!r}, {why}, not on {spec.layout!r}; "
        "use another --out (or rename the layout file)"
    )


def build_grid(
    algos: Sequence[str],
    layouts: Sequence[str],
    seeds: Sequence[int],
    out: str | Path,
    preset: str | None = None,
    overrides: Sequence[str] = (),
    threads: int | None = None,
) -> list[RunSpec]:
    """All runs of the grid, layouts outermost.

    Validates the layouts, their names (:func:`layout_keys`), ``--set`` syntax, and that no
    run directory already under ``out`` holds a run of another layout of the same name.
    """
    for text in overrides:
        parse_override(text)
    for layout in layouts:
        load_layout(layout)  # LayoutError (one line) for a bad name or file
    keys = layout_keys(layouts)
    root = Path(out).resolve()
    specs = []
    for layout in layouts:
        for algo in algos:
            for seed in seeds:
                run_dir = root / "runs" / keys[layout] / algo_dirname(algo) / f"seed{seed}"
                specs.append(
                    RunSpec(
                        algo,
                        layout,
                        int(seed),
                        str(run_dir),
                        preset,
                        tuple(overrides),
                        False,
                        threads,
                    )
                )
    for spec in specs:
        problem = recorded_layout_problem(spec)
        if problem:
            raise ConfigError(problem)
    return specs


def run_state(run_dir: str | Path) -> str:
    """``finished`` (skip), ``resume`` (started, not finished) or ``new``."""
    run_dir = Path(run_dir)
    state = read_status(run_dir).get("state")
    if state == "finished":
        return "finished"
    # "running" here means a run that died without saying so (or runs now elsewhere: the
    # per-run lock in run_one guards against that).
    if state is not None or files(run_dir).config.is_file():
        return "resume"
    return "new"


def plan(specs: Sequence[RunSpec]) -> tuple[list[RunSpec], list[RunSpec]]:
    """``(to_run, skipped)``: finished runs are skipped, started ones marked for resuming."""
    todo, skipped = [], []
    for spec in specs:
        state = run_state(spec.run_dir)
        if state == "finished":
            skipped.append(spec)
        else:
            todo.append(replace(spec, resume=state == "resume"))
    return todo, skipped


# ---------------------------------------------------------------------------- one run
def _command_argv(spec: RunSpec) -> list[str]:
    """``agvmarl train …`` (or ``baseline …``) arguments for ``spec``, built by the layer
    that owns the command. No progress bar: it would only garble the log file."""
    if not spec.is_planner:
        return train_argv(
            spec.algo,
            spec.layout,
            spec.seed,
            spec.run_dir,
            spec.preset or None,
            spec.overrides,
            resume=spec.resume,
            progress=False,
        )
    if spec.resume:  # planners have no checkpoints: `baseline` rewrites the run directory
        print(
            f"agvmarl: warning: {spec.name}: `agvmarl baseline` has no --resume; running it again",
            file=sys.stderr,
        )
    # Run presets are the learners' (budgets): a planner run has none.
    return baseline_argv(
        spec.algo.split(":", 1)[1],
        spec.layout,
        spec.seed,
        spec.run_dir,
        overrides=_overrides_for(spec),
    )


def _overrides_for(spec: RunSpec) -> list[str]:
    """The ``--set`` values a run's command understands.

    Learners take them all. ``agvmarl baseline``'s ``--set`` holds warehouse options only,
    which the learners spell ``env.KEY``: those are passed on without the prefix and the
    learner-only keys (``lr``, ``total_steps``, …) are left out.
    """
    if not spec.is_planner:
        return list(spec.overrides)
    return _overrides_for_planners(spec.overrides)


def _overrides_for_planners(overrides: Sequence[str]) -> list[str]:
    """The ``env.KEY=VALUE`` texts of ``overrides``, without the prefix (``KEY=VALUE``)."""
    out = []
    for text in overrides:
        option = warehouse_key(text.strip())
        if option is not None:
            out.append(option)
    return out


LOCK_NAME = LOCK_FILE


@contextlib.contextmanager
def _run_lock(run_dir: Path) -> Iterator[int]:
    """The run directory's lock (:func:`agvmarl.rundir.lock_run`, the one ``train`` and
    ``baseline`` take too), so two sweeps never run the same run.

    Yields the lock's file descriptor, which ``run_one`` hands down to the run's process
    (which takes the lock over, see LOCK_FD_ENV): an flock belongs to the open file and
    lasts until every process holding it has closed it, so the lock lives as long as the
    run does, even when the sweep dies without cleaning up (SIGKILL, an OOM kill).
    """
    with lock_run(run_dir, "agvmarl sweep") as lock:
        yield lock.fd


# What run_one returns for a run another sweep finished after this one planned it.
SKIPPED = "skipped"


def _never_checkpointed(spec: RunSpec, state: str) -> bool:
    """A learner run that started but has no ``last.pt`` to resume from.

    The trainer writes ``last.pt`` every ``checkpoint_every`` steps and when it stops, so
    this is a run killed (SIGKILL, out of memory) during start-up or its first evaluation.
    ``train --resume`` refuses it (no checkpoint), a plain ``train`` its ``config.yaml``.
    Planners have no checkpoints: ``baseline`` simply runs again and rewrites its files.
    """
    last = files(spec.run_dir).last
    return not spec.is_planner and state == "resume" and not last.is_file()


def _move_aside(run_dir: Path) -> Path:
    """Move what a run left into ``.<name>.incomplete-<n>/`` beside it; returns that folder.

    The leading dot keeps it out of ``find_runs`` (so it never counts as a seed of the
    results). The lock file stays: it is the one we hold, and a new one in its place
    would let another sweep in.
    """
    n = 1
    while (aside := run_dir.with_name(f".{run_dir.name}.incomplete-{n}")).exists():
        n += 1
    aside.mkdir()
    for entry in run_dir.iterdir():
        if entry.name != LOCK_NAME:
            entry.rename(aside / entry.name)
    return aside


def run_one(spec: RunSpec) -> str:
    """Train (or evaluate a planner for) one run; returns its final ``status.json`` state.

    Shells out to ``python -m agvmarl.cli train …`` so each run has its own process (torch
    state, memory) wherever it executes; the output goes to ``RUN/sweep.log``. Returns
    ``SKIPPED`` when another sweep finished the run since it was planned.
    """
    if signals.stop_requested():  # a run queued in a worker after the sweep was stopped
        raise KeyboardInterrupt
    run_dir = Path(spec.run_dir)
    env = dict(os.environ)
    if spec.threads:
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            env.setdefault(var, str(spec.threads))
    with _run_lock(run_dir) as lock_fd:
        env[LOCK_FD_ENV] = str(lock_fd)
        # The plan may be stale: another sweep may have started or finished this run since.
        # Only now, under the lock, is the state certain to stay as read.
        state = run_state(run_dir)
        if state != "new" and (problem := recorded_layout_problem(spec)):
            raise AgvmarlError(problem)  # another sweep started it on another layout since
        if state == "finished":
            return SKIPPED
        if _never_checkpointed(spec, state):
            aside = _move_aside(run_dir)
            print(
                f"agvmarl: warning: {spec.name}: stopped before its first checkpoint; "
                f"moved to {aside} and starting it again",
                file=sys.stderr,
                flush=True,
            )
            state = "new"
        spec = replace(spec, resume=state == "resume")
        argv = _command_argv(spec)
        log_path = run_dir / "sweep.log"
        with log_path.open("a") as log:
            log.write(f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} agvmarl {' '.join(argv)}\n")
            log.flush()
            # Its own session: a Ctrl-C reaches the run only through us, exactly once. It
            # inherits the lock (pass_fds), so the lock lasts while the run does.
            proc = subprocess.Popen(
                [sys.executable, "-m", "agvmarl.cli", *argv],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                start_new_session=True,
                pass_fds=(lock_fd,),
                preexec_fn=signals.default_signals,
            )
            try:
                # Polled, not proc.wait(): Ray's cancel raises KeyboardInterrupt only when
                # Python code runs, and a blocking wait would never let it in.
                while proc.poll() is None:
                    time.sleep(0.2)
            except KeyboardInterrupt:
                signals.stop_child(proc)
                raise
    state = str(read_status(run_dir).get("state", "unknown"))
    # A run stopped by a signal (not the sweep's: that raised above) exits 130 or 143.
    stopped = proc.returncode in INTERRUPTED_EXIT_CODES and state == "interrupted"
    if proc.returncode != 0 and not stopped:
        tail = log_path.read_text(errors="replace").strip().splitlines()[-1:]
        raise AgvmarlError(
            f"{spec.name}: agvmarl {argv[0]} exited with {proc.returncode}"
            + (f": {tail[0]}" if tail else "")
            + f" (see {log_path})"
        )
    return state


# ---------------------------------------------------------------------------- many runs
@dataclass
class SweepReport:
    """What a sweep did: runs executed (with their final state), skipped and failed."""

    ran: list[tuple[RunSpec, str]] = field(default_factory=list)
    skipped: list[RunSpec] = field(default_factory=list)
    failed: list[tuple[RunSpec, str]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.failed and all(state == "finished" for _, state in self.ran)


def _call(run_fn: RunFn, spec: RunSpec) -> str:
    return run_fn(spec)


def _failure(exc: BaseException) -> str:
    """How a failed run is reported, the same for every backend: our own errors are
    one-line messages already; anything else (a bug) is named by its type."""
    if isinstance(exc, AgvmarlError):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


def run_sweep(
    specs: Sequence[RunSpec],
    run_fn: RunFn = run_one,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    cpus_per_run: float = 1.0,
    log: Callable[[str], None] | None = print,
) -> SweepReport:
    """Run every unfinished spec with ``run_fn`` (one call per run) and report.

    ``backend="local"``: ``workers`` worker processes on this machine (in this process when
    1). ``backend="ray"``: Ray tasks of ``cpus_per_run`` CPUs on the cluster at ``address``
    (a local Ray instance with ``workers`` CPUs when None, or the one already initialised);
    the run directories must then be on a file system every node sees. A failed run is
    reported and the others go on.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    say = log or (lambda _msg: None)
    todo, skipped = plan(specs)
    report = SweepReport(skipped=skipped)
    for spec in skipped:
        say(f"skip   {spec.name} (finished)")
    total, count = len(todo), 0
    start = {spec.run_dir: time.monotonic() for spec in todo}

    def done(spec: RunSpec, state: str | None, error: str | None) -> None:
        nonlocal count
        count += 1
        if state == SKIPPED:
            report.skipped.append(spec)
            say(f"[{count}/{total}] {spec.name}: skipped (another sweep finished it)")
            return
        minutes = (time.monotonic() - start[spec.run_dir]) / 60
        # A queued run's clock starts with the sweep: prefer the run's own wall time.
        wall = read_status(spec.run_dir).get("wall_time_s")
        if isinstance(wall, (int, float)):
            minutes = float(wall) / 60
        if error is None:
            report.ran.append((spec, str(state)))
            say(f"[{count}/{total}] {spec.name}: {state} ({minutes:.1f} min)")
        else:
            report.failed.append((spec, error))
            say(f"[{count}/{total}] {spec.name}: FAILED: {error}")

    for spec in todo:
        if spec.resume:
            say(f"resume {spec.name}")
    if not todo:
        return report
    if backend == "ray":
        _run_ray(todo, run_fn, workers, address, cpus_per_run, done)
    elif workers == 1:
        for spec in todo:
            start[spec.run_dir] = time.monotonic()
            try:
                state = run_fn(spec)
            except Exception as exc:  # as in the pool and on Ray: that run failed, go on
                done(spec, None, _failure(exc))
            else:
                done(spec, state, None)
    else:
        _run_pool(todo, run_fn, workers, done)
    return report


def _run_pool(
    todo: Sequence[RunSpec],
    run_fn: RunFn,
    workers: int,
    done: Callable[[RunSpec, str | None, str | None], None],
) -> None:
    # "spawn": workers start clean (no inherited locks or threads), the same on every OS.
    pool = ProcessPoolExecutor(
        max_workers=min(workers, len(todo)),
        mp_context=get_context("spawn"),
        initializer=signals.worker_init,
    )
    pending: dict[Future[str], RunSpec] = {pool.submit(_call, run_fn, s): s for s in todo}
    try:
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                spec = pending.pop(fut)
                try:
                    done(spec, fut.result(), None)
                except Exception as exc:  # a worker's failure is that run's failure
                    done(spec, None, _failure(exc))
    except KeyboardInterrupt:
        # Each worker stops its run (which checkpoints) and exits; wait for all of them,
        # so nothing keeps training after the sweep says it stopped.
        for fut in pending:
            fut.cancel()
        signals.stop_workers(p.pid for p in list(getattr(pool, "_processes", {}).values()))
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _run_ray(
    todo: Sequence[RunSpec],
    run_fn: RunFn,
    workers: int,
    address: str | None,
    cpus_per_run: float,
    done: Callable[[RunSpec, str | None, str | None], None],
) -> None:
    try:
        import ray
    except ImportError as exc:
        raise AgvmarlError("--backend ray needs Ray: pip install 'agvmarl[ray]'") from exc
    started = False
    if not ray.is_initialized():
        # ray.init makes SIGTERM exit at once; the sweep's own handler stops the runs first.
        with signals.keep_signal_handlers():
            if address:
                ray.init(address=address, log_to_driver=False)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        task = ray.remote(num_cpus=cpus_per_run, max_retries=0)(_call)
        pending = {task.remote(run_fn, spec): spec for spec in todo}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    spec = pending.pop(ref)
                    try:
                        done(spec, ray.get(ref), None)
                    except Exception as exc:  # RayTaskError wraps the run's own error
                        done(spec, None, _failure(getattr(exc, "cause", None) or exc))
        except KeyboardInterrupt:
            _cancel_ray(ray, list(pending))
            raise
    finally:
        if started:
            ray.shutdown()


def _cancel_ray(ray: Any, refs: list[Any]) -> None:
    """Stop Ray tasks the way pool workers stop, before ``ray.shutdown`` kills them.

    A non-forced cancel raises KeyboardInterrupt in a running task, so ``run_one`` stops
    its run (which checkpoints); a queued task just never starts. Then wait for them, as
    long as a stopped run may take: a worker killed by the shutdown stops nothing cleanly
    (its run dies or trains on), so no checkpoint is written and ``status.json`` says running.
    """
    for ref in refs:
        with contextlib.suppress(Exception):  # finished meanwhile, or already gone
            ray.cancel(ref, force=False)
    if refs:
        ray.wait(refs, num_returns=len(refs), timeout=signals.STOP_GRACE_S + 30)


# ---------------------------------------------------------------------------- manifest
def check_manifest(
    out: str | Path, preset: str | None, overrides: Sequence[str], synthetic: bool = False
) -> dict[str, Any]:
    """``OUT/sweep.yaml`` as a dict ({} if none), after checking that this sweep's preset,
    ``--set`` values and synthetic flag are the ones it recorded (ConfigError if not)."""
    out = Path(out)
    path = out / "sweep.yaml"
    if not path.is_file():
        return {}
    old = load_yaml_mapping(path)
    for key, new in (
        ("preset", preset),
        ("overrides", sorted(overrides)),
        ("synthetic", synthetic),
    ):
        was = sorted(old.get(key) or []) if key == "overrides" else old.get(key)
        if was != new:
            raise ConfigError(
                f"{out} was swept with {key}={old.get(key)!r}, not {new!r}; "
                "use another --out to compare configurations"
            )
    return old


def write_manifest(
    out: str | Path,
    algos: Sequence[str],
    layouts: Sequence[str],
    seeds: Sequence[int],
    preset: str | None,
    overrides: Sequence[str],
    synthetic: bool = False,
) -> Path:
    """Record the sweep in ``OUT/sweep.yaml``; the grid may grow, the configuration may not.

    Re-running into the same folder with another preset or other ``--set`` values would mix
    configurations in one figure, so that is a ConfigError.
    """
    out = Path(out)
    old = check_manifest(out, preset, overrides, synthetic)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "sweep.yaml"

    def union(key: str, new: Sequence[Any]) -> list[Any]:
        items = list(old.get(key, []))
        return items + [x for x in new if x not in items]

    data = {
        "algos": union("algos", algos),
        "layouts": union("layouts", layouts),
        "seeds": union("seeds", list(seeds)),
        "preset": preset,
        "overrides": list(overrides),
        "synthetic": synthetic,
        "created": old.get("created", time.strftime("%Y-%m-%dT%H:%M:%S")),
        "updated": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path
