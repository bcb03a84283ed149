"""Bad input to the experiment commands: refused by name before any work, nothing half-written."""

import shutil

import pytest

from agvmarl.cli import main

from .conftest import write_run


def _error(args, capsys):
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("agvmarl: error:") and "\n" not in err, err
    return err


def test_transfer_checks_its_output_and_planners_first(tmp_path, capsys):
    # Neither check needs the sources: both fail before any episode is played.
    nowhere = str(tmp_path / "nothing-here")
    err = _error(["transfer", nowhere, "--layouts", "small", "--out", "t.csv"], capsys)
    assert "--out t.csv: the file must end in .md" in err
    err = _error(["transfer", nowhere, "--layouts", "small", "--planner", "astar"], capsys)
    assert "unknown planner 'astar'" in err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--fps", "nan"], "--fps must be a number > 0, got nan"),
        (["--cell", "100000"], "--cell must be in 4 … 64 pixels, got 100000"),
        (["--every", "0"], "--every must be >= 1, got 0"),
    ],
)
def test_watch_names_the_bad_value(tmp_path, capsys, args, message):
    err = _error(["watch", "--random", "--gif", str(tmp_path / "w.gif"), *args], capsys)
    assert message in err
    assert not (tmp_path / "w.gif").exists()


def test_heatmap_plays_a_run_on_the_layout_it_is_given(results_dir, tmp_path, capsys):
    run = results_dir / "runs" / "small" / "iql" / "seed0"  # synthetic: random valid actions
    out = str(tmp_path / "h.png")
    args = ["heatmap", str(run), "--episodes", "1", "--steps", "5", "--out", out]
    assert main(args) == 0
    assert "48 visits" in capsys.readouterr().out  # 8 AGVs x 6 positions on small
    assert main([*args, "--layout", "large"]) == 0
    assert "84 visits" in capsys.readouterr().out  # 14 AGVs on large


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--seeds=-1"], "seeds must be >= 0"),
        (["--seeds", "1", "--workers", "0"], "--workers must be >= 1, got 0"),
        (["--seeds", "1", "--backend", "ray", "--cpus-per-run", "-1"], "--cpus-per-run must be"),
        (["--seeds", "1", "--address", "auto"], "--address is for --backend ray"),
    ],
)
def test_sweep_arguments_are_checked_before_anything_is_written(tmp_path, capsys, args, message):
    out = tmp_path / "sweep"
    base = ["sweep", "--algos", "iql", "--layouts", "small", "--synthetic", "--out", str(out)]
    err = _error([*base, *args], capsys)
    assert message in err
    assert not out.exists()


def test_a_planner_grid_refuses_learner_options(tmp_path, capsys):
    base = ["sweep", "--algos", "planner:greedy", "--layouts", "small", "--seeds", "1"]
    err = _error([*base, "--out", str(tmp_path / "s"), "--set", "max_steps=5"], capsys)
    assert "--set max_steps=5: no run of this grid uses it" in err and "env.KEY" in err


def test_a_dry_run_checks_the_manifest_too(tmp_path, capsys):
    out = str(tmp_path / "s")
    base = ["sweep", "--algos", "iql", "--layouts", "small", "--seeds", "1", "--out", out]
    assert main([*base, "--synthetic", "--set", "total_steps=100", "--set", "eval_every=50"]) == 0
    capsys.readouterr()
    err = _error([*base, "--synthetic", "--dry-run"], capsys)
    assert "was swept with overrides" in err


def test_collect_refuses_a_destination_inside_its_source(results_dir, tmp_path, capsys):
    source = tmp_path / "res"
    shutil.copytree(results_dir, source)
    err = _error(["collect", str(source), str(source / "kept")], capsys)
    assert "lies inside" in err
    assert not (source / "kept").exists()


def test_a_binary_metrics_file_is_named(tmp_path, capsys):
    run = write_run(tmp_path / "runs/small/iql/seed0", {"algo": "iql", "layout": "small"}, [])
    (run / "metrics.csv").write_bytes(bytes(range(128, 256)) * 3)
    err = _error(["plot", str(tmp_path)], capsys)
    assert "metrics.csv: not a text CSV file" in err


