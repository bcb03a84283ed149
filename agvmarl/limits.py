"""Size limits: what agvmarl refuses up front instead of dying with a MemoryError or running
for ever (docs/simulator.md, "Limits").

* **Memory.** A simulator batch, a run's replay buffer, networks and training batches are
  estimated before they are allocated, and refused (:class:`MemoryLimitError`, naming the
  estimate and the limit) when the estimate is above :func:`memory_limit`:
  ``MEMORY_FRACTION`` of the memory available now (``MemAvailable`` of ``/proc/meminfo``;
  the physical memory where that cannot be read), or ``AGVMARL_MEMORY_LIMIT_GB`` gigabytes
  (10^9 bytes) when that environment variable is set.
* **Counts.** At most :data:`MAX_STEPS` steps in an episode, :data:`MAX_EPISODES` episodes
  in one evaluation (they run as one batch), :data:`MAX_LAYOUT_CELLS` cells in a layout and
  :data:`MAX_LAYOUT_BYTES` bytes in a layout file (checked before it is read).
"""

from __future__ import annotations

import os
from collections.abc import Mapping

from agvmarl.errors import ConfigError

# Of the memory available when a run starts: the rest is left to the OS, other processes
# and what the estimates do not count (Python objects, temporaries of a step).
MEMORY_FRACTION = 0.8
MEMORY_LIMIT_ENV = "AGVMARL_MEMORY_LIMIT_GB"

# An episode longer than this is a typo (env.max_steps=1e12 would never end); ten million
# steps is hours of a planner on the small layout.
MAX_STEPS = 10_000_000
# Episodes of one evaluation, all simulated at once (one environment each).
MAX_EPISODES = 100_000
# Cells of a layout (1000 x 1000): a layout's distance tables grow with cells x targets.
MAX_LAYOUT_CELLS = 1_000_000
# Bytes of a layout file: room for every cell and a line end (CRLF) after each; a larger file
# cannot hold an acceptable layout and is refused before it is read.
MAX_LAYOUT_BYTES = 3 * MAX_LAYOUT_CELLS


class MemoryLimitError(ConfigError):
    """Something would not fit in memory. ``estimate`` and ``limit`` are in bytes."""

    def __init__(self, message: str, estimate: int, limit: int) -> None:
        self.estimate, self.limit = estimate, limit
        super().__init__(message)


def format_bytes(n: float) -> str:
    """``n`` bytes as ``"1.5 GB"`` (decimal units, three significant digits)."""
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1000
    raise AssertionError("unreachable")


def _available_bytes() -> tuple[int, str]:
    """Memory available now and what it is (``MemAvailable``, else physical memory)."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "available"
    except (OSError, ValueError, IndexError):
        pass
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        if pages > 0 and size > 0:
            return pages * size, "physical"
    except (OSError, ValueError, AttributeError):
        pass
    return 8 * 10**9, "assumed"  # neither can be read: a small machine's


def memory_limit() -> tuple[int, str]:
    """The memory limit in bytes, and how it was set (for messages)."""
    text = os.environ.get(MEMORY_LIMIT_ENV)
    if text is not None and text.strip():
        try:
            gb = float(text)
        except ValueError:
            gb = float("nan")
        if not gb > 0 or gb == float("inf"):
            raise ConfigError(f"{MEMORY_LIMIT_ENV} must be a positive number of GB, got {text!r}")
        return int(gb * 1e9), f"{MEMORY_LIMIT_ENV}={text.strip()}"
    available, what = _available_bytes()
    return int(available * MEMORY_FRACTION), (
        f"{MEMORY_FRACTION:.0%} of the {format_bytes(available)} of {what} memory; "
        f"set {MEMORY_LIMIT_ENV} to change it"
    )


def check_memory(parts: Mapping[str, int], what: str, advice: str = "") -> int:
    """The total of ``parts`` (name -> estimated bytes), or a :class:`MemoryLimitError`
    naming ``what``, the estimate (with its largest parts) and the limit if it is above
    :func:`memory_limit`. ``advice`` ends the message (what to lower)."""
    total = int(sum(parts.values()))
    limit, source = memory_limit()
    if total <= limit:
        return total
    largest = sorted(parts.items(), key=lambda kv: -kv[1])[:4]
    detail = ", ".join(f"{name} {format_bytes(n)}" for name, n in largest if n > 0)
    message = (
        f"{what} would need about {format_bytes(total)} of memory ({detail}), more than the "
        f"limit of {format_bytes(limit)} ({source})"
    )
    raise MemoryLimitError(message + (f"; {advice}" if advice else ""), total, limit)


def check_at_most(value: int, limit: int, what: str, why: str = "") -> int:
    """``value`` if it is at most ``limit``, else a ConfigError naming both (and ``why``)."""
    if value > limit:
        raise ConfigError(
            f"{what} must be at most {limit:_}, got {value:_}" + (f" ({why})" if why else "")
        )
    return value
