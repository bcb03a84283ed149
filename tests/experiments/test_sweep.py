import contextlib
import json
import re
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from agvmarl.errors import AgvmarlError, ConfigError, LayoutError
from agvmarl.experiments import sweep
from agvmarl.experiments.runs import find_runs
from agvmarl.experiments.synthetic import synthetic_run_fn, write_synthetic_run
from agvmarl.rundir import read_metrics

TINY = ("total_steps=300", "eval_every=100")


def grid(out, algos=("qmix", "iql"), seeds=2, overrides=TINY):
    return sweep.build_grid(list(algos), ["small"], list(range(seeds)), out, overrides=overrides)


def rows(spec):
    return read_metrics(Path(spec.run_dir) / "metrics.csv")["training_step"].tolist()


def test_seeds_and_lists():
    assert sweep.parse_seeds("5") == [0, 1, 2, 3, 4]
    assert sweep.parse_seeds("0,3,7") == [0, 3, 7]
    assert sweep.parse_seeds("2-4") == [2, 3, 4]
    for bad in ("0", "a", "1,1", ""):
        with pytest.raises(ConfigError):
            sweep.parse_seeds(bad)
    assert sweep.parse_list(" qmix , iql", "algos") == ["qmix", "iql"]
    with pytest.raises(ConfigError):
        sweep.parse_list(",", "algos")
    with pytest.raises(ConfigError, match="'iql,,vdn' has an empty item"):
        sweep.parse_list("iql,,vdn", "algos")


def test_seed_errors_keep_their_own_message():
    # ConfigError is a ValueError: the generic message must not swallow the specific ones.
    for bad, message in (
        ("0", "need at least one seed"),
        ("1,1", "names something twice"),
        ("", "empty list"),
        ("a", "not a count, a list or a range"),
        ("1,0-2", "repeats a seed"),
        ("-1", "seeds must be >= 0"),
    ):
        with pytest.raises(ConfigError, match=message):
            sweep.parse_seeds(bad)


def test_grid_layout(tmp_path):
    specs = sweep.build_grid(
        ["qmix-local", "planner:pibt"],
        ["small", "large"],
        [0, 1],
        tmp_path,
        preset="quick",
        overrides=["lr=0.001"],
    )
    assert len(specs) == 8
    assert specs[0].run_dir == str(tmp_path.resolve() / "runs/small/qmix-local/seed0")
    assert specs[-1].run_dir.endswith("runs/large/planner-pibt/seed1")
    assert specs[-1].is_planner and specs[0].preset == "quick"
    with pytest.raises(LayoutError):
        sweep.build_grid(["qmix"], ["no-such-layout"], [0], tmp_path)
    with pytest.raises(ConfigError):
        sweep.build_grid(["qmix"], ["small"], [0], tmp_path, overrides=["novalue"])


def test_unknown_algo():
    with pytest.raises(ConfigError, match="unknown algo 'qmax'"):
        sweep.check_algos(["qmix", "qmax"])


def test_skips_finished_runs_and_resumes_interrupted_ones(tmp_path):
    specs = grid(tmp_path, overrides=TINY + ("stop_after=2",))
    first = sweep.run_sweep(specs, synthetic_run_fn, log=None)
    assert [state for _, state in first.ran] == ["interrupted"] * 4 and not first.ok
    assert rows(specs[0]) == [0, 100]
    assert all(sweep.run_state(s.run_dir) == "resume" for s in specs)

    second = sweep.run_sweep(specs, synthetic_run_fn, log=None)
    assert all(spec.resume for spec, _ in second.ran)
    assert [state for _, state in second.ran] == ["finished"] * 4 and second.ok
    assert rows(specs[0]) == [0, 100, 200, 300]  # continued, nothing written twice
    status = json.loads((Path(specs[0].run_dir) / "status.json").read_text())
    assert status["resumed"] == 1

    third = sweep.run_sweep(specs, synthetic_run_fn, log=None)
    assert third.ran == [] and len(third.skipped) == 4 and third.ok


def test_worker_processes_give_the_same_results(tmp_path):
    serial = grid(tmp_path / "serial")
    pooled = grid(tmp_path / "pooled")
    sweep.run_sweep(serial, synthetic_run_fn, log=None)
    report = sweep.run_sweep(pooled, synthetic_run_fn, workers=2, log=None)
    assert report.ok and len(report.ran) == 4
    for a, b in zip(serial, pooled, strict=True):
        assert (Path(a.run_dir) / "metrics.csv").read_text() == (
            Path(b.run_dir) / "metrics.csv"
        ).read_text()


