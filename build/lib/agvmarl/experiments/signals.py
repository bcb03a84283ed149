"""How a sweep stops: the signals between the sweep, its workers and the runs they start.

A stop request (Ctrl-C, ``kill``, a closed terminal) reaches the sweep's main process,
which turns it into a KeyboardInterrupt; pool workers get SIGTERM from it; each run gets
exactly one SIGINT from whoever started it and :data:`STOP_GRACE_S` seconds to write its
checkpoint and exit.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
from collections.abc import Iterable, Iterator
from typing import Any

# Seconds a stopped run gets to finish its training step and write its checkpoint.
STOP_GRACE_S = 600.0

# What stops a sweep: Ctrl-C, `kill` or a scheduler, and a closed terminal or ssh session.
STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)

_stopping = False  # set in a pool worker once the sweep told it to stop


def stop_requested() -> bool:
    """True in a pool worker the sweep has told to stop (its queued runs must not start)."""
    return _stopping


def stop_child(proc: subprocess.Popen[bytes]) -> None:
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


def stop_workers(pids: Iterable[int]) -> None:
    """SIGTERM to pool worker processes: each stops its run (see :func:`worker_init`)."""
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, OSError):  # exited meanwhile
            os.kill(pid, signal.SIGTERM)


def default_signals() -> None:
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


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _worker_stop(signum: int, frame: Any) -> None:
    global _stopping
    _stopping = True
    raise KeyboardInterrupt


def worker_init() -> None:
    """Pool workers leave the terminal's Ctrl-C and hang-up to the parent, which sends
    SIGTERM (the runs themselves get default signals back, see default_signals)."""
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


@contextlib.contextmanager
def keep_signal_handlers() -> Iterator[None]:
    """Put back the Python handlers of STOP_SIGNALS that the block replaced (``ray.init``
    makes SIGTERM exit at once; the sweep's own handler must stop the runs first)."""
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
