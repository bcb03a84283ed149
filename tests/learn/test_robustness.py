"""Nothing lost, nothing run twice, nothing mixed up (issue 17): divergence, a full disk,
two writers of one run directory, runs killed early, torn metrics rows, damaged models."""

from __future__ import annotations

import errno
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import torch
from tiny import tiny_train_command

from agvmarl import rundir
from agvmarl.cli import main
from agvmarl.config import to_mapping
from agvmarl.errors import CheckpointError, ConfigError
from agvmarl.learn import checkpoint as ckpt
from agvmarl.learn import load_learned_policy
from agvmarl.learn.config import resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.learn.trainer import Trainer, TrainingFailed

from .conftest import TINY


def trainer(out: Path, resume: bool = False, **over: object) -> Trainer:
    cfg = resolve_config("qmix-local", overrides={**TINY, **over})
    return Trainer(cfg, env_factory(cfg.layout, cfg.env), out, resume=resume, progress=False)


def steps(run: Path) -> list[float]:
    return rundir.read_metrics(rundir.files(run).metrics)["training_step"].tolist()


def status(run: Path) -> dict[str, Any]:
    return json.loads((run / "status.json").read_text())


def leftovers(run: Path) -> list[str]:
    return sorted(p.name for p in run.rglob("*.tmp"))


def spoil_at(t: Trainer, step: int, stats_too: bool = True) -> None:
    """Make the update that becomes training step ``step`` leave NaN weights (and, with
    ``stats_too``, a NaN loss), as a learning rate far too high does."""
    update = t.learner.update

    def spoiled(batch: Any) -> dict[str, float]:
        stats = update(batch)
        if t.step + 1 == step:
            with torch.no_grad():
                next(t.learner.agent.parameters()).fill_(math.nan)
            if stats_too:
                stats["loss"] = math.nan
        return stats

    t.learner.update = spoiled  # type: ignore[method-assign]


def cli_train(out: Path, *extra: str) -> list[str]:
    return tiny_train_command(out, *extra)


# ------------------------------------------------------------------------ 1. divergence
def test_a_diverging_run_keeps_its_last_good_checkpoint_and_resumes_with_a_lower_lr(
    tmp_path: Path,
) -> None:
    run = tmp_path / "r"
    t = trainer(run)
    spoil_at(t, 6)  # checkpoints at step 4 (checkpoint_every) and at the end
    with pytest.raises(TrainingFailed) as info:
        t.run()
    message = str(info.value)
    assert message.startswith("loss became NaN at training step 6: ")
    assert f"lr={TINY.get('lr', 5e-4):g}" in message and "\n" not in message
    assert "the last good checkpoint (training step 4) is kept" in message
    assert f"--resume --set lr={5e-5:g}" in message
    s = status(run)
    assert s["state"] == "failed" and s["reason"] == message and s["checkpoint_step"] == 4
    assert "failed" in rundir.STATES and "failed" in rundir.UNFINISHED_STATES
    # The checkpoint of step 4 is intact, finite, and every row up to it too.
    last = ckpt.load(run / "checkpoints" / "last.pt", weights_only=False)
    assert last["step"] == 4
    assert all(torch.isfinite(v).all() for v in last["learner"]["agent"].values())
    load_learned_policy(run)  # model.pt: step 4's, and its digest matches
    assert steps(run)[:3] == [0, 2, 4] and leftovers(run) == []

    resumed = trainer(run, resume=True, lr=5e-5)
    assert resumed.step == 4
    assert [g["lr"] for g in resumed.learner.optimizer.param_groups] == [5e-5]
    assert resumed.run()["state"] == "finished"
    assert steps(run) == [0, 2, 4, 6, 8]
    s = status(run)
    assert s["config_changes"] == [{"training_step": 4, "changes": {"lr": [5e-4, 5e-5]}}]
    assert "reason" not in s


def test_a_checkpoint_never_holds_non_finite_weights(tmp_path: Path) -> None:
    run = tmp_path / "r"
    t = trainer(run)
    spoil_at(t, 4, stats_too=False)  # finite loss, NaN weights, right at a checkpoint
    with pytest.raises(TrainingFailed, match="agent parameter .* became non-finite at training"):
        t.run()
    assert not (run / "checkpoints" / "last.pt").exists()
    assert not (run / "checkpoints" / "model.pt").exists()
    assert "no checkpoint was written before it" in status(run)["reason"]