def test_a_failed_run_does_not_stop_the_others(tmp_path):
    def flaky(spec):
        if spec.algo == "iql" and spec.seed == 0:
            raise AgvmarlError("boom")
        return synthetic_run_fn(spec)

    report = sweep.run_sweep(grid(tmp_path), flaky, log=None)
    assert len(report.ran) == 3 and [s.name for s, _ in report.failed] == ["small/iql/seed0"]
    assert report.failed[0][1] == "boom" and not report.ok


def test_an_unexpected_error_fails_only_its_run_with_one_worker(tmp_path):
    # The pool and Ray report any exception as that run's failure; so must --workers 1.
    def buggy(spec):
        if spec.algo == "iql" and spec.seed == 0:
            raise KeyError("epsilon")
        return synthetic_run_fn(spec)

    report = sweep.run_sweep(grid(tmp_path), buggy, log=None)
    assert len(report.ran) == 3
    assert report.failed == [(report.failed[0][0], "KeyError: 'epsilon'")]
    assert report.failed[0][0].name == "small/iql/seed0"


def test_manifest_refuses_to_mix_configurations(tmp_path):
    sweep.write_manifest(tmp_path, ["qmix"], ["small"], [0], "quick", [])
    sweep.write_manifest(tmp_path, ["iql"], ["small"], [0, 1], "quick", [])  # grid may grow
    with pytest.raises(ConfigError, match="preset"):
        sweep.write_manifest(tmp_path, ["qmix"], ["small"], [0], "paper", [])


def test_run_one_shells_out_and_logs(monkeypatch, tmp_path):
    spec = sweep.RunSpec("qmix", "small", 0, str(tmp_path / "run"), threads=1)
    monkeypatch.setattr(
        sweep, "_command_argv", lambda s: ["simulate", "--episodes", "1", "--set", "max_steps=5"]
    )
    assert sweep.run_one(spec) == "unknown"  # simulate writes no status.json
    log = (tmp_path / "run" / "sweep.log").read_text()
    assert "agvmarl simulate --episodes 1" in log and "random valid policy" in log
    monkeypatch.setattr(sweep, "_command_argv", lambda s: ["simulate", "--layout", "nope"])
    with pytest.raises(AgvmarlError, match="exited with 2"):
        sweep.run_one(spec)


def test_a_run_is_never_run_twice_at_once(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep, "_command_argv", lambda s: ["simulate"])
    spec = sweep.RunSpec("qmix", "small", 0, str(tmp_path))
    with sweep._run_lock(tmp_path), pytest.raises(AgvmarlError, match="another process"):
        sweep.run_one(spec)


def _fake_command(monkeypatch):
    """Make run_one run a one-step `agvmarl simulate` and record the specs it builds."""
    seen = []

    def argv(spec):
        seen.append(spec)
        return ["simulate", "--episodes", "1", "--set", "max_steps=2"]

    monkeypatch.setattr(sweep, "_command_argv", argv)
    return seen


def test_run_one_rereads_the_run_state_under_the_lock(tmp_path, monkeypatch):
    seen = _fake_command(monkeypatch)
    specs = grid(tmp_path, algos=("qmix",), seeds=2)
    todo, _ = sweep.plan(specs)
    assert [s.resume for s in todo] == [False, False]
    # Meanwhile another sweep finished seed 0 and started (then stopped) seed 1.
    write_synthetic_run(todo[0].run_dir, "qmix", "small", 0, 300, 100)
    write_synthetic_run(todo[1].run_dir, "qmix", "small", 1, 300, 100, stop_after=1)
    (Path(todo[1].run_dir) / "checkpoints").mkdir()
    (Path(todo[1].run_dir) / "checkpoints" / "last.pt").write_bytes(b"")

    assert sweep.run_one(todo[0]) == sweep.SKIPPED  # not `train` again: it would refuse
    assert seen == [] and not (Path(todo[0].run_dir) / "sweep.log").exists()
    sweep.run_one(todo[1])
    assert [s.resume for s in seen] == [True]

    report = sweep.run_sweep(todo[:1], sweep.run_one, log=None)
    assert report.ok and report.ran == [] and report.skipped == todo[:1]


