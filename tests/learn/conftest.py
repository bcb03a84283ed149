"""Fixtures of the learner tests: tiny configurations that train in seconds."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tiny import TINY  # noqa: F401  (re-exported for the learner tests)

from agvmarl.learn.buffer import Chunks


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def random_chunks(
    S: int = 3,
    L: int = 4,
    burn: int = 2,
    N: int = 3,
    A: int = 5,
    obs_shape: tuple[int, ...] = (2, 9, 9),
    state_shape: tuple[int, ...] = (1, 20, 20),
    seed: int = 0,
) -> Chunks:
    """A random but well-formed training batch."""
    rng = np.random.default_rng(seed)
    W = burn + L + 1
    mask = rng.random((S, L + 1, N, A)) < 0.6
    mask[..., 0] = True
    return Chunks(
        obs=rng.random((S, W, N, *obs_shape), dtype=np.float32),
        reset=np.zeros((S, W), dtype=bool),
        state=rng.random((S, L + 1, *state_shape), dtype=np.float32),
        mask=mask,
        action=rng.integers(0, A, size=(S, L, N)),
        reward=rng.choice([-1 / N, 1 / N], size=(S, L, N)).astype(np.float32),
        global_reward=rng.random((S, L), dtype=np.float32),
        terminated=np.zeros((S, L), dtype=bool),
        valid=np.ones((S, L), dtype=bool),
        burn_in=burn,
    )