def test_cli_divergence_is_one_line_and_a_lower_lr_starts_the_run_over(tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        cli_train(out, "--set", "lr=1e6"), capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "became" in err[0] and "at training step" in err[0] and "lr=1e+06" in err[0]
    assert status(out)["state"] == "failed"
    again = subprocess.run(
        cli_train(out, "--resume", "--set", "lr=1e-3"), capture_output=True, text=True, timeout=300
    )
    assert again.returncode == 0, again.stderr
    assert "stopped before its first checkpoint (failed); starting it over" in again.stderr
    assert status(out)["state"] == "finished" and steps(out) == [0, 2, 4, 6, 8]


def test_resume_may_lower_the_learning_rate_but_not_change_what_is_learnt(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from agvmarl.learn.cli import RESUME_MAY_CHANGE

    assert {"lr", "adam_eps", "grad_clip"} <= RESUME_MAY_CHANGE
    run = tmp_path / "r"
    trainer(run).run(stop_at=4)
    base = ["train", "--out", str(run), "--resume", "--no-progress"]
    assert main([*base, "--set", "gamma=0.5"]) == 2
    assert "these would change: gamma" in capsys.readouterr().err
    assert main([*base, "--set", "lr=1e-4", "--set", "grad_clip=1"]) == 0
    assert status(run)["config_changes"] == [
        {"training_step": 4, "changes": {"lr": [5e-4, 1e-4], "grad_clip": [10.0, 1.0]}}
    ]
    assert "lr: 0.0001" in (run / "config.yaml").read_text()


# ------------------------------------------------------------------- 2. one writer only
def _hold_lock(run: Path) -> subprocess.Popen[str]:
    """Another process that holds ``run``'s lock until killed."""
    code = (
        "import sys, time; from agvmarl import rundir; "
        "lock = rundir.lock_run(sys.argv[1], 'a test holder'); print('locked', flush=True); "
        "time.sleep(120)"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(run)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_writer_of_a_run_directory_is_refused_naming_the_holder(tmp_path: Path) -> None:
    run = tmp_path / "r"
    trainer(run).run(stop_at=4)
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file() and p.name != ".lock"}
    holder = _hold_lock(run)
    try:
        planner = ["baseline", "--planner", "greedy", "--episodes", "1", "--out", str(run)]
        for argv in (
            cli_train(run, "--resume"),
            cli_train(run),
            [sys.executable, "-m", "agvmarl.cli", *planner],
        ):
            proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
            assert proc.returncode == 2, proc.stderr
            assert f"is in use by another process (pid {holder.pid} on " in proc.stderr
            assert "a test holder since " in proc.stderr
            assert len(proc.stderr.strip().splitlines()) == 1
    finally:
        holder.kill()
        holder.wait()
    after = {p: p.read_bytes() for p in run.rglob("*") if p.is_file() and p.name != ".lock"}
    assert after == before
    assert trainer(run, resume=True).run()["state"] == "finished"  # the lock went with it


def test_the_lock_in_one_process_and_handed_to_a_child(tmp_path: Path) -> None:
    lock = rundir.lock_run(tmp_path, "first")
    with pytest.raises(rundir.RunInUse, match=f"pid {os.getpid()} on .*, first since"):
        rundir.lock_run(tmp_path, "second")
    # A child handed the descriptor takes the lock over; anyone else is refused meanwhile.
    code = (
        "import sys; from agvmarl import rundir; "
        "rundir.lock_run(sys.argv[1], 'child').release(); print('ok')"
    )
    env = {**os.environ, rundir.LOCK_FD_ENV: str(lock.fd)}
    child = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)],
        env=env,
        pass_fds=(lock.fd,),
        capture_output=True,
        text=True,
    )
    assert child.stdout.strip() == "ok", child.stderr
    stranger = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True
    )
    assert "in use by another process" in stranger.stderr
    lock.release()
    rundir.lock_run(tmp_path, "third").release()


