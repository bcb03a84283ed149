"""Counter-based randomness: every random draw is a hash of (seed, episode, step, purpose,
sub-draw, index).

An environment's trajectory therefore depends only on its own seed and actions, whether it
runs alone or in a batch of any size, and a draw needs no generator state (nothing to keep
in step between environments, nothing extra to pickle).
"""

from __future__ import annotations

import numpy as np

_U64 = np.uint64
GOLDEN = _U64(0x9E3779B97F4A7C15)  # 2**64 / golden ratio, SplitMix64's increment


class Draw:
    """Purposes of random draws (one independent stream each). Plain ints, not an IntEnum:
    the hot path draws a dozen times a step, and enum lookups cost microseconds there."""

    CHARGER = 0  # starting charging cells
    HEADING = 1  # starting headings
    ORDER = 2  # commit order of a step
    STATION = 3  # order in which stations are served in an assignment round
    SHELF = 4  # the shelf a station requests
    AGENT = 5  # the waiting AGV that gets a task
    STORAGE = 6  # the free storage cell a shelf goes back to
    RETURN = 7  # the charging cell an idle AGV heads for


def mix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on a uint64 array (a good 64-bit hash; wraps silently)."""
    x = (x ^ (x >> _U64(30))) * _U64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> _U64(27))) * _U64(0x94D049BB133111EB)
    return x ^ (x >> _U64(31))


def keys(
    seeds: np.ndarray,
    episode: np.ndarray,
    t: np.ndarray,
    purpose: int,
    shape: tuple[int, ...],
    sub: int = 0,
) -> np.ndarray:
    """``(E, *shape)`` uint64 random keys of one draw for E environments.

    Args:
        seeds: ``(E,)`` uint64 environment seeds.
        episode, t: ``(E,)`` episode counters and steps.
        purpose: what the draw is for (a :class:`Draw` value).
        shape: keys per environment (e.g. one per storage cell).
        sub: sub-draw (assignment round, station, …) within one step and purpose.
    """
    # (episode, step) and (purpose, sub-draw) are hashed as separate 64-bit words, so no
    # two draws share a stream whatever the number of steps or sub-draws.
    step_word = episode.astype(np.uint64) * _U64(0x100000000) + t.astype(np.uint64)
    draw_word = mix64(np.array([(purpose << 32) | sub], dtype=np.uint64) + GOLDEN)
    base = mix64(mix64(seeds ^ mix64(step_word + GOLDEN)) ^ draw_word)
    size = int(np.prod(shape)) if shape else 1
    idx = (np.arange(1, size + 1, dtype=np.uint64) * GOLDEN).reshape(shape)
    return mix64(base.reshape((-1,) + (1,) * len(shape)) + idx)
