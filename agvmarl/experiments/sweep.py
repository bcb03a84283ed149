"""Sweeps: the grid of (algorithm, layout, seed) runs, run locally or on a Ray cluster.

Each run is one run directory ``OUT/runs/<layout>/<algo>/seed<k>/`` made by one call of
:func:`run_one`, which shells out to the learners' ``agvmarl train`` (or the planners'
``agvmarl baseline`` for algos named ``planner:NAME``). A run whose ``status.json`` says
``finished`` is skipped; one that exists but did not finish is resumed (``--resume``), except
a learner run that stopped before its first checkpoint, which is moved aside and started
again. The backend only decides where ``run_one`` executes, so the results are the same
either way.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import yaml

from agvmarl.config import load_yaml_mapping, parse_override
from agvmarl.errors import AgvmarlError, ConfigError
from agvmarl.experiments.runs import layout_name
from agvmarl.rundir import MAX_RUN_SEED, files, read_status
from agvmarl.sim.layout import load_layout

LEARNER_ALGOS = ("qmix-local", "qmix", "vdn", "iql")
PAPER_PLANNERS = ("greedy", "whca", "pibt")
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
        return f"{Path(self.layout).stem}/{self.algo}/seed{self.seed}"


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


def _subcommand(name: str) -> argparse.ArgumentParser | None:
    """The parser of ``agvmarl NAME`` if some layer registers it, else None."""
    from agvmarl.cli import build_parser

    try:
        parser = build_parser()
    except Exception:  # a broken layer must not break the sweep's own messages
        return None
    for action in parser._subparsers._group_actions if parser._subparsers else []:
        choices = getattr(action, "choices", None) or {}
        if name in choices:
            return choices[name]
    return None


def _options(parser: argparse.ArgumentParser | None) -> dict[str, argparse.Action]:
    return {} if parser is None else dict(parser._option_string_actions)


def learner_algos() -> tuple[str, ...]:
    """The algorithms ``agvmarl train --algo`` accepts, or the paper's four by default."""
    action = _options(_subcommand("train")).get("--algo")
    if action is not None and action.choices:
        return tuple(action.choices)
    try:  # the learners name their algorithms by preset files
        from agvmarl.learn.config import preset_names

        algos = tuple(preset_names()[0])
    except Exception:  # absent or half-built learners: the paper's four
        return LEARNER_ALGOS
    return algos or LEARNER_ALGOS


def available_planners() -> tuple[str, ...]:
    """Planner names offered by ``agvmarl.planners``; empty when it is absent."""
    if importlib.util.find_spec("agvmarl.planners") is None:
        return ()
    action = _options(_subcommand("baseline")).get("--planner")
    if action is not None and action.choices:
        return tuple(action.choices)
    try:
        module = importlib.import_module("agvmarl.planners")
    except ImportError:
        return ()
    for attr in ("PLANNERS", "PLANNER_NAMES", "NAMES"):
        names = getattr(module, attr, None)
        if names:
            return tuple(names)
    func = getattr(module, "available_planners", None)
    return tuple(func()) if callable(func) else PAPER_PLANNERS


def learner_presets() -> tuple[str, ...] | None:
    """Run presets the learners ship (``quick``, ``paper``…), or None when unknown."""
    try:
        from agvmarl.learn.config import preset_names

        return tuple(preset_names()[1])
    except Exception:  # absent or half-built learners: cannot tell
        return None


def check_preset(preset: str | None) -> None:
    """ConfigError for a run preset the learners do not have (before any run starts)."""
    known = learner_presets()
    if preset is not None and known is not None and preset not in known:
        raise ConfigError(
            f"unknown preset {preset!r}; the learners offer: {', '.join(known) or 'none'}"
        )


