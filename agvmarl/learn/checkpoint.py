"""Reading and writing checkpoints; every failure becomes a one-line CheckpointError.

A run keeps two files in ``RUN/checkpoints/`` (:mod:`agvmarl.rundir`):

* ``model.pt``: the networks and the shapes and config needed to rebuild them (small; what
  :func:`agvmarl.learn.load_learned_policy` reads);
* ``last.pt``: everything to continue training exactly (networks, targets, optimiser,
  replay buffer, environments, random generators, counters).

Both hold only tensors and plain data (dicts, lists, tuples, str, bytes, numbers, None) and
are loaded with torch's ``weights_only`` unpickler, which constructs nothing else: a
checkpoint from elsewhere cannot run code. NumPy arrays, which that unpickler refuses, are
stored as ``{"__ndarray__": dtype, "shape": [...], "data": uint8 tensor}``
(:func:`to_plain`) and come back as arrays of the same dtype and bytes
(:func:`from_plain`). A file that holds other objects is refused, naming them, without
being unpickled.

Format versions: 1 stored the simulator pickled in ``last.pt`` (which needed the full
unpickler); 2 (:data:`FORMAT_VERSION`) stores it as arrays. ``model.pt`` did not change, so
a version-1 ``model.pt`` still loads (eval, heat maps); a version-1 ``last.pt`` is refused
with a message saying the format changed.

Each file has a sidecar ``<name>.sha256`` with its SHA-256, written with it and checked by
:func:`load`, so a damaged file (a flipped byte, an incomplete copy) is refused instead of
loading silently. A file without a sidecar (runs from before digests) is loaded unchecked.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import IO, Any, cast

import numpy as np
import torch

from agvmarl import rundir
from agvmarl.errors import CheckpointError, ConfigError
from agvmarl.learn.config import check_device

# The version written; 2: last.pt holds only tensors and plain data (1: a pickled simulator).
FORMAT_VERSION = 2
# The versions a model.pt may have (its contents were weights_only-safe from the start).
MODEL_FORMATS = (1, 2)
# The versions of last.pt that --resume reads.
RESUME_FORMATS = (2,)
DIGEST_SUFFIX = ".sha256"
_NDARRAY = "__ndarray__"  # the key marking an encoded NumPy array (to_plain)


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


def to_plain(obj: Any) -> Any:
    """``obj`` with every NumPy array and scalar, inside dicts, lists and tuples, replaced by
    ``{"__ndarray__": dtype, "shape": [...], "data": its bytes as a uint8 tensor}`` (a
    scalar has ``"shape": None``), which torch's ``weights_only`` unpickler accepts; exact
    for every dtype (uint64 seeds included). Object arrays raise TypeError: they cannot be
    stored safely."""
    if isinstance(obj, np.ndarray | np.generic):
        array = np.asarray(obj)
        if array.dtype.hasobject:
            raise TypeError("an object array cannot be stored in a checkpoint")
        shape = None if isinstance(obj, np.generic) else list(array.shape)
        if not (array.flags.c_contiguous and array.flags.writeable):
            array = array.copy()  # torch shares the memory and wants it writable
        data = torch.from_numpy(array.reshape(-1).view(np.uint8))  # no copy
        return {_NDARRAY: array.dtype.str, "shape": shape, "data": data}
    if isinstance(obj, dict):
        return {key: to_plain(value) for key, value in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(to_plain(value) for value in obj)
    return obj


def from_plain(obj: Any) -> Any:
    """The inverse of :func:`to_plain`: encoded arrays become (writable) arrays again;
    ValueError for an encoding that does not describe one."""
    if isinstance(obj, dict):
        if _NDARRAY in obj:
            dtype, shape, data = np.dtype(obj[_NDARRAY]), obj["shape"], obj["data"]
            if dtype.hasobject:
                raise ValueError("an object array in a checkpoint")
            if not (torch.is_tensor(data) and data.dtype == torch.uint8 and data.dim() == 1):
                raise ValueError("an array's data is not a uint8 tensor")
            array = data.cpu().numpy().view(dtype)  # map_location may have moved it
            return array[0] if shape is None else array.reshape(shape).copy()
        return {key: from_plain(value) for key, value in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(from_plain(value) for value in obj)
    return obj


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
                data = {"format_version": FORMAT_VERSION, **to_plain(obj)}
                torch.save(data, cast(IO[bytes], out))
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
    path: str | Path,
    device: str | torch.device = "cpu",
    weights_only: bool = True,
    formats: Collection[int] = MODEL_FORMATS,
) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save`, of one of the format versions ``formats``
    (:data:`RESUME_FORMATS` for ``last.pt``), NumPy arrays decoded (:func:`from_plain`).

    Only tensors and plain data are unpickled: a file that holds other objects is refused
    (CheckpointError naming them), never executed. ``weights_only=False`` is the full
    unpickler, for files of your own only; agvmarl never uses it.
    """
    path = Path(path)
    device = resolve_device(device)  # a bad device is not the checkpoint's fault
    if not path.is_file():
        raise CheckpointError(f"{path}: no checkpoint there")
    verify(path)
    try:
        obj = torch.load(path, map_location=device, weights_only=weights_only)
    except pickle.UnpicklingError:
        raise _refusal(path) from None
    except Exception as exc:  # truncated, not a torch file, ...
        raise CheckpointError(
            f"{path}: corrupted or unreadable checkpoint ({type(exc).__name__})"
        ) from None
    version = obj.get("format_version") if isinstance(obj, dict) else None
    if version not in formats:
        if isinstance(version, int) and version in MODEL_FORMATS:
            raise _old_format(path, version)
        raise CheckpointError(
            f"{path}: not an agvmarl learner checkpoint (format version "
            f"{' or '.join(map(str, formats))} expected)"
        )
    try:
        return cast(dict[str, Any], from_plain(obj))
    except (ValueError, TypeError, KeyError) as exc:
        raise CheckpointError(f"{path}: corrupted checkpoint (a bad array: {exc})") from None


def _old_format(path: Path, version: object) -> CheckpointError:
    return CheckpointError(
        f"{path}: a checkpoint of the old format (version {version}, which stored the "
        f"simulator as a pickle); this agvmarl resumes only format "
        f"{' or '.join(map(str, RESUME_FORMATS))}, loaded without unpickling code: start the "
        "run again in a new --out (its model.pt still loads for eval and heat maps)"
    )


def _refusal(path: Path) -> CheckpointError:
    """Why torch's weights_only unpickler refused ``path``: the objects it holds, listed
    without unpickling them. NumPy's only: a ``last.pt`` of format 1 (its arrays)."""
    try:
        names = sorted(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception:
        names = []
    if not names:  # not what it holds, but how it is written
        return CheckpointError(f"{path}: corrupted or unreadable checkpoint (UnpicklingError)")
    if all(name.split(".")[0] == "numpy" for name in names):
        return _old_format(path, 1)
    shown = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
    return CheckpointError(
        f"{path}: unreadable as a checkpoint: it holds Python objects ({shown}) whose "
        "unpickling could run code, and agvmarl loads only tensors and plain data; it is not "
        "a checkpoint agvmarl wrote (it was not unpickled)"
    )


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