def test_a_run_without_evaluations_is_named_and_left_out(tmp_path):
    config = {"algo": "iql", "layout": "small"}
    rows = [{"training_step": s, "deliveries": 10.0} for s in range(0, 50, 10)]
    write_run(tmp_path / "runs/small/iql/seed0", {**config, "seed": 0}, rows)
    write_run(tmp_path / "runs/small/iql/seed1", {**config, "seed": 1}, [])  # header only
    assert main(["plot", str(tmp_path), "--format", "png"]) == 0
    md = (tmp_path / "tables/final.md").read_text()
    assert "| small | iql | 1 |" in md
    assert "Left out, no evaluations in metrics.csv: small/iql seed 1" in md


def test_plot_out_is_a_folder(results_dir, tmp_path, capsys):
    err = _error(["plot", str(results_dir), "--out", str(tmp_path / "curves.png")], capsys)
    assert "a folder for the figures, not a file name" in err
    assert not (tmp_path / "curves.png").exists()


def test_seed_lists_stay_within_what_runs_accept():
    from agvmarl.errors import ConfigError
    from agvmarl.experiments.sweep import parse_seeds

    with pytest.raises(ConfigError, match="run seeds must be <= 2\\*\\*31-1"):
        parse_seeds("2147483648,5")
    with pytest.raises(ConfigError, match="at most 10000"):
        parse_seeds("3000000000")  # a count: would have built a 3-billion-item list
    with pytest.raises(ConfigError, match="over 10000 seeds"):
        parse_seeds("0-3000000000")


@pytest.fixture
def ctrl_c_raises():
    """SIGINT raises KeyboardInterrupt in this test, as in a terminal. A suite started as a
    background job (``cmd &`` in a script) inherits SIGINT ignored, and then a stop sent to
    the process does nothing at all."""
    import signal

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.mark.skipif(not hasattr(__import__("signal"), "pthread_sigmask"), reason="POSIX only")
def test_a_stop_taken_by_another_thread_during_start_up_is_an_ordinary_interrupt(
    monkeypatch, capsys, ctrl_c_raises
):
    # The kernel gives a process's SIGINT to a thread that does not block it (one a library
    # started at import); Python then runs the handler in the main thread at once, inside
    # whatever is importing. A library that wraps what it catches must not see it.
    import os
    import signal
    import threading
    import time

    import agvmarl.cli

    real = agvmarl.cli.build_parser
    go, sent = threading.Event(), threading.Event()

    def other_thread() -> None:  # started before main() blocks the signal: it does not
        go.wait()
        os.kill(os.getpid(), signal.SIGINT)
        sent.set()

    def a_library_that_wraps_errors():
        try:
            go.set()
            sent.wait()
            time.sleep(0.05)
            sum(range(10_000))  # the interpreter runs pending handlers by now
        except BaseException as exc:
            raise ImportError("a wrapped import error") from exc
        return real()

    helper = threading.Thread(target=other_thread)
    helper.start()
    monkeypatch.setattr(agvmarl.cli, "build_parser", a_library_that_wraps_errors)
    try:
        assert agvmarl.cli.main(["layout", "show", "small"]) == 130
    finally:
        helper.join()
    assert "agvmarl: interrupted" in capsys.readouterr().err


@pytest.mark.skipif(not hasattr(__import__("signal"), "pthread_sigmask"), reason="POSIX only")
def test_a_stop_during_start_up_is_an_ordinary_interrupt(monkeypatch, capsys, ctrl_c_raises):
    # A sweep's SIGINT can reach a run while numpy or torch are still importing; it must
    # end the run like any Ctrl-C ("agvmarl: interrupted", 130), not as a traceback.
    import os
    import signal

    import agvmarl.cli

    real = agvmarl.cli.build_parser

    def interrupted_while_importing():
        os.kill(os.getpid(), signal.SIGINT)
        return real()

    monkeypatch.setattr(agvmarl.cli, "build_parser", interrupted_while_importing)
    assert agvmarl.cli.main(["layout", "show", "small"]) == 130
    assert "agvmarl: interrupted" in capsys.readouterr().err