def check_algos(algos: Sequence[str]) -> None:
    """ConfigError for an algorithm or planner name nobody provides."""
    known = learner_algos()
    planners: tuple[str, ...] | None = None
    for algo in algos:
        if algo.startswith("planner:"):
            if planners is None:
                planners = available_planners()
            name = algo.split(":", 1)[1]
            if not planners:
                raise ConfigError(f"{algo}: planners (agvmarl.planners) are not available")
            if name not in planners:
                raise ConfigError(f"unknown planner {name!r}; known: {', '.join(planners)}")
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
    if learner_algos_here and importlib.util.find_spec("agvmarl.learn") is not None:
        from agvmarl.learn.config import resolve_config
        from agvmarl.learn.envs import env_factory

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
        learner_keys: tuple[str, ...] = ()
        if importlib.util.find_spec("agvmarl.learn") is not None:
            from agvmarl.learn.config import KNOWN_KEYS as learner_keys
        for text, (key, _) in zip(overrides, pairs, strict=True):
            if not key.startswith("env.") and key.split(".")[0] not in learner_keys:
                raise ConfigError(
                    f"--set {text.strip()}: no run of this grid uses it (planners take only "
                    "env.KEY=VALUE, e.g. --set env.max_steps=200)"
                )
    if any(a.startswith("planner:") for a in algos):
        from agvmarl.sim.config import warehouse_config_from_overrides

        try:  # planners take the env.* keys only (see _overrides_for)
            warehouse_config_from_overrides(t for t in overrides if t.strip().startswith("env."))
        except ConfigError as exc:
            raise ConfigError(f"--set for the planners: {exc}") from None


def algo_dirname(algo: str) -> str:
    """Folder name of an algorithm: ``planner:pibt`` → ``planner-pibt`` (no colons in paths)."""
    return algo.replace(":", "-")


def build_grid(
    algos: Sequence[str],
    layouts: Sequence[str],
    seeds: Sequence[int],
    out: str | Path,
    preset: str | None = None,
    overrides: Sequence[str] = (),
    threads: int | None = None,
) -> list[RunSpec]:
    """All runs of the grid, layouts outermost; validates layouts and ``--set`` syntax."""
    for text in overrides:
        parse_override(text)
    for layout in layouts:
        load_layout(layout)  # LayoutError (one line) for a bad name or file
    root = Path(out).resolve()
    specs = []
    for layout in layouts:
        lay_dir = layout_name(layout)  # the name plots and tables use
        for algo in algos:
            for seed in seeds:
                run_dir = root / "runs" / lay_dir / algo_dirname(algo) / f"seed{seed}"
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
    """``agvmarl train …`` (or ``baseline …``) arguments for ``spec``.

    The options are taken from the command's own parser, so this follows whatever the
    learners and planners offer: a value goes to its own flag (``--algo``, ``--layout``,
    ``--seed``, ``--preset``) when the command has it, otherwise through ``--set key=value``.
    """
    command = "baseline" if spec.is_planner else "train"
    parser = _subcommand(command)
    if parser is None:
        package = "agvmarl.planners" if spec.is_planner else "agvmarl.learn"
        raise AgvmarlError(
            f"`agvmarl {command}` is not available: {package} does not "
            "register it in agvmarl/cli.py COMMAND_MODULES"
        )
    options = _options(parser)
    argv = [command]

    def put(key: str, value: Any, flags: Sequence[str]) -> None:
        for flag in flags:
            action = options.get(flag)
            if action is None:
                continue
            if action.choices and value not in action.choices:
                raise ConfigError(
                    f"agvmarl {command} {flag}: {value!r} is not one of "
                    f"{', '.join(map(str, action.choices))}"
                )
            argv.extend([flag, str(value)])
            return
        if "--set" not in options:
            raise AgvmarlError(
                f"agvmarl {command} has no option for {key} (no {flags[0]}, no --set)"
            )
        argv.extend(["--set", f"{key}={value}"])

    if spec.is_planner:
        put("planner", spec.algo.split(":", 1)[1], ["--planner"])
    else:
        put("algo", spec.algo, ["--algo"])
    put("layout", spec.layout, ["--layout"])
    put("seed", spec.seed, ["--seed"])
    if spec.preset and not spec.is_planner:  # run presets are the learners' (budgets)
        put("preset", spec.preset, ["--preset"])
    for text in _overrides_for(spec):
        if "--set" not in options:
            raise AgvmarlError(f"agvmarl {command} has no --set for {text!r}")
        argv.extend(["--set", text])
    out_flag = next((f for f in ("--out", "--run-dir", "--output") if f in options), None)
    if out_flag is None:
        raise AgvmarlError(f"agvmarl {command} has no --out option")
    argv.extend([out_flag, spec.run_dir])
    if "--no-progress" in options:  # a progress bar only garbles the log file
        argv.append("--no-progress")
    if spec.resume:
        if "--resume" in options:
            argv.append("--resume")
        else:
            print(
                f"agvmarl: warning: {spec.name}: `agvmarl {command}` has no --resume; "
                "running it again",
                file=sys.stderr,
            )
    return argv


