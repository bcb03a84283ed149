"""Reading and writing checkpoints; every failure becomes a one-line CheckpointError.

A run keeps two files in ``RUN/checkpoints/`` (:mod:`agvmarl.rundir`):

* ``model.pt``: the networks and the shapes and config needed to rebuild them (small; what
  :func:`agvmarl.learn.load_learned_policy` reads);
* ``last.pt``: everything to continue training exactly (networks, targets, optimiser,
  replay buffer, environments, random generators, counters).

Each has a sidecar ``<name>.sha256`` with its SHA-256, written with it and checked by
:func:`load`, so a damaged file (a flipped byte, an incomplete copy) is refused instead of
loading silently. A file without a sidecar (runs from before digests) is loaded unchecked.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any, cast

import torch

from agvmarl import rundir
from agvmarl.errors import CheckpointError, ConfigError
from agvmarl.learn.config import check_device

FORMAT_VERSION = 1
DIGEST_SUFFIX = ".sha256"


class CheckpointWriteError(CheckpointError):
    """A checkpoint that could not be written (a full disk, a read-only folder, ...); the
    file it was to replace is left as it was. ``path``: that file; ``why``: the OS's words."""

    def __init__(self, path: Path, why: str) -> None:
        self.path, self.why = path, why
        super().__init__(f"cannot write {path}: {why}")


def digest_path(path: Path) -> Path:
    """The sidecar holding the SHA-256 of checkpoint ``path``."""
    return path.with_name(path.name + DIGEST_SUFFIX)


class _HashingFile:
    """A binary file that hashes what is written to it (torch.save streams into it)."""

    def __init__(self, fh: IO[bytes]) -> None:
        self.fh, self.sha = fh, hashlib.sha256()

    def write(self, data: bytes) -> int:
        self.sha.update(data)
        return self.fh.write(data)

    def flush(self) -> None:
        self.fh.flush()


def _os_reason(exc: BaseException) -> str:
    """The OS's words for why a write failed: the first OSError in the exception's chain
    (torch wraps it in RuntimeErrors), else the exception's first line."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, OSError):
            return seen.strerror or str(seen)
        seen = seen.__cause__ or seen.__context__
    return (str(exc).splitlines() or [type(exc).__name__])[0]


def save(obj: dict[str, Any], path: Path) -> None:
    """Write one checkpoint atomically (see :func:`save_together`)."""
    save_together([(obj, path)])


def save_together(items: Sequence[tuple[dict[str, Any], Path]]) -> None:
    """Write checkpoints atomically and together: each goes to ``<name>.tmp`` (synced to
    disk), and only once all are written do they replace the old files, so a reader never
    sees half a file and a failed write changes nothing. Each gets its SHA-256 sidecar.

    Raises CheckpointWriteError (naming the file and the OS error) when a file cannot be
    written, after removing every temporary file.
    """
    written: list[tuple[Path, Path, str]] = []
    tmps: list[Path] = []  # every temporary file made so far, to remove on failure
    path = Path()
    try:
        for obj, path in items:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(path.name + ".tmp")
            tmps.append(tmp)
            with tmp.open("wb") as fh:
                out = _HashingFile(fh)
                # torch.save only writes (and flushes) the stream it is given.
                torch.save({"format_version": FORMAT_VERSION, **obj}, cast(IO[bytes], out))
                fh.flush()
                os.fsync(fh.fileno())  # on disk before the rename makes it the checkpoint
            written.append((path, tmp, out.sha.hexdigest()))
        for path, tmp, digest in written:
            # The new digest first, then the file. The sidecar keeps the digests it held
            # (one of them the old file's), so a process killed between the two renames
            # leaves a file that matches.
            try:
                old = _recorded_digests(path)[:2]
            except CheckpointError:  # a damaged sidecar: this save replaces it
                old = []
            text = "".join(f"{d}  {path.name}\n" for d in [digest, *old])
            rundir.write_text_atomic(digest_path(path), text)
            os.replace(tmp, path)
    except BaseException as exc:
        for leftover in tmps:  # renamed ones are gone already
            with contextlib.suppress(OSError):
                leftover.unlink(missing_ok=True)
        if isinstance(exc, Exception):  # not Ctrl-C: that stays what it is
            raise CheckpointWriteError(path, _os_reason(exc)) from exc
        raise


def _recorded_digests(path: Path) -> list[str]:
    """The SHA-256 digests ``path``'s sidecar accepts ([] when there is none)."""
    side = digest_path(path)
    try:
        text = side.read_text()
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError) as exc:
        raise CheckpointError(f"{side}: cannot read the checkpoint's digest ({exc})") from None
    return [line.split()[0] for line in text.splitlines() if line.strip()]


def file_digest(path: Path) -> str:
    """The SHA-256 of a file, as hex."""
    sha = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            sha.update(block)
    return sha.hexdigest()


def verify(path: Path) -> None:
    """CheckpointError if ``path`` does not match the SHA-256 recorded when it was written;
    nothing if it has no sidecar (a run from before digests)."""
    recorded = _recorded_digests(path)
    if not recorded:
        return
    try:
        actual = file_digest(path)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read ({exc.strerror})") from None
    if actual not in recorded:
        raise CheckpointError(
            f"{path}: corrupted: its SHA-256 is not the one recorded in {digest_path(path).name} "
            "when it was written (a damaged disk or an incomplete copy?)"
        )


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
    verify(path)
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
