"""Reading and writing checkpoints; every failure becomes a one-line CheckpointError.

A run keeps two files in ``RUN/checkpoints/`` (:mod:`agvmarl.rundir`):

* ``model.pt``: the networks and the shapes and config needed to rebuild them (small; what
  :func:`agvmarl.learn.load_learned_policy` reads);
* ``last.pt``: everything to continue training exactly (networks, targets, optimiser,
  replay buffer, environments, random generators, counters).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from agvmarl.errors import CheckpointError, ConfigError
from agvmarl.learn.config import check_device

FORMAT_VERSION = 1


def save(obj: dict[str, Any], path: Path) -> None:
    """Write atomically (a reader never sees half a file, Ctrl-C never corrupts it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format_version": FORMAT_VERSION, **obj}, tmp)
    os.replace(tmp, path)


def resolve_device(name: str | torch.device) -> torch.device:
    """The torch device ``name`` (cpu, cuda, cuda:N, mps), refused unless torch has it here."""
    if isinstance(name, torch.device):
        return name
    check_device(name)
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r} requested but torch finds no CUDA GPU")
    if name.startswith("cuda:") and int(name[5:]) >= torch.cuda.device_count():
        raise ConfigError(f"device {name!r}: torch sees {torch.cuda.device_count()} CUDA GPU(s)")
    if name.startswith("mps") and not torch.backends.mps.is_available():
        raise ConfigError("device 'mps' requested but it is not available")
    return torch.device(name)


def load(
    path: str | Path, device: str | torch.device = "cpu", weights_only: bool = True
) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save`.

    ``weights_only`` (the default, for ``model.pt``) unpickles only tensors and plain
    containers, so a model file from elsewhere cannot run code; ``last.pt`` holds the
    environments and random generators and needs the full unpickler (your own runs only).
    """
    path = Path(path)
    device = resolve_device(device)  # a bad device is not the checkpoint's fault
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
        # torch's first line only says "Error(s) in loading ..."; the next names the tensor.
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        detail = "; ".join(lines[1:3] or lines[:1]) or type(exc).__name__
        more = f" (and {len(lines) - 3} more)" if len(lines) > 3 else ""
        raise CheckpointError(
            f"{path}: {what} does not match the configuration: {detail}{more}"
        ) from None