def test_a_running_status_without_a_lock_holder_reads_as_killed(tmp_path: Path) -> None:
    rundir.write_status(tmp_path, {"state": "running", "training_step": 3})
    (tmp_path / rundir.LOCK_FILE).write_text('{"pid": 4242, "host": "h", "command": "x"}\n')
    with rundir.lock_run(tmp_path, "me") as lock:
        assert lock.previous["pid"] == 4242
        assert lock.found_killed is not None and "pid 4242 on h" in lock.found_killed
    s = rundir.read_status(tmp_path)
    assert s["state"] == "interrupted" and s["training_step"] == 3
    assert "ended without updating status.json" in s["reason"]


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGKILL"])
def test_a_killed_or_stopped_training_resumes(tmp_path: Path, signame: str) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        cli_train(out, "--set", "total_steps=100000"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not (out / "checkpoints" / "last.pt").exists():
            time.sleep(0.2)
        # While it trains, the run is its own: a second `train --resume` is refused.
        second = subprocess.run(
            cli_train(out, "--resume"), capture_output=True, text=True, timeout=120
        )
        assert second.returncode == 2 and f"(pid {proc.pid} on " in second.stderr
        proc.send_signal(getattr(signal, signame))
        proc.communicate(timeout=120)
    finally:
        proc.kill()
    if signame == "SIGTERM":
        assert proc.returncode == 143
        assert status(out)["state"] == "interrupted"
    else:  # no chance to say so: status.json still says running, with a dead pid
        assert proc.returncode == -signal.SIGKILL
        assert status(out)["state"] == "running"
    stopped = status(out)["checkpoint_step"] or 4
    done = subprocess.run(
        cli_train(out, "--resume", "--set", f"total_steps={stopped + 4}"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert ("ended without updating status.json" in done.stderr) == (signame == "SIGKILL")
    assert status(out)["state"] == "finished"


# ------------------------------------------------------------------------ 3. OS errors
def test_a_full_disk_during_a_checkpoint_keeps_the_last_good_one(tmp_path: Path) -> None:
    run = tmp_path / "r"
    trainer(run).run(stop_at=4)
    model_before = (run / "checkpoints" / "model.pt").read_bytes()
    # A real ENOSPC, from the kernel: last.pt's temporary file is /dev/full.
    (run / "checkpoints" / "last.pt.tmp").symlink_to("/dev/full")
    with pytest.raises(TrainingFailed) as info:
        trainer(run, resume=True).run()
    message = str(info.value)
    assert "last.pt: No space left on device" in message and "\n" not in message
    assert "the last good checkpoint (training step 4) is kept" in message
    assert leftovers(run) == [] and not (run / "checkpoints" / "last.pt.tmp").is_symlink()
    # model.pt and last.pt are replaced together or not at all.
    assert (run / "checkpoints" / "model.pt").read_bytes() == model_before
    s = status(run)
    assert s["state"] == "failed" and "No space left on device" in s["reason"]
    assert trainer(run, resume=True).run()["state"] == "finished"
    assert steps(run) == [0, 2, 4, 6, 8]


def test_a_metrics_row_that_cannot_be_written_fails_the_run_in_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "r"
    trainer(run).run(stop_at=4)
    t = trainer(run, resume=True)
    real = rundir.append_metrics

    def full_disk(run_dir: Any, columns: Any, rows: Any, digits: Any = None) -> None:
        rows = list(rows)
        if rows[0]["training_step"] >= 6:
            path = rundir.files(run_dir).metrics
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(run_dir, columns, rows, digits)

    monkeypatch.setattr(rundir, "append_metrics", full_disk)
    with pytest.raises(TrainingFailed, match="cannot write .*metrics.csv: No space left on dev"):
        t.run()
    assert status(run)["state"] == "failed"
    assert ckpt.load(run / "checkpoints" / "last.pt", weights_only=False)["step"] == 4
    monkeypatch.undo()
    assert trainer(run, resume=True).run()["state"] == "finished"
    assert steps(run) == [0, 2, 4, 6, 8]


def test_a_read_only_run_directory_is_named_even_when_status_json_cannot_be_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Root ignores permissions, so the read-only file system is simulated.
    run = tmp_path / "r"
    t = trainer(run)

    def read_only(*args: Any, **kwargs: Any) -> None:
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    real_status = rundir.write_status
    monkeypatch.setattr(ckpt.torch, "save", read_only)

    def status_once(run_dir: Any, s: Any) -> None:
        if s["state"] == "failed":
            read_only()
        real_status(run_dir, s)

    monkeypatch.setattr(rundir, "write_status", status_once)
    with pytest.raises(TrainingFailed) as info:
        t.run()
    message = str(info.value)
    assert message.startswith(f"cannot write {run / 'checkpoints' / 'model.pt'}: Read-only")
    assert message.endswith("status.json could not be written either: Read-only file system)")
    assert leftovers(run) == [] and status(run)["state"] == "running"


def test_a_half_written_metrics_row_is_cut_back_when_the_disk_fills(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    columns = ("training_step", "env_steps", "deliveries")
    rundir.append_metrics(tmp_path, columns, [{"training_step": 0, "deliveries": 1.0}])
    before = rundir.files(tmp_path).metrics.read_bytes()
    real_writer = rundir.csv.writer

    class HalfWriter:
        def __init__(self, fh: Any) -> None:
            self.fh = fh

        def writerow(self, row: Any) -> None:
            self.fh.write("2,1")
            self.fh.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(rundir.csv, "writer", HalfWriter)
    with pytest.raises(OSError):
        rundir.append_metrics(tmp_path, columns, [{"training_step": 2}])
    monkeypatch.setattr(rundir.csv, "writer", real_writer)
    assert rundir.files(tmp_path).metrics.read_bytes() == before


def test_status_and_config_writes_leave_no_temporary_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    rundir.write_status(tmp_path, {"state": "running"})

    def full(self: Path, *args: Any, **kwargs: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "replace", full)
    with pytest.raises(OSError):
        rundir.write_status(tmp_path, {"state": "failed", "reason": "x"})
    with pytest.raises(OSError):
        rundir.write_config(tmp_path, {"planner": "pibt"})
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == [rundir.STATUS_FILE]
    assert rundir.read_status(tmp_path) == {"state": "running"}


# ------------------------------------------------------- 4. killed before a checkpoint
def _leftover_of_a_killed_start(run: Path) -> None:
    """What a run killed during its first evaluation leaves: no checkpoint."""
    rundir.write_config(run, to_mapping(resolve_config("qmix-local", overrides=TINY)))
    rundir.write_status(run, {"state": "running"})
    rundir.append_metrics(run, ["training_step", "deliveries"], [{"training_step": 0}])
    (run / "tb").mkdir()
    (run / "tb" / "events.old").write_text("x")
    (run / "sweep.log").write_text("kept\n")


@pytest.mark.parametrize("resume", [False, True])
def test_a_run_killed_before_its_first_checkpoint_starts_over(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], resume: bool
) -> None:
    run = tmp_path / "r"
    _leftover_of_a_killed_start(run)
    t = trainer(run, resume=resume)
    assert "stopped before its first checkpoint" in capsys.readouterr().err
    assert t.run()["state"] == "finished"
    assert steps(run) == [0, 2, 4, 6, 8]
    assert not (run / "tb" / "events.old").exists()
    assert (run / "sweep.log").read_text() == "kept\n"  # not ours: left alone


def test_what_is_not_a_dead_learner_run_is_never_replaced(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="no checkpoint to resume"):
        trainer(tmp_path / "empty", resume=True)
    for text in ("planner: pibt\nlayout: small\n", "algo: mine\nnotes: keep me\n", "{{{"):
        mine = tmp_path / "mine"
        mine.mkdir(exist_ok=True)
        (mine / "config.yaml").write_text(text)
        with pytest.raises(ConfigError, match="already holds a run"):
            trainer(mine)
        assert (mine / "config.yaml").read_text() == text


# ------------------------------------------------------------ 5. torn rows, digests
def test_a_torn_last_metrics_row_is_dropped_on_resume(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "r"
    trainer(run).run(stop_at=4)
    with (run / "metrics.csv").open("a") as fh:
        fh.write("6,12,0.5,-0.")  # killed mid-row
    assert trainer(run, resume=True).run()["state"] == "finished"
    assert "line 5: dropped a half-written row '6,12,0.5,-0.'" in capsys.readouterr().err
    assert steps(run) == [0, 2, 4, 6, 8]


def test_truncate_metrics_drops_damaged_rows_with_a_warning(tmp_path: Path) -> None:
    path = rundir.files(tmp_path).metrics
    path.write_text("training_step,a\r\n0,1\r\n2\r\nx,3\r\n4,5\r\n6,7")
    warnings = rundir.truncate_metrics(tmp_path, 4)
    assert [w.split(": ", 1)[1].split(":")[0] for w in warnings] == ["line 6", "line 3", "line 4"]
    assert path.read_text().splitlines() == ["training_step,a", "0,1", "4,5"]
    path.write_text("training_st")  # a header cut short: nothing to keep
    assert len(rundir.truncate_metrics(tmp_path, 4)) == 1 and not path.exists()


def test_a_damaged_model_is_refused_and_an_old_one_without_digest_loads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "r"
    trainer(run).run()
    model = run / "checkpoints" / "model.pt"
    data = bytearray(model.read_bytes())
    data[len(data) // 2] ^= 0x01  # one flipped bit
    model.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="model.pt: corrupted: its SHA-256"):
        load_learned_policy(run)
    assert main(["eval", str(run), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "corrupted: its SHA-256" in err and len(err.strip().splitlines()) == 1
    data[len(data) // 2] ^= 0x01
    model.write_bytes(bytes(data))
    load_learned_policy(run)
    (run / "checkpoints" / "model.pt.sha256").unlink()  # a run from before digests
    load_learned_policy(run)


def test_a_digest_survives_a_kill_between_its_two_renames(tmp_path: Path) -> None:
    path = tmp_path / "m.pt"
    ckpt.save({"x": torch.zeros(3)}, path)
    first = path.read_bytes()
    ckpt.save({"x": torch.ones(3)}, path)
    ckpt.verify(path)
    path.write_bytes(first)  # as if killed after the new digest, before the new file
    ckpt.verify(path)
    path.write_bytes(first[:-1] + b"!")
    with pytest.raises(CheckpointError, match="corrupted"):
        ckpt.verify(path)
