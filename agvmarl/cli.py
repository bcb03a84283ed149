"""The ``agvmarl`` command. Each layer registers its own subcommands here."""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from collections.abc import Sequence

# Only light imports here: the layers' modules (numpy, torch) load in build_parser, while
# stop signals are held (see main).
from agvmarl.errors import AgvmarlError, ConfigError

# Modules with a ``register(subparsers)`` function that adds subcommands whose handler is
# stored as ``func`` in the parsed namespace.
COMMAND_MODULES = (
    "agvmarl.sim.cli",
    "agvmarl.experiments.cli",
    "agvmarl.learn.cli",
    "agvmarl.planners.cli",
)

# The modules of pyproject.toml's optional dependencies: module -> (distribution, extra). A
# command that fails to import one says which extra installs it instead of a traceback
# (tests/test_packaging.py keeps this equal to the extras of pyproject.toml).
OPTIONAL_MODULES: dict[str, tuple[str, str]] = {
    "torch": ("torch", "learn"),
    "tensorboard": ("tensorboard", "learn"),
    "rich": ("rich", "learn"),
    "matplotlib": ("matplotlib", "experiments"),
    "PIL": ("pillow", "experiments"),
    "ray": ("ray", "ray"),
    "rware": ("rware", "bench"),
    "onnx": ("onnx", "export"),
    "torchrl": ("torchrl", "torchrl"),
}


def missing_extra(exc: BaseException | None) -> tuple[str, str] | None:
    """``(distribution, extra)`` when ``exc`` is, or was raised from or while handling, the
    failed import of an optional dependency (``("torch", "learn")``); None for any other
    error. The chain is followed as a traceback shows it (``raise … from None`` hides it)."""
    seen: set[int] = set()  # a chain set by hand may loop
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, ModuleNotFoundError) and exc.name:
            found = OPTIONAL_MODULES.get(exc.name.partition(".")[0])
            if found is not None:
                return found
        exc = _shown_cause(exc)
    return None


def _shown_cause(exc: BaseException) -> BaseException | None:
    """The exception a traceback of ``exc`` shows before it, if any."""
    if exc.__cause__ is not None or exc.__suppress_context__:
        return exc.__cause__
    return exc.__context__


def add_overrides_argument(parser: argparse.ArgumentParser, help: str) -> None:
    """The ``--set KEY=VALUE`` option (repeatable) that every configurable command takes."""
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help=help
    )


def add_planner_options_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--option KEY=VALUE`` option (repeatable) of the commands that run a planner."""
    parser.add_argument(
        "--option",
        dest="options",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="planner option, e.g. --option window=12",
    )


def seed_type(text: str) -> int:
    """argparse type of every ``--seed``: an integer in 0 … 2**63 − 1."""
    from agvmarl.config import check_seed

    try:
        return check_seed(int(text), "the seed")
    except ValueError as exc:  # int() of a non-number, or ConfigError (a ValueError too)
        message = str(exc) if isinstance(exc, ConfigError) else f"not an integer: {text!r}"
        raise argparse.ArgumentTypeError(message) from None


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="agvmarl", description="MARL route control of AGVs in fulfillment warehouses."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


_STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)


def main(argv: Sequence[str] | None = None) -> int:
    # A stop (Ctrl-C, a sweep's SIGINT) that lands while numpy or torch are still importing
    # surfaces as a traceback from inside them, or even as an ImportError. Hold stop signals
    # until the parser is built; one that came meanwhile is then taken below, like any other.
    # The mask holds them for this thread only: the kernel hands a process's signal to any
    # thread that does not block it (one an imported library started), and Python then runs
    # the handler here at once. So the handlers only note the signal while the parser is
    # built, and it is raised again afterwards.
    held = hasattr(signal, "pthread_sigmask")
    in_main = threading.current_thread() is threading.main_thread()
    noted: list[int] = []
    if held:
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    if in_main:
        old_handlers = {
            sig: signal.signal(sig, lambda n, _f: noted.append(n)) for sig in _STOP_SIGNALS
        }
    try:
        try:
            parser = build_parser()
        finally:
            if in_main:
                for sig, handler in old_handlers.items():
                    signal.signal(sig, handler)
            if held:
                signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
        if noted:  # as if it came now: SIGINT raises KeyboardInterrupt, SIGTERM ends us
            signal.raise_signal(noted[0])
        args = parser.parse_args(argv)
        return int(args.func(args) or 0)
    except AgvmarlError as exc:
        message = str(exc)
        found = missing_extra(_shown_cause(exc))
        if found is not None and "pip install" not in message:
            message += f"; pip install 'agvmarl[{found[1]}]' installs it"
        print(f"agvmarl: error: {message}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:  # an optional dependency (an extra) is not installed
        found = missing_extra(exc)
        if found is None:
            raise
        distribution, extra = found
        print(
            f"agvmarl: error: this command needs {distribution}, which is not installed: "
            f"pip install 'agvmarl[{extra}]'",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        print("agvmarl: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into e.g. `head`
        sys.stderr.close()
        return 0
    except OSError as exc:  # a path that cannot be read or written: name it, no traceback
        if os.environ.get("AGVMARL_TRACEBACK"):  # for bug reports: the whole story
            raise
        print(f"agvmarl: error: {os_error_text(exc)}", file=sys.stderr)
        return 2


def os_error_text(exc: OSError) -> str:
    """``PATH: what went wrong`` for an OSError, with a hint for a file where a folder goes."""
    where = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None)
    what = exc.strerror or str(exc)
    if isinstance(exc, (FileExistsError, NotADirectoryError)):
        what += " (a file is where a folder must go)"
    elif isinstance(exc, IsADirectoryError):
        what += " (a folder is where a file must go)"
    return f"{where}: {what}" if where else what


if __name__ == "__main__":
    sys.exit(main())
