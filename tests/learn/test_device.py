"""--device: a clear error without a GPU; training, checkpoints and resume on one if present."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from agvmarl.errors import ConfigError
from agvmarl.learn.api import train
from agvmarl.learn.envs import env_factory
from agvmarl.learn.policy import load_learned_policy

from .conftest import TINY


@pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU is present")
def test_cuda_without_a_gpu_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no CUDA GPU"):
        train("small", config={**TINY, "device": "cuda"}, out=tmp_path / "r")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_training_on_cuda_matches_the_saved_policy(tmp_path: Path) -> None:
    run = train("small", config={**TINY, "device": "cuda"}, out=tmp_path / "r")
    assert next(run.agent.parameters()).is_cuda
    assert run.evaluate(episodes=2).mean["collisions"] == 0
    gpu = load_learned_policy(tmp_path / "r", device="cuda")
    cpu = load_learned_policy(tmp_path / "r", device="cpu")
    env = env_factory("small", {"max_steps": 20}).make(2)
    env.reset(seed=3)
    gpu.reset(env)
    cpu.reset(env)
    np.testing.assert_allclose(gpu.q_values(env), cpu.q_values(env), rtol=1e-4, atol=1e-5)
    more = train(
        "small",
        config={**TINY, "device": "cuda", "total_steps": 10},
        out=tmp_path / "r",
        resume=True,
    )
    assert more.metrics[-1]["training_step"] == 10
