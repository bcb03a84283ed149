import math
import subprocess
import sys

import numpy as np
import pytest

from agvmarl.errors import AgvmarlError, ConfigError
from agvmarl.experiments.runs import find_runs, group_runs, read_run, warehouse_config

from .conftest import write_run


def test_reads_run_dirs_and_groups_them(results_dir):
    runs = find_runs(results_dir)
    assert len(runs) == 2 * 4 * 3
    grouped = group_runs(runs)
    assert list(grouped) == ["small", "large"]  # the paper's order
    assert list(grouped["small"]) == ["qmix-local", "vdn", "iql", "planner:pibt"]
    run = grouped["large"]["vdn"][1]
    assert (run.layout, run.algo, run.seed, run.state) == ("large", "vdn", 1, "finished")
    assert run.n_evals == 11
    assert run.metrics["training_step"][-1] == 500
    assert grouped["small"]["planner:pibt"][0].is_planner


def test_metrics_repeated_steps_and_missing_values(tmp_path):
    rows = [
        {"training_step": 0, "episode_reward": 1.0},
        {"training_step": 10, "episode_reward": 2.0, "avg_path_length": "nan"},
        {"training_step": 10, "episode_reward": 3.0},  # re-evaluated after a resume
        {"training_step": 5, "episode_reward": 9.0},
    ]
    run = read_run(
        write_run(
            tmp_path / "r", {"algo": "iql", "layout": "small", "seed": 3}, rows, state="interrupted"
        )
    )
    assert run.metrics["training_step"].tolist() == [0, 5, 10]
    assert run.metrics["episode_reward"].tolist() == [1.0, 9.0, 3.0]
    assert np.isnan(run.metrics["avg_path_length"]).all()
    assert run.state == "interrupted"


def test_missing_keys_fall_back_on_the_sweep_folders(tmp_path):
    run_dir = write_run(tmp_path / "runs" / "large" / "qmix" / "seed4", {}, [])
    run = read_run(run_dir)
    assert (run.layout, run.algo, run.seed, run.n_evals) == ("large", "qmix", 4, 0)


def test_not_a_results_dir(tmp_path):
    with pytest.raises(AgvmarlError, match="not a results directory"):
        find_runs(tmp_path)
    with pytest.raises(AgvmarlError, match="no such directory"):
        find_runs(tmp_path / "nope")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "config.yaml").write_text("[unclosed")
    (tmp_path / "bad" / "metrics.csv").write_text("training_step\n")
    with pytest.raises(AgvmarlError, match="not valid YAML"):
        find_runs(tmp_path)


