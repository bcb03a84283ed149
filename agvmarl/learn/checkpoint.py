"""Reading and writing checkpoints; every failure becomes a one-line CheckpointError.

A run keeps two files in ``RUN/checkpoints/``:

* ``model.pt``: the networks and the shapes and config needed to rebuild them (small; what
  :func:`agvmarl.learn.load_policy` reads);
* ``last.pt``: everything to continue training exactly (networks, targets, optimiser,
  replay buffer, environments, random generators, counters).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from agvmarl.errors import CheckpointError

FORMAT_VERSION = 1


def save(obj: dict[str, Any], path: Path) -> None:
    """Write atomically (a reader never sees half a file, Ctrl-C never corrupts it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format_version": FORMAT_VERSION, **obj}, tmp)
    os.replace(tmp, path)


def load(
    path: str | Path, device: str | torch.device = "cpu", weights_only: bool = True
) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save`.

    ``weights_only`` (the default, for ``model.pt``) unpickles only tensors and plain
    containers, so a model file from elsewhere cannot run code; ``last.pt`` holds the
    environments and random generators and needs the full unpickler (your own runs only).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint there")
    try:
        obj = torch.load(path, map_location=device, weights_only=weights_only)
    except Exception as exc:  # truncated, not a torch file, unpickling error, ...
        raise CheckpointError(
            f"{path}: corrupted or unreadable checkpoint ({type(exc).__name__})"
        ) from None
    if not isinstance(obj, dict) or obj.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: not an agvmarl learner checkpoint (format version {FORMAT_VERSION} expected)"
        )
    return obj


def load_into(module: torch.nn.Module, state: Any, path: Path, what: str) -> None:
    """``module.load_state_dict(state)`` with a CheckpointError on mismatch."""
    try:
        module.load_state_dict(state)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(
            f"{path}: {what} does not match the configuration ({first})"
        ) from None
