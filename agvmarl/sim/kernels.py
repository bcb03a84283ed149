"""Which implementation runs the simulator's hot loops: compiled (Numba) or plain NumPy.

Both give bit-identical results; the NumPy code stays as the readable reference and the
oracle of the tests (tests/sim/test_kernels.py runs trajectories under both and compares
every array). The compiled kernels live in :mod:`agvmarl.sim.jit`, imported on first use
(importing Numba costs about half a second, which commands that never step a warehouse
should not pay).

The environment variable ``AGVMARL_KERNELS`` picks one of :data:`KERNELS` (default
``numba``); :func:`use` switches for a block of code (tests, benchmarks).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType

from agvmarl.errors import ConfigError

ENV_VAR = "AGVMARL_KERNELS"
# The implementations, name -> what runs the hot loops.
KERNELS: dict[str, str] = {
    "numba": "kernels compiled by Numba (agvmarl/sim/jit.py), cached on disk",
    "numpy": "vectorised NumPy only (the reference)",
}
DEFAULT = "numba"

_active: str | None = None  # None: read ENV_VAR on first use
_jit: ModuleType | None = None


def _check(name: str, source: str) -> str:
    if name not in KERNELS:
        raise ConfigError(f"{source} must be one of {', '.join(KERNELS)}, got {name!r}")
    return name


def active() -> str:
    """The name of the kernels in use (``AGVMARL_KERNELS``, or what :func:`use` set)."""
    global _active
    if _active is None:
        _active = _check(os.environ.get(ENV_VAR, DEFAULT) or DEFAULT, ENV_VAR)
    return _active


def compiled() -> ModuleType | None:
    """:mod:`agvmarl.sim.jit` when the compiled kernels are in use, else None (NumPy)."""
    global _jit
    if active() != "numba":
        return None
    if _jit is None:
        try:
            from agvmarl.sim import jit
        except ImportError as exc:  # numba is a base dependency, so this is a broken install
            raise ConfigError(
                f"{ENV_VAR}=numba needs numba ({exc}); install it or set {ENV_VAR}=numpy"
            ) from exc
        _jit = jit
    return _jit


@contextmanager
def use(name: str) -> Iterator[None]:
    """Run the block with the kernels ``name`` (a key of :data:`KERNELS`)."""
    global _active
    previous = active()
    _active = _check(name, "kernels")
    try:
        yield
    finally:
        _active = previous
