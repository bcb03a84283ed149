"""Counter-based randomness: every random draw is a hash of (seed, episode, step, purpose,
sub-draw, index).

An environment's trajectory therefore depends only on its own seed and actions, whether it
runs alone or in a batch of any size, and a draw needs no generator state (nothing to keep
in step between environments, nothing extra to pickle).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from agvmarl.sim import kernels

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
    EXPLORE = 8  # ε-greedy exploration in ``choose`` (no generator given)


# The constants as 0-d arrays: NumPy applies them to small arrays faster than as scalars.
_S30, _S27, _S31 = (np.array(k, dtype=np.uint64) for k in (30, 27, 31))
_M1 = np.array(0xBF58476D1CE4E5B9, dtype=np.uint64)
_M2 = np.array(0x94D049BB133111EB, dtype=np.uint64)
_G = np.array(GOLDEN)
_STEP_SHIFT = np.array(0x100000000, dtype=np.uint64)


def mix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64 finaliser on a uint64 array (a good 64-bit hash; wraps silently)."""
    x = (x ^ (x >> _S30)) * _M1
    x = (x ^ (x >> _S27)) * _M2
    return x ^ (x >> _S31)


@lru_cache(maxsize=4096)
def _draw_word(purpose: int, sub: int) -> np.ndarray:
    """``(1,)`` uint64 hash of (purpose, sub-draw), the same for every environment and step."""
    word = mix64(np.array([(purpose << 32) | sub], dtype=np.uint64) + _G)
    word.flags.writeable = False
    return word


@lru_cache(maxsize=256)
def _index_words(shape: tuple[int, ...]) -> np.ndarray:
    """``shape`` uint64: (index + 1) * GOLDEN, what tells the keys of one draw apart."""
    size = int(np.prod(shape)) if shape else 1
    idx = (np.arange(1, size + 1, dtype=np.uint64) * _G).reshape(shape)
    idx.flags.writeable = False
    return idx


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
    jit = kernels.compiled()
    if jit is not None:
        size = math.prod(shape)
        word = _draw_word(purpose, sub)[0]
        return jit.keys(seeds, episode, t, word, size).reshape((seeds.size, *shape))
    # (episode, step) and (purpose, sub-draw) are hashed as separate 64-bit words, so no
    # two draws share a stream whatever the number of steps or sub-draws.
    step_word = episode.astype(np.uint64) * _STEP_SHIFT + t.astype(np.uint64)
    base = mix64(mix64(seeds ^ mix64(step_word + _G)) ^ _draw_word(purpose, sub))
    return mix64(base.reshape((-1,) + (1,) * len(shape)) + _index_words(shape))


def uniform(keys_: np.ndarray) -> np.ndarray:
    """Floats in [0, 1) of the shape of ``keys_`` (uint64 keys): their top 53 bits."""
    return (keys_ >> np.uint64(11)).astype(np.float64) * 2.0**-53