def test_cli_says_one_line_for_a_bad_results_dir(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "agvmarl.cli", "plot", str(tmp_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "not a results directory" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_warehouse_config_of_a_run():
    assert warehouse_config({"env": {"pick_steps": 5}, "lr": 1e-3}).pick_steps == 5
    assert warehouse_config({"max_steps": 200, "algo": "iql"}).max_steps == 200
    assert warehouse_config({}).max_steps == 500
    with pytest.raises(ConfigError, match="warehouse options"):
        warehouse_config({"env": {"max_steps": 0}})
    assert math.isfinite(warehouse_config({"env": {}}).max_steps)


def test_collect_copies_small_files_of_finished_runs_only(tmp_path):
    from agvmarl.experiments.runs import collect_runs
    from agvmarl.rundir import KEPT_FILES

    rows = [{"training_step": 0, "deliveries": 1.0}, {"training_step": 10, "deliveries": 5.0}]
    src = tmp_path / "src"
    done = write_run(src / "a", {"algo": "qmix", "layout": "small", "seed": 3}, rows)
    (done / "checkpoints").mkdir()
    (done / "checkpoints" / "last.pt").write_bytes(b"big")
    (done / "episodes.csv").write_text("training_step,env_steps,episode,seed,deliveries\n")
    write_run(src / "b", {"algo": "iql", "layout": "small", "seed": 0}, rows, state="running")
    write_run(src / "c", {"planner": "pibt", "layout": "large", "seed": 1}, rows)
    dest = tmp_path / "dest"
    actions = {f"{r.algo}/{r.seed}": a for r, a in collect_runs(src, dest)}
    assert actions == {"qmix/3": "copied", "iql/0": "unfinished", "planner:pibt/1": "copied"}
    target = dest / "runs" / "small" / "qmix" / "seed3"
    assert sorted(p.name for p in target.iterdir()) == sorted(KEPT_FILES)
    assert (dest / "runs" / "large" / "planner-pibt" / "seed1" / "metrics.csv").is_file()
    assert sorted(r.algo for r in find_runs(dest)) == ["planner:pibt", "qmix"]
    # Again: nothing to do. A changed source run is kept out unless forced.
    assert {a for _, a in collect_runs(src, dest)} == {"same", "unfinished"}
    write_run(src / "a", {"algo": "qmix", "layout": "small", "seed": 3}, rows[:1])
    assert ("qmix", "differs") in {(r.algo, a) for r, a in collect_runs(src, dest)}
    assert len(read_run(target).metrics["training_step"]) == 2
    collect_runs(src, dest, force=True)
    assert len(read_run(target).metrics["training_step"]) == 1
    proc = subprocess.run(
        [sys.executable, "-m", "agvmarl.cli", "collect", str(src), str(dest), "--unfinished"],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0 and "copied   small/iql/seed0" in proc.stdout, proc.stdout


@pytest.mark.parametrize(
    ("content", "why"), [(b"{trunc", "not valid JSON"), (b"[1, 2]", "not a JSON object (list)")]
)
def test_a_damaged_status_json_is_named_and_the_run_left_out(tmp_path, content, why):
    from agvmarl.experiments.plots import left_out_note
    from agvmarl.experiments.runs import collect_runs

    rows = [{"training_step": 0, "deliveries": 1.0}, {"training_step": 10, "deliveries": 5.0}]
    src = tmp_path / "src"
    write_run(src / "a", {"algo": "qmix", "layout": "small", "seed": 3}, rows)
    damaged = write_run(src / "b", {"algo": "iql", "layout": "small", "seed": 0}, rows)
    (damaged / "status.json").write_bytes(content)
    run = read_run(damaged)
    assert run.state == "unreadable" and run.unfinished
    assert run.status["problem"] == f"{damaged / 'status.json'}: {why}"
    # Not even --unfinished copies it: whether it finished is unknown.
    actions = {r.algo: a for r, a in collect_runs(src, tmp_path / "dest", include_unfinished=True)}
    assert actions == {"qmix": "copied", "iql": "unreadable"}
    assert left_out_note(find_runs(src)) == (
        f"Left out, status.json unreadable: small/iql seed 0 ({run.status['problem']})."
    )
    proc = subprocess.run(
        [sys.executable, "-m", "agvmarl.cli", "collect", str(src), str(tmp_path / "d2")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1, proc.stdout
    assert f"skipped  {run.status['problem']}" in proc.stderr


def test_a_missing_status_json_is_not_damage(tmp_path):
    run_dir = write_run(tmp_path / "r", {"algo": "iql", "layout": "small", "seed": 0}, [])
    (run_dir / "status.json").unlink()
    run = read_run(run_dir)
    assert run.status == {} and run.state == "unknown" and not run.unfinished


def test_a_cell_that_is_not_a_number_is_named(tmp_path):
    rows = [{"training_step": 0, "deliveries": 1.0}, {"training_step": 10, "deliveries": "1,5x"}]
    run_dir = write_run(tmp_path / "r", {"algo": "iql", "layout": "small", "seed": 0}, rows)
    with pytest.raises(AgvmarlError, match=r"metrics.csv: line 3, column deliveries: '1,5x'"):
        read_run(run_dir)


def test_a_run_with_a_replaced_warehouse_option_is_refused_by_name() -> None:
    from agvmarl.errors import ConfigError
    from agvmarl.experiments.runs import warehouse_config

    with pytest.raises(ConfigError, match="distance was replaced"):
        warehouse_config({"algo": "iql", "env": {"distance": "shortest"}})
    assert warehouse_config({"env": {"pick_steps": 4}}).pick_steps == 4


@pytest.mark.parametrize(
    "key, value",
    [
        ("algo", "../../../x"),
        ("algo", "a/b"),
        ("algo", ".."),
        ("algo", ".hidden"),
        ("algo", "tab\there"),
        ("layout", ".."),
    ],
)
def test_collect_refuses_names_that_leave_the_destination(tmp_path, key, value):
    from agvmarl.cli import main
    from agvmarl.experiments.runs import collect_runs

    src, dest = tmp_path / "deep" / "er" / "src", tmp_path / "deep" / "er" / "dest"
    config = {"algo": "iql", "layout": "small", "seed": 0, key: value}
    write_run(src / "r", config, [{"training_step": 0, "deliveries": 1.0}])
    with pytest.raises(AgvmarlError, match="cannot name a folder or file"):
        collect_runs(src, dest)
    assert main(["collect", str(src), str(dest)]) == 2  # one line, no traceback
    written = {p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file()}
    assert all(p.parts[:4] == ("deep", "er", "src", "r") for p in written), written


def test_a_layout_file_path_in_a_run_names_its_stem(tmp_path):
    write_run(tmp_path / "r", {"algo": "iql", "layout": "../maps/w.txt", "seed": 0}, [{"a": 1.0}])
    assert read_run(tmp_path / "r").layout == "w"
