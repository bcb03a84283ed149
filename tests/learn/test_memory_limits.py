"""A run whose buffers would not fit in memory is refused before anything large is
allocated, with the estimate and the limit; normal runs are accepted."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from agvmarl import limits
from agvmarl.cli import main
from agvmarl.errors import ConfigError
from agvmarl.learn.config import resolve_config
from agvmarl.learn.envs import ParallelEnvBatch, env_factory
from agvmarl.learn.trainer import Trainer, memory_estimate

from .conftest import TINY
from .toyenv import CueEnv


@pytest.fixture(autouse=True)
def _four_gb(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same limit on every machine."""
    monkeypatch.setenv(limits.MEMORY_LIMIT_ENV, "4")


def _refused(tmp_path: Path, **over: object) -> str:
    """The message refusing TINY with ``over``; it must come in under 2 s."""
    cfg = resolve_config("qmix-local", overrides={**TINY, **over})
    start = time.perf_counter()
    with pytest.raises(limits.MemoryLimitError) as info:
        Trainer(cfg, env_factory(cfg.layout, cfg.env), tmp_path / "r", progress=False)
    assert time.perf_counter() - start < 2.0
    message = str(info.value)
    assert "more than the limit of 4 GB (AGVMARL_MEMORY_LIMIT_GB=4)" in message
    assert not (tmp_path / "r" / "checkpoints").exists()
    return message


@pytest.mark.parametrize(
    ("over", "part"),
    [
        ({"batch_size": 100_000}, "training batch"),
        ({"obs_hidden": 10**9}, "networks"),
        ({"buffer_size": 10**8}, "replay buffer"),
        ({"env": {"max_steps": 10**6}, "buffer_size": 2}, "collected episodes"),
    ],
)
def test_runs_that_would_not_fit_are_refused_with_the_estimate(
    tmp_path: Path, over: dict[str, object], part: str
) -> None:
    message = _refused(tmp_path, **over)
    assert message.startswith("this run (qmix-local on small) would need about ")
    assert f"({part} " in message  # the largest part comes first
    assert "lower buffer_size, batch_size" in message


def test_too_many_environments_are_refused_before_they_are_built(tmp_path: Path) -> None:
    message = _refused(tmp_path, num_envs=10**9)
    assert message.startswith("1000000000 warehouse(s) of layout small")
    with pytest.raises(limits.MemoryLimitError, match="1000000000 copies of CueEnv"):
        ParallelEnvBatch(lambda: CueEnv(), 10**9)


def test_too_many_evaluation_episodes_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="eval_episodes x eval_batch must be at most 100_000"):
        resolve_config("qmix-local", overrides={**TINY, "eval_episodes": 1000, "eval_batch": 101})
    message = _refused(tmp_path, eval_episodes=10_000, eval_batch=10, env={"state_size": 200})
    assert "evaluation environments " in message


def test_normal_runs_are_accepted(tmp_path: Path) -> None:
    for preset in ("paper", "quick"):
        for layout in ("small", "large"):
            cfg = resolve_config("qmix-local", preset, overrides={"layout": layout})
            spec = env_factory(cfg.layout, cfg.env)
            parts = memory_estimate(cfg, spec, spec.make(1))
            assert 100e6 < sum(parts.values()) < limits.memory_limit()[0], (preset, layout)
    cfg = resolve_config("qmix-local", overrides=TINY)
    Trainer(cfg, env_factory(cfg.layout, cfg.env), tmp_path / "r", progress=False)._lock.release()


def test_eval_refuses_a_million_episodes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from agvmarl.learn.api import train

    train("small", config=TINY, out=tmp_path / "r")
    capsys.readouterr()
    start = time.perf_counter()
    assert main(["eval", str(tmp_path / "r"), "--episodes", "1000000"]) == 2
    assert time.perf_counter() - start < 2.0
    assert "episodes must be at most 100_000, got 1_000_000" in capsys.readouterr().err