def test_a_learner_run_without_a_checkpoint_is_moved_aside(tmp_path, monkeypatch, capsys):
    seen = _fake_command(monkeypatch)
    (learner,) = grid(tmp_path, algos=("qmix",), seeds=1)
    (planner,) = grid(tmp_path, algos=("planner:pibt",), seeds=1)
    run = Path(learner.run_dir)
    for attempt in (1, 2):  # e.g. killed twice during its first evaluation
        run.mkdir(parents=True, exist_ok=True)
        (run / "config.yaml").write_text(f"attempt: {attempt}\n")
        (run / "status.json").write_text('{"state": "running"}')
        (spec,), _ = sweep.plan([learner])
        assert spec.resume  # what the plan says; run_one knows better
        sweep.run_one(spec)
        assert seen[-1].resume is False
        aside = run.parent / f".seed0.incomplete-{attempt}"
        assert (aside / "config.yaml").read_text() == f"attempt: {attempt}\n"
        assert (aside / "status.json").is_file() and not (run / "config.yaml").exists()
        assert sorted(p.name for p in run.iterdir()) == [".sweep.lock", "sweep.log"]
        assert f"moved to {aside}" in capsys.readouterr().err
    # A planner has no checkpoints: `baseline` runs again over what it left.
    Path(planner.run_dir).mkdir(parents=True)
    (Path(planner.run_dir) / "config.yaml").write_text("planner: pibt\n")
    sweep.run_one(replace(planner, resume=True))
    assert seen[-1].resume is True and (Path(planner.run_dir) / "config.yaml").is_file()
    assert not list(Path(planner.run_dir).parent.glob(".*incomplete*"))


def test_a_train_run_killed_before_its_first_checkpoint_is_trained_again(tmp_path):
    # What a trainer killed during start-up leaves: its config and "running", no last.pt.
    run = tmp_path / "runs" / "small" / "qmix" / "seed0"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text("algo: qmix\n")
    (run / "status.json").write_text('{"state": "running"}')
    cmd = [sys.executable, "-m", "agvmarl.cli", "sweep", "--out", str(tmp_path)]
    cmd += ["--algos", "qmix", "--layouts", "small", "--seeds", "1"]
    for text in ENDLESS[:-1] + ("total_steps=3",):
        cmd += ["--set", text]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "stopped before its first checkpoint" in proc.stderr
    assert json.loads((run / "status.json").read_text())["state"] == "finished"
    assert (run.parent / ".seed0.incomplete-1" / "config.yaml").read_text() == "algo: qmix\n"
    assert [r.path for r in find_runs(tmp_path)] == [run]  # the old one is no seed of its own


