"""Checkpoints: model round trip, errors, and resume equivalence."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from tiny import tiny_train_command

from agvmarl.errors import CheckpointError, ConfigError
from agvmarl.learn import load_learned_policy
from agvmarl.learn.config import resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.learn.trainer import Trainer

from .conftest import TINY


def trainer(out: Path, resume: bool = False, **over: object) -> Trainer:
    cfg = resolve_config("qmix-local", overrides={**TINY, **over})
    return Trainer(cfg, env_factory(cfg.layout, cfg.env), out, resume=resume, progress=False)


def rows(path: Path) -> list[dict[str, str]]:
    with (path / "metrics.csv").open(newline="") as f:
        out = list(csv.DictReader(f))
    for r in out:
        r.pop("wall_time_s")
    return out


def test_run_directory_contents(tmp_path: Path) -> None:
    status = trainer(tmp_path / "r").run()
    r = tmp_path / "r"
    assert status["state"] == "finished" and status["training_step"] == TINY["total_steps"]
    assert {"python", "agvmarl", "torch", "numpy"} <= set(status["software"])
    for name in (
        "config.yaml",
        "metrics.csv",
        "status.json",
        "checkpoints/model.pt",
        "checkpoints/last.pt",
    ):
        assert (r / name).is_file(), name
    assert any((r / "tb").iterdir())
    header = (r / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["training_step", "env_steps", "wall_time_s"]
    assert {
        "episode_reward",
        "deliveries",
        "avg_path_length",
        "path_optimality",
        "idle_fraction",
        "overridden_actions",
        "collisions",
    } <= set(header)
    steps = [int(x["training_step"]) for x in rows(r)]
    assert steps == list(range(0, TINY["total_steps"] + 1, TINY["eval_every"]))
    with pytest.raises(ConfigError, match="already holds a run"):
        trainer(r)


def test_checkpoint_save_load_gives_identical_q_values(tmp_path: Path) -> None:
    t = trainer(tmp_path / "r")
    t.run()
    policy = load_learned_policy(tmp_path / "r")
    env = env_factory("small", {"max_steps": 20}).make(3)
    env.reset(seed=7)
    with torch.no_grad():
        obs = torch.from_numpy(env.observations())
        expected, _ = t.learner.agent(obs, t.learner.agent.init_hidden(3))
    policy.reset(env)
    np.testing.assert_array_equal(policy.q_values(env), expected.numpy())
    actions, order = policy.act(env)
    assert actions.shape == (3, env.n_agents) and order is None


def test_missing_and_corrupted_checkpoints(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_learned_policy(tmp_path)
    with pytest.raises(CheckpointError, match="no checkpoint to resume"):
        trainer(tmp_path / "none", resume=True)
    trainer(tmp_path / "r").run()
    last = tmp_path / "r" / "checkpoints" / "last.pt"
    last.write_bytes(last.read_bytes()[:1000])  # truncated
    with pytest.raises(CheckpointError, match="corrupted"):
        trainer(tmp_path / "r", resume=True)
    with pytest.raises(CheckpointError, match="does not match"):
        # A different network width cannot load this run's weights.
        from agvmarl.learn.api import TrainedRun

        model = tmp_path / "r" / "checkpoints" / "model.pt"
        d = torch.load(model, weights_only=False)
        d["config"]["rnn_hidden"] = 32
        torch.save(d, model)
        (model.parent / "model.pt.sha256").unlink()  # else its digest refuses the edit first
        TrainedRun(tmp_path / "r")


class _Payload:
    """Stands for arbitrary code inside a pickle."""


def test_model_files_are_loaded_without_arbitrary_unpickling(tmp_path: Path) -> None:
    from agvmarl.learn import checkpoint

    path = tmp_path / "model.pt"
    torch.save({"format_version": checkpoint.FORMAT_VERSION, "x": _Payload()}, path)
    with pytest.raises(CheckpointError, match="unreadable"):
        checkpoint.load(path)
    assert isinstance(checkpoint.load(path, weights_only=False)["x"], _Payload)


def test_resume_gives_the_same_results_as_an_uninterrupted_run(tmp_path: Path) -> None:
    # 24 steps of 2 envs x 2 rollout steps: 20-step episodes end at steps 10 and 20, so
    # episodes collected after the resume at step 5 reach the buffer and get trained on
    # (a resume that restored the simulator wrongly would change the weights).
    long = {"total_steps": 24, "eval_every": 4}
    full = trainer(tmp_path / "full", **long)
    full.run()
    part = trainer(tmp_path / "part", **long)
    status = part.run(stop_at=5)  # like Ctrl-C after training step 5
    assert status["state"] == "interrupted" and status["training_step"] == 5
    stored_at_stop = len(part.buffer)
    resumed = trainer(tmp_path / "part", resume=True, **long)
    assert resumed.step == 5
    assert resumed.run()["state"] == "finished"
    assert len(resumed.buffer) > stored_at_stop  # post-resume episodes were stored
    assert rows(tmp_path / "part") == rows(tmp_path / "full")
    for a, b in zip(
        full.learner.agent.parameters(), resumed.learner.agent.parameters(), strict=True
    ):
        assert torch.equal(a, b)
    for a, b in zip(
        full.learner.mixer.parameters(), resumed.learner.mixer.parameters(), strict=True
    ):
        assert torch.equal(a, b)


@pytest.mark.parametrize("signame", ["SIGINT", "SIGTERM"])
def test_ctrl_c_saves_a_checkpoint_and_resume_finishes(tmp_path: Path, signame: str) -> None:
    import json
    import signal
    import subprocess
    import time

    out = tmp_path / "run"
    cmd = tiny_train_command(out)
    proc = subprocess.Popen(
        [*cmd, "--set", "total_steps=100000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 120
        while time.time() < deadline:  # wait for the first periodic checkpoint
            if (out / "checkpoints" / "last.pt").exists():
                break
            time.sleep(0.2)
        proc.send_signal(getattr(signal, signame))  # Ctrl-C, or kill / a scheduler
        stdout, _ = proc.communicate(timeout=120)
    finally:
        proc.kill()
    # 128 + the signal, as shells report it: a script sees the run did not finish.
    assert proc.returncode == 128 + getattr(signal, signame), stdout
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "interrupted" and status["training_step"] > 0
    assert status["reason"] == f"stopped by {signame}"
    assert "--resume" in stdout
    stopped = status["training_step"]
    done = subprocess.run(
        [*cmd, "--resume", "--set", f"total_steps={stopped + 4}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    status = json.loads((out / "status.json").read_text())
    assert status["state"] == "finished" and status["training_step"] == stopped + 4


def test_a_stop_during_the_first_evaluation_leaves_a_resumable_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import json
    import os
    import signal

    run = trainer(tmp_path / "r")
    first = run.evaluate

    def evaluate_then_ctrl_c() -> None:
        os.kill(os.getpid(), signal.SIGINT)  # arrives while the step-0 evaluation runs
        first()

    monkeypatch.setattr(run, "evaluate", evaluate_then_ctrl_c)
    status = run.run()
    assert status["state"] == "interrupted" and status["training_step"] == 0
    assert (tmp_path / "r" / "checkpoints" / "last.pt").is_file()
    assert len(rows(tmp_path / "r")) == 1  # the step-0 evaluation was finished and kept
    resumed = trainer(tmp_path / "r", resume=True).run()
    assert resumed["state"] == "finished" and resumed["training_step"] == TINY["total_steps"]
    assert json.loads((tmp_path / "r" / "status.json").read_text())["state"] == "finished"
    assert [r["training_step"] for r in rows(tmp_path / "r")] == ["0", "2", "4", "6", "8"]
