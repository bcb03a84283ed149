"""The fleet-size study (``agvmarl scale``): cells as run directories, tables, figures."""

import csv

import pytest
from tiny import TINY as LEARNER_TINY

from agvmarl.cli import main
from agvmarl.errors import AgvmarlError, ConfigError
from agvmarl.experiments import scale
from agvmarl.experiments.sources import from_run
from agvmarl.learn.api import train
from agvmarl.rundir import HELD_OUT_SEED, read_config, read_episodes
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.episodes import evaluate

from .conftest import write_run

TINY = {**LEARNER_TINY, "total_steps": 4}
REQUIRED = ("controller", "layout", "agvs", "deliveries_per_100_steps", "ms_per_step")


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One tiny trained run on ``small`` (8 AGVs), with its checkpoint."""
    root = tmp_path_factory.mktemp("scale_run")
    run = root / "runs/small/qmix/seed0"
    train("small", "qmix", {**TINY, "seed": 0}, out=run)
    return run


def test_every_fleet_warehouse_has_its_fleet_at_a_realistic_density():
    for agvs in scale.FLEETS:
        layout = scale.fleet_layout(agvs)
        assert layout.n_chargers == agvs  # one AGV per charging cell
        assert 0.045 <= agvs / layout.n_cells <= 0.06, agvs
    assert scale.fleet_layout(500).rows == scale.fleet_layout(500).cols == 100


def test_a_two_size_study_end_to_end(tmp_path, trained, capsys):
    out = tmp_path / "study"
    argv = ["scale", "--out", str(out), "--fleets", "20,50", "--planners", "pibt"]
    argv += ["--runs", str(trained), "--episodes", "2", "--steps", "30", "--format", "png"]
    assert main([*argv, "--cap", "pibt:50=20"]) == 0
    printed = capsys.readouterr().out
    assert "4 cells played" in printed and "fleet50/qmix-small-seed0/seed0: finished" in printed
    cell = out / "runs/fleet50/qmix-small-seed0/seed0"
    config = read_config(cell)
    assert config["generator"] == {**scale.FLEETS[50].params(50)}
    assert config["episode_seeds"] == [HELD_OUT_SEED, HELD_OUT_SEED + 1]
    # A cell is the trained policy in the generated warehouse, episode by episode.
    episodes = read_episodes(cell / "episodes.csv")
    source = from_run(trained).on(str(out / "layouts/fleet50.txt"))
    for i in range(2):
        direct = evaluate(
            source.policy, source.layout, 1, HELD_OUT_SEED + i, WarehouseConfig(max_steps=30)
        )
        assert episodes["deliveries"][i] == direct.episodes[0]["deliveries"]
        assert episodes["decisions"][i] == 30 and episodes["ms_per_step"][i] > 0
    with (out / "tables/scale.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert set(REQUIRED) <= set(rows[0])
    got = {(r["controller"], r["trained_on"], int(r["agvs"])): r for r in rows}
    assert set(got) == {
        (c, t, n)
        for n in (20, 50)
        for c, t in (("bound", ""), ("planner:pibt", ""), ("qmix", "small"))
    }
    pibt = got[("planner:pibt", "", 50)]
    assert pibt["steps"] == "20"  # the cap
    assert float(pibt["deliveries_per_100_steps"]) == pytest.approx(
        100 * float(pibt["deliveries"]) / 20
    )
    for row in rows:
        if row["controller"] == "bound":
            assert row["ms_per_step"] == ""  # the bound decides nothing
            continue
        for metric in ("deliveries_per_100_steps", "ms_per_step"):
            low, mid, high = (float(row[metric + end]) for end in ("_low", "", "_high"))
            assert low <= mid <= high
        assert float(row["ms_per_step_high"]) > float(row["ms_per_step_low"])
    # The bound is above every controller at every size.
    for n in (20, 50):
        bound = float(got[("bound", "", n)]["deliveries_per_100_steps"])
        assert all(
            float(r["deliveries_per_100_steps"]) <= bound for r in rows if int(r["agvs"]) == n
        )
    md = (out / "tables/scale.md").read_text()
    assert "| qmix (trained on small) |" in md and "pibt at 50 AGVs: 20 steps" in md
    for stem in ("scale_throughput", "scale_decision_time"):
        assert (out / f"figures/{stem}.png").stat().st_size > 0
    # Again: every cell is finished, nothing is played, the tables are the same.
    before = (out / "tables/scale.csv").read_text()
    assert main([*argv, "--cap", "pibt:50=20"]) == 0
    assert "0 cells played, 4 skipped" in capsys.readouterr().out
    assert (out / "tables/scale.csv").read_text() == before


def test_two_studies_play_the_same_episodes(tmp_path):
    """What the Ray check relies on: a cell's episodes are a function of its spec alone."""
    files = []
    for name in ("a", "b"):
        cells = scale.build_cells([20], ["greedy"], [], tmp_path / name, episodes=2, steps=25)
        report = scale.run_study(cells, log=None)
        assert report.ok and len(report.ran) == 1
        episodes = read_episodes(tmp_path / name / "runs/fleet20/planner-greedy/seed0/episodes.csv")
        for column in scale.TIMING_COLUMNS[1:]:
            episodes.pop(column)
        files.append(episodes)
    assert files[0].keys() == files[1].keys()
    for key in files[0]:
        assert files[0][key].tolist() == pytest.approx(files[1][key].tolist(), nan_ok=True)


def test_bad_runs_and_options_are_refused(tmp_path, trained, capsys):
    with pytest.raises(AgvmarlError, match="no such directory"):
        scale.learner_sources([tmp_path / "nothing"])
    collected = write_run(
        tmp_path / "collected",
        {"algo": "qmix", "layout": "small", "seed": 0},
        [{"training_step": 0}],
    )
    with pytest.raises(AgvmarlError, match="no checkpoints/model.pt"):
        scale.learner_sources([collected])
    planner = write_run(
        tmp_path / "planner",
        {"planner": "pibt", "layout": "small", "seed": 0},
        [{"training_step": 0}],
    )
    with pytest.raises(AgvmarlError, match="planner runs only"):
        scale.learner_sources([planner])
    unfinished = write_run(
        tmp_path / "u",
        {"algo": "iql", "layout": "small", "seed": 0},
        [{"training_step": 0}],
        state="interrupted",
    )
    with pytest.raises(AgvmarlError, match="not finished"):
        scale.learner_sources([unfinished])
    assert [r.path for r in scale.learner_sources([trained, trained])] == [trained]
    with pytest.raises(ConfigError, match="fleet size 70: no warehouse"):
        scale.parse_fleets("50,70")
    with pytest.raises(ConfigError, match="CONTROLLER:AGVS=STEPS"):
        scale.parse_caps(["whca=200"])
    with pytest.raises(ConfigError, match="no controller 'whca'"):
        scale.build_cells([20], ["pibt"], [], tmp_path / "s", caps={("whca", 20): 10})
    # The command says it in one line, before anything is played.
    assert main(["scale", "--out", str(tmp_path / "s"), "--runs", str(collected)]) == 2
    assert "no checkpoints/model.pt" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
    with pytest.raises(AgvmarlError, match="no fleet-size study"):
        scale.read_cells(tmp_path)