def test_cli_sweep_synthetic_dry_run_and_errors(tmp_path):
    base = [
        sys.executable,
        "-m",
        "agvmarl.cli",
        "sweep",
        "--out",
        str(tmp_path),
        "--layouts",
        "small",
        "--seeds",
        "2",
        "--algos",
        "qmix-local,iql",
    ]
    proc = subprocess.run(base + ["--dry-run"], capture_output=True, text=True, check=True)
    assert "4 to run, 0 finished" in proc.stdout
    proc = subprocess.run(
        base + ["--synthetic", "--set", "total_steps=200"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "4 ran, 0 skipped" in proc.stdout
    assert len(find_runs(tmp_path)) == 4 and (tmp_path / "sweep.yaml").is_file()
    proc = subprocess.run(
        base + ["--synthetic", "--set", "total_steps=200"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "0 ran, 4 skipped" in proc.stdout
    proc = subprocess.run(base[:-1] + ["qmix,bogus"], capture_output=True, text=True)
    assert proc.returncode == 2 and "unknown algo 'bogus'" in proc.stderr
    assert proc.stderr.count("\n") == 1


def test_ray_backend_gives_the_same_results(tmp_path):
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'agvmarl[ray]')")
    local = grid(tmp_path / "local")
    remote = grid(tmp_path / "ray")
    sweep.run_sweep(local, synthetic_run_fn, log=None)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        report = sweep.run_sweep(remote, synthetic_run_fn, backend="ray", log=None)
        again = sweep.run_sweep(remote, synthetic_run_fn, backend="ray", log=None)
    finally:
        ray.shutdown()
    assert report.ok and len(report.ran) == 4
    assert again.ran == [] and len(again.skipped) == 4
    for a, b in zip(local, remote, strict=True):
        assert (Path(a.run_dir) / "metrics.csv").read_text() == (
            Path(b.run_dir) / "metrics.csv"
        ).read_text()


# A learner configuration that trains in seconds (and would go on for hours).
ENDLESS = (
    "env.max_steps=20",
    "num_envs=2",
    "rollout_steps=2",
    "learning_starts=2",
    "batch_size=4",
    "chunk_len=5",
    "burn_in=2",
    "obs_channels=[4]",
    "obs_hidden=16",
    "rnn_hidden=16",
    "head_hidden=16",
    "state_channels=[4]",
    "state_embed=16",
    "mixing_embed=8",
    "hypernet_hidden=16",
    "eval_every=50",
    "eval_episodes=1",
    "eval_batch=1",
    "checkpoint_every=10",
    "buffer_size=50",
    "total_steps=1000000",
)


def _pids_mentioning(text):
    """``{pid: command line}`` of the live processes whose command line holds ``text``."""
    found = {}
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                cmdline = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if text in cmdline:
                found[int(proc.name)] = cmdline
    return found


def _processes_mentioning(text):
    return list(_pids_mentioning(text).values())


def _kill_all_mentioning(text):
    """Clean-up: SIGKILL whatever a failed test left running (our own runs only)."""
    import os
    import signal

    for pid in _pids_mentioning(text):
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


def _sigint_disposition(pid):
    """``"caught"``, ``"ignored"`` or ``"default"``: how process ``pid`` takes SIGINT."""
    import signal

    masks = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        masks[key] = int(value, 16) if key in ("SigIgn", "SigCgt") else None
    bit = 1 << (signal.SIGINT - 1)
    if masks["SigCgt"] & bit:
        return "caught"
    return "ignored" if masks["SigIgn"] & bit else "default"


def _wait_for_planner_runs(tmp_path, proc, count, timeout=120):
    """PIDs of ``count`` `agvmarl baseline` runs of the sweep ``proc``, once each is past
    Python's start-up (its SIGINT no longer at the default) and so can take a Ctrl-C."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert proc.poll() is None, proc.stdout.read()
        runs = {
            pid: cmd for pid, cmd in _pids_mentioning(str(tmp_path)).items() if " baseline " in cmd
        }
        with contextlib.suppress(OSError):  # one may exit between listing and reading
            if len(runs) == count and all(_sigint_disposition(p) != "default" for p in runs):
                return list(runs)
        time.sleep(0.1)
    raise AssertionError(f"the planner runs did not start: {_processes_mentioning(str(tmp_path))}")


# A planner run that would go on for hours.
LONG_PLANNER = ["--algos", "planner:pibt", "--layouts", "small", "--set", "env.max_steps=10000000"]


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc to find left-over runs")
@pytest.mark.parametrize("backend", ["local", "ray"])
def test_sigterm_stops_every_run_with_a_checkpoint_and_leaves_nothing_running(tmp_path, backend):
    import signal
    import time

    if backend == "ray":
        pytest.importorskip("ray", reason="ray is not installed (pip install 'agvmarl[ray]')")
    cmd = [sys.executable, "-m", "agvmarl.cli", "sweep", "--out", str(tmp_path)]
    cmd += ["--algos", "qmix", "--layouts", "small", "--seeds", "2", "--workers", "2"]
    cmd += ["--backend", backend]
    for text in ENDLESS:
        cmd += ["--set", text]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    runs = [tmp_path / "runs" / "small" / "qmix" / f"seed{k}" for k in range(2)]
    try:
        deadline = time.time() + 180
        while time.time() < deadline and proc.poll() is None:
            if all((r / "checkpoints" / "last.pt").exists() for r in runs):
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stdout.read()
        proc.send_signal(signal.SIGTERM)
        output, _ = proc.communicate(timeout=180)
    finally:
        proc.kill()
        left = _processes_mentioning(str(tmp_path))
        _kill_all_mentioning(str(tmp_path))
    assert proc.returncode == 130, output
    for run in runs:
        status = json.loads((run / "status.json").read_text())
        assert status["state"] == "interrupted", (run, status)
        assert status["training_step"] > 0
    assert left == []


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc for the runs' signals")
@pytest.mark.parametrize("how", ["SIGTERM to the sweep", "SIGHUP to its process group"])
def test_stopping_pool_workers_stops_their_planner_runs_at_once(tmp_path, how):
    # Pool workers ignore SIGINT; their runs must not, or a planner (which has no handler
    # of its own) would ignore the stop request and be killed after STOP_GRACE_S.
    import os
    import signal

    cmd = [sys.executable, "-m", "agvmarl.cli", "sweep", "--out", str(tmp_path), *LONG_PLANNER]
    cmd += ["--seeds", "2", "--workers", "2"]
    # Its own process group, as a job of a terminal's shell (which a hang-up reaches).
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        pids = _wait_for_planner_runs(tmp_path, proc, 2)
        assert {_sigint_disposition(pid) for pid in pids} == {"caught"}
        t0 = time.time()
        if how.startswith("SIGTERM"):
            proc.send_signal(signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGHUP)
        output, _ = proc.communicate(timeout=120)
        seconds = time.time() - t0
    finally:
        proc.kill()
        left = _processes_mentioning(str(tmp_path))
        _kill_all_mentioning(str(tmp_path))
    assert proc.returncode == 130, output
    assert seconds < 60 and left == []
    for seed in (0, 1):  # each run stopped on the sweep's SIGINT, not on a SIGKILL
        log = tmp_path / "runs" / "small" / "planner-pibt" / f"seed{seed}" / "sweep.log"
        assert re.search("agvmarl: interrupted|KeyboardInterrupt", log.read_text())


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc to find the run")
def test_the_run_lock_outlives_a_killed_sweep(tmp_path):
    import signal

    cmd = [sys.executable, "-m", "agvmarl.cli", "sweep", "--out", str(tmp_path), *LONG_PLANNER]
    proc = subprocess.Popen(cmd + ["--seeds", "1"], stdout=subprocess.PIPE, text=True)
    run = tmp_path / "runs" / "small" / "planner-pibt" / "seed0"
    try:
        (pid,) = _wait_for_planner_runs(tmp_path, proc, 1)
        proc.send_signal(signal.SIGKILL)  # no clean-up at all, as after an OOM kill
        proc.wait(timeout=30)
        assert _pids_mentioning(str(tmp_path)).keys() == {pid}  # the run trains on...
        # ... and keeps its run directory locked
        with pytest.raises(AgvmarlError, match="another process"), sweep._run_lock(run):
            pass
    finally:
        _kill_all_mentioning(str(tmp_path))
    # The lock goes with the run's last process: once that is gone (a killed process can
    # take a moment to release its files on a busy machine), the lock can be taken again.
    deadline = time.monotonic() + 60
    while True:
        try:
            with sweep._run_lock(run):
                break
        except AgvmarlError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    assert not _pids_mentioning(str(tmp_path))


def test_bad_set_keys_fail_before_any_run_starts(tmp_path):
    algos = ["qmix", "planner:pibt"]
    sweep.check_overrides(algos, ["small"], "paper", ["lr=0.001", "env.pick_steps=3"])
    with pytest.raises(ConfigError, match="--set for qmix: unknown config key lrr"):
        sweep.check_overrides(algos, ["small"], None, ["lrr=0.1"])
    with pytest.raises(ConfigError, match="lr: expected a number"):
        sweep.check_overrides(algos, ["small"], None, ["lr=abc"])
    with pytest.raises(ConfigError, match="unknown config key env.pick_step"):
        sweep.check_overrides(algos, ["small"], None, ["env.pick_step=3"])
    with pytest.raises(ConfigError, match="--set for the planners: unknown config key pick_s"):
        sweep.check_overrides(["planner:pibt"], ["small"], None, ["env.pick_s=3"])
    proc = subprocess.run(
        [sys.executable, "-m", "agvmarl.cli", "sweep", "--out", str(tmp_path)]
        + ["--algos", "iql", "--layouts", "small", "--seeds", "1", "--set", "lrr=1"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "unknown config key lrr" in proc.stderr
    assert not (tmp_path / "runs").exists()


def test_planner_runs_in_a_learner_grid_really_run(tmp_path):
    # What `reproduce` does: one grid with a run preset, learner --set keys and planners.
    proc = subprocess.run(
        [sys.executable, "-m", "agvmarl.cli", "sweep", "--out", str(tmp_path)]
        + ["--algos", "planner:pibt", "--layouts", "small", "--seeds", "1", "--preset"]
        + ["paper", "--set", "env.max_steps=20", "--set", "lr=0.001"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (run,) = find_runs(tmp_path)
    assert run.algo == "planner:pibt" and run.status["state"] == "finished"
    assert run.config["env"]["max_steps"] == 20
