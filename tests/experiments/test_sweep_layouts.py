"""A sweep keeps every layout's runs apart: ``OUT/runs/<layout name>/`` holds one layout only."""

import subprocess
import sys
from pathlib import Path

import pytest

from agvmarl.errors import AgvmarlError, ConfigError
from agvmarl.experiments import sweep
from agvmarl.experiments.runs import find_runs
from agvmarl.experiments.synthetic import synthetic_run_fn, write_synthetic_run
from agvmarl.sim.layout import generate_layout, load_layout

TINY = ("total_steps=200", "eval_every=100")


def layout_file(path: Path, seed: int = 0) -> str:
    """A valid layout file at ``path``; another ``seed`` gives other cells."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(generate_layout(seed=seed, empty_fraction=0.3).to_text())
    return str(path)


def test_two_layouts_of_one_name_are_refused_naming_both(tmp_path):
    a = layout_file(tmp_path / "a" / "w.txt")
    b = layout_file(tmp_path / "b" / "w.txt", seed=1)
    with pytest.raises(ConfigError, match="are both named 'w'") as err:
        sweep.build_grid(["iql"], [a, b], [0], tmp_path / "out")
    assert a in str(err.value) and b in str(err.value) and "\n" not in str(err.value)
    # The same file spelled twice would share the folder as well.
    with pytest.raises(ConfigError, match="both named 'w'"):
        sweep.build_grid(["iql"], [a, f"{tmp_path}/a/./w.txt"], [0], tmp_path)
    assert not (tmp_path / "out").exists()


def test_a_file_named_like_a_built_in_layout_is_refused(tmp_path):
    # Even with the built-in's own cells: tables could not tell its runs from the built-in's.
    copy = tmp_path / "x" / "small.txt"
    copy.parent.mkdir()
    copy.write_text(load_layout("small").to_text())
    for layouts, why in ((["small", str(copy)], "both"), ([str(copy)], "like the built-in")):
        with pytest.raises(ConfigError, match=f"{why} named 'small'|named 'small' {why}") as err:
            sweep.build_grid(["iql"], layouts, [0], tmp_path / "out")
        assert str(copy) in str(err.value)


def test_a_layout_name_that_would_hide_its_runs_is_refused(tmp_path):
    hidden = layout_file(tmp_path / ".w.txt")  # find_runs skips folders named .*
    with pytest.raises(ConfigError, match="cannot name a runs/ folder"):
        sweep.build_grid(["iql"], [hidden], [0], tmp_path / "out")


def test_layouts_of_different_names_get_different_folders(tmp_path):
    a = layout_file(tmp_path / "a" / "w1.txt")
    b = layout_file(tmp_path / "a" / "w2.txt", seed=1)
    specs = sweep.build_grid(["iql"], ["small", a, b], [0], tmp_path / "out")
    dirs = [Path(s.run_dir).relative_to((tmp_path / "out").resolve()) for s in specs]
    assert dirs == [Path(f"runs/{k}/iql/seed0") for k in ("small", "w1", "w2")]
    assert [s.name for s in specs] == ["small/iql/seed0", "w1/iql/seed0", "w2/iql/seed0"]


@pytest.mark.parametrize("stop_after", [None, 1], ids=["finished", "interrupted"])
def test_a_sweep_never_reuses_runs_of_another_layout_file(tmp_path, stop_after):
    a = layout_file(tmp_path / "a" / "w.txt")
    b = layout_file(tmp_path / "b" / "w.txt", seed=1)  # same name, other cells
    out = tmp_path / "out"
    sets = TINY + (() if stop_after is None else (f"stop_after={stop_after}",))
    first = sweep.build_grid(["iql"], [a], [0, 1], out, overrides=sets)
    sweep.run_sweep(first, synthetic_run_fn, log=None)
    with pytest.raises(ConfigError, match="was run on layout") as err:
        sweep.build_grid(["iql"], [b], [0, 1], out, overrides=sets)
    message = str(err.value)
    assert a in message and b in message and "other cells" in message and "\n" not in message
    # The runs of the first layout were left as they were.
    assert {r.config["layout"] for r in find_runs(out)} == {a}


def test_the_same_cells_by_another_path_continue_the_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a = layout_file(Path("a") / "w.txt")
    first = sweep.build_grid(["iql"], [a], [0], "out", overrides=TINY)
    assert sweep.run_sweep(first, synthetic_run_fn, log=None).ok
    copy = layout_file(tmp_path / "copy" / "w.txt")  # the same cells in another file
    for same in ("./a/w.txt", str(tmp_path / "a" / "w.txt"), copy):
        again = sweep.build_grid(["iql"], [same], [0], "out", overrides=TINY)
        report = sweep.run_sweep(again, synthetic_run_fn, log=None)
        assert report.ran == [] and len(report.skipped) == 1


def test_a_run_recorded_on_a_layout_that_is_gone_is_not_reused(tmp_path):
    a = layout_file(tmp_path / "a" / "w.txt")
    b = layout_file(tmp_path / "b" / "w.txt")  # same cells, but the first file is gone
    sweep.run_sweep(
        sweep.build_grid(["iql"], [a], [0], tmp_path / "out", overrides=TINY),
        synthetic_run_fn,
        log=None,
    )
    Path(a).unlink()
    with pytest.raises(ConfigError, match="cannot be read from here to compare"):
        sweep.build_grid(["iql"], [b], [0], tmp_path / "out", overrides=TINY)


def test_a_built_in_layout_is_not_taken_for_another(tmp_path):
    (spec,) = sweep.build_grid(["iql"], ["small"], [0], tmp_path, overrides=TINY)
    write_synthetic_run(spec.run_dir, "iql", "large", 0, total_steps=100, eval_every=100)
    with pytest.raises(ConfigError, match="was run on layout 'large', another layout"):
        sweep.build_grid(["iql"], ["small"], [0], tmp_path, overrides=TINY)


def test_run_one_rechecks_the_layout_under_the_lock(tmp_path):
    # Another sweep may start the run on another layout after this one planned it.
    a = layout_file(tmp_path / "a" / "w.txt")
    b = layout_file(tmp_path / "b" / "w.txt", seed=1)
    (spec,) = sweep.build_grid(["iql"], [a], [0], tmp_path / "out", overrides=TINY)
    write_synthetic_run(spec.run_dir, "iql", b, 0, total_steps=100, eval_every=100)
    with pytest.raises(AgvmarlError, match="was run on layout"):
        sweep.run_one(spec)
    assert (Path(spec.run_dir) / "config.yaml").read_text().count(b) == 1  # left alone


def test_cli_refuses_two_layouts_of_one_name(tmp_path):
    copy = tmp_path / "x" / "small.txt"
    copy.parent.mkdir()
    copy.write_text(load_layout("small").to_text())
    proc = subprocess.run(
        [sys.executable, "-m", "agvmarl.cli", "sweep", "--synthetic", "--out", str(tmp_path)]
        + ["--algos", "iql", "--seeds", "1", "--layouts", f"small,{copy}"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
    assert "'small'" in proc.stderr and str(copy) in proc.stderr
    assert not (tmp_path / "runs").exists() and not (tmp_path / "sweep.yaml").exists()
