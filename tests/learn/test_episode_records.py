"""Every evaluation episode of a learner run is kept in episodes.csv (and its means in
metrics.csv); TensorBoard has the evaluation scalars against training and environment steps,
also across a resume."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from agvmarl import rundir
from agvmarl.learn.config import resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.learn.trainer import Trainer
from agvmarl.sim.core import SCALAR_METRICS

from .conftest import TINY


def trainer(out: Path, resume: bool = False) -> Trainer:
    cfg = resolve_config("iql", overrides=TINY)
    return Trainer(cfg, env_factory(cfg.layout, cfg.env), out, resume=resume, progress=False)


def check_episodes_match_metrics(run: Path) -> dict[str, np.ndarray]:
    episodes = rundir.read_episodes(rundir.files(run).episodes)
    metrics = rundir.read_metrics(rundir.files(run).metrics)
    E = TINY["eval_episodes"]
    assert episodes["training_step"].size == E * metrics["training_step"].size
    for i, step in enumerate(metrics["training_step"]):
        rows = episodes["training_step"] == step
        assert rows.sum() == E
        assert (episodes["env_steps"][rows] == metrics["env_steps"][i]).all()
        assert episodes["episode"][rows].tolist() == list(range(E))
        for m in SCALAR_METRICS:  # the means of metrics.csv are the episodes' means
            values = episodes[m][rows]
            if np.isfinite(values).any():
                assert np.nanmean(values) == pytest.approx(metrics[m][i], abs=2e-6)
    # Evaluation k plays its own seeds (rundir.eval_seeds), never a training episode's.
    expected = [
        s for k in range(metrics["training_step"].size) for s in rundir.eval_seeds(0, k * E, E)
    ]
    assert episodes["seed"].astype(np.int64).tolist() == expected
    return episodes


def scalars(folder: Path, tag: str) -> list[tuple[int, float]]:
    """``(step, value)`` of a scalar as TensorBoard shows it (resumed runs' purges applied)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    acc.Reload()
    return [(int(e.step), float(e.value)) for e in acc.Scalars(tag)]


def test_episodes_csv_has_every_evaluation_episode_with_its_seed(tmp_path: Path) -> None:
    run = tmp_path / "r"
    trainer(run).run()
    header = rundir.files(run).episodes.read_text().splitlines()[0].split(",")
    assert tuple(header) == rundir.EPISODE_COLUMNS  # the columns planner runs have too
    episodes = check_episodes_match_metrics(run)
    assert episodes["training_step"].tolist()[::2] == [0, 2, 4, 6, 8]


def test_a_resumed_run_drops_the_episodes_after_its_checkpoint(tmp_path: Path) -> None:
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    trainer(whole).run()
    trainer(parts).run(stop_at=4)  # checkpointed at step 4
    # A run killed later left rows past its checkpoint (one half written): they go.
    with rundir.files(parts).episodes.open("a") as fh:
        fh.write("6,99,0,1,2,3,4,5,6,7,8,9\n6,99,1,2,3")
    trainer(parts, resume=True).run()
    check_episodes_match_metrics(parts)
    drop = {"wall_time_s"}
    a, b = (rundir.read_episodes(rundir.files(r).episodes) for r in (whole, parts))
    assert set(a) == set(b)
    for key in set(a) - drop:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_tensorboard_has_evaluations_by_training_and_environment_steps(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    from torch.utils.tensorboard import SummaryWriter

    run = tmp_path / "r"
    paths = rundir.files(run)
    trainer(run).run(stop_at=4)  # checkpointed at training step 4, env step 52
    at_checkpoint = rundir.read_metrics(paths.metrics)["env_steps"][-1]
    # A run killed after its checkpoint had logged evaluations the resumed run makes again.
    for folder, tag, step in (
        (paths.tensorboard, "eval/deliveries", 6),
        (paths.tensorboard_env_steps, "eval_by_env_steps/deliveries", at_checkpoint + 8),
    ):
        with SummaryWriter(str(folder)) as writer:
            writer.add_scalar(tag, -1.0, step)
    time.sleep(1.1)  # TensorBoard reads event files in name order, and names hold the second
    trainer(run, resume=True).run()
    metrics = rundir.read_metrics(paths.metrics)
    for folder, tag, column in (
        (paths.tensorboard, "eval/deliveries", "training_step"),
        (paths.tensorboard_env_steps, "eval_by_env_steps/deliveries", "env_steps"),
    ):
        logged = scalars(folder, tag)
        # One point per evaluation, the one at the checkpoint kept, the stale one hidden.
        assert [step for step, _ in logged] == metrics[column].astype(int).tolist(), tag
        np.testing.assert_allclose([v for _, v in logged], metrics["deliveries"], atol=1e-5)