def _overrides_for(spec: RunSpec) -> list[str]:
    """The ``--set`` values a run's command understands.

    Learners take them all. ``agvmarl baseline``'s ``--set`` holds warehouse options only,
    which the learners spell ``env.KEY``: those are passed on without the prefix and the
    learner-only keys (``lr``, ``total_steps``, …) are left out.
    """
    if not spec.is_planner:
        return list(spec.overrides)
    return [text[len("env.") :] for text in spec.overrides if text.startswith("env.")]


LOCK_NAME = ".sweep.lock"


@contextlib.contextmanager
def _run_lock(run_dir: Path) -> Iterator[int]:
    """An exclusive lock on the run directory, so two sweeps never run the same run.

    Yields the lock's file descriptor, which ``run_one`` hands down to the run's process:
    an flock belongs to the open file and lasts until every process holding it has closed
    it, so the lock lives as long as the run does, even when the sweep dies without
    cleaning up (SIGKILL, an OOM kill).
    """
    import fcntl

    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / LOCK_NAME).open("w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            raise AgvmarlError(f"{run_dir}: another process is running this run") from exc
        # No LOCK_UN on the way out: it would release a still running child's lock too.
        # Closing our descriptor leaves the lock to whoever still holds it.
        yield fh.fileno()


def require_backends(specs: Sequence[RunSpec]) -> None:
    """Fail early, with one line, when the learners or planners a grid needs are absent."""
    if any(not s.is_planner for s in specs) and importlib.util.find_spec("agvmarl.learn") is None:
        raise AgvmarlError(
            "training needs the learners (agvmarl.learn), which are not in this "
            "checkout; try `--synthetic` to test the pipeline"
        )
    if any(s.is_planner for s in specs) and importlib.util.find_spec("agvmarl.planners") is None:
        raise AgvmarlError("planner:NAME runs need agvmarl.planners, which is not in this checkout")
    for command, needed in (
        ("train", any(not s.is_planner for s in specs)),
        ("baseline", any(s.is_planner for s in specs)),
    ):
        if needed and _subcommand(command) is None:
            raise AgvmarlError(
                f"`agvmarl {command}` is not registered (agvmarl/cli.py COMMAND_MODULES)"
            )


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


def _default_signals() -> None:
    """In the run's process, between fork and exec: SIGINT and SIGTERM back to defaults.

    An ignored signal stays ignored across exec (pool workers ignore SIGINT, and so does a
    job a shell script starts with ``&``), and Python then installs no Ctrl-C handler: the
    run would miss the sweep's stop request until the trainer's own handler is up, and a
    planner would miss it for good. Handlers, unlike SIG_IGN, are reset by exec anyway.
    The signal mask is inherited too, and a Ray worker blocks SIGINT: unblock both.
    Only plain signal calls here: this runs in a fork of a process that may have threads.
    """
    sigs = (signal.SIGINT, signal.SIGTERM)
    for sig in sigs:
        signal.signal(sig, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, sigs)


def run_one(spec: RunSpec) -> str:
    """Train (or evaluate a planner for) one run; returns its final ``status.json`` state.

    Shells out to ``python -m agvmarl.cli train …`` so each run has its own process (torch
    state, memory) wherever it executes; the output goes to ``RUN/sweep.log``. Returns
    ``SKIPPED`` when another sweep finished the run since it was planned.
    """
    if _stopping:  # a run queued in a worker after the sweep was stopped
        raise KeyboardInterrupt
    run_dir = Path(spec.run_dir)
    env = dict(os.environ)
    if spec.threads:
        for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            env.setdefault(var, str(spec.threads))
    with _run_lock(run_dir) as lock_fd:
        # The plan may be stale: another sweep may have started or finished this run since.
        # Only now, under the lock, is the state certain to stay as read.
        state = run_state(run_dir)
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
                preexec_fn=_default_signals,
            )
            try:
                # Polled, not proc.wait(): Ray's cancel raises KeyboardInterrupt only when
                # Python code runs, and a blocking wait would never let it in.
                while proc.poll() is None:
                    time.sleep(0.2)
            except KeyboardInterrupt:
                _stop_child(proc)
                raise
    if proc.returncode != 0:
        tail = log_path.read_text(errors="replace").strip().splitlines()[-1:]
        raise AgvmarlError(
            f"{spec.name}: agvmarl {argv[0]} exited with {proc.returncode}"
            + (f": {tail[0]}" if tail else "")
            + f" (see {log_path})"
        )
    return str(read_status(run_dir).get("state", "unknown"))


