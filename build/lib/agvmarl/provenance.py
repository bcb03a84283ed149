"""Which software produced a result: Python, platform, package versions, the git commit.

Written into every run's ``status.json`` and into the report, so a number can always be
traced to the code that made it.
"""

from __future__ import annotations

import importlib.metadata
import platform
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

_VERSIONED = (
    "agvmarl",
    "numpy",
    "torch",
    "gymnasium",
    "pettingzoo",
    "matplotlib",
    "pillow",
    "pyyaml",
    "ray",
    "tensorboard",
)


@lru_cache(maxsize=1)
def _cached_versions() -> tuple[tuple[str, str], ...]:
    return tuple(_collect().items())


def software_versions() -> dict[str, str]:
    """Python, the platform, the git commit and the installed versions of the packages used.

    Read from package metadata, so nothing heavy (torch) is imported; computed once per
    process.
    """
    return dict(_cached_versions())


def _collect() -> dict[str, str]:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in _VERSIONED:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
    commit = _git_commit()
    if commit:
        out["git commit"] = commit
    return out


def _git(here: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["git", "-C", str(here), *args], capture_output=True, text=True, timeout=10, check=False
    )


def _git_commit() -> str | None:
    """Short commit of the checkout agvmarl runs from, ``(modified)`` with local changes."""
    here = Path(__file__).resolve().parent
    try:
        proc = _git(here, "rev-parse", "--short", "HEAD")
        dirty = _git(here, "status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return None
    if proc.returncode != 0:
        return None
    return proc.stdout.strip() + (" (modified)" if dirty.stdout.strip() else "")