# Seconds a stopped run gets to finish its training step and write its checkpoint.
STOP_GRACE_S = 600.0

# What stops a sweep: Ctrl-C, `kill` or a scheduler, and a closed terminal or ssh session.
STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)


def _stop_child(proc: subprocess.Popen[bytes]) -> None:
    """Ask a run to stop like Ctrl-C does (it checkpoints) and wait for it to exit."""
    old = {}
    if threading.current_thread() is threading.main_thread():  # e.g. not in a Ray task thread
        old = {sig: signal.signal(sig, signal.SIG_IGN) for sig in STOP_SIGNALS}
    try:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=STOP_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


_stopping = False  # set in a pool worker once the sweep told it to stop


def _worker_stop(signum: int, frame: Any) -> None:
    global _stopping
    _stopping = True
    raise KeyboardInterrupt


def _worker_init() -> None:
    """Pool workers leave the terminal's Ctrl-C and hang-up to the parent, which sends
    SIGTERM (the runs themselves get default signals back, see _default_signals)."""
    for sig in STOP_SIGNALS:
        signal.signal(sig, _worker_stop if sig == signal.SIGTERM else signal.SIG_IGN)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Treat SIGTERM (``kill``, a scheduler) and SIGHUP (a closed terminal or ssh session)
    like Ctrl-C while the sweep runs. A SIGHUP ignored on purpose (``nohup``) stays so."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = [signal.SIGTERM]
    hup = getattr(signal, "SIGHUP", None)
    if hup is not None and signal.getsignal(hup) is not signal.SIG_IGN:
        sigs.append(hup)
    old = {sig: signal.signal(sig, _raise_interrupt) for sig in sigs}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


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
        initializer=_worker_init,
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
        for process in list(getattr(pool, "_processes", {}).values()):
            with contextlib.suppress(ProcessLookupError, OSError):
                os.kill(process.pid, signal.SIGTERM)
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
        with _keep_signal_handlers():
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


@contextlib.contextmanager
def _keep_signal_handlers() -> Iterator[None]:
    """Put back the Python handlers of STOP_SIGNALS that the block replaced."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in old.items():
            if handler is not None:  # None: set outside Python, cannot be put back
                signal.signal(sig, handler)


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
        ray.wait(refs, num_returns=len(refs), timeout=STOP_GRACE_S + 30)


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
