"""Zero-shot transfer: a trained run played on layouts it was not trained on."""

import csv

import pytest
from tiny import TINY as LEARNER_TINY

from agvmarl.cli import main
from agvmarl.errors import AgvmarlError
from agvmarl.experiments import transfer
from agvmarl.experiments.sources import from_run
from agvmarl.experiments.tables import to_markdown, write_section
from agvmarl.learn.api import train
from agvmarl.rundir import HELD_OUT_SEED
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.episodes import evaluate
from agvmarl.sim.layout import generate_layout

from .conftest import interrupt_transfer_at

TINY = {**LEARNER_TINY, "total_steps": 4}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Two tiny trained runs (seeds 0, 1) under RESULTS/runs, and a generated layout file."""
    root = tmp_path_factory.mktemp("transfer")
    for seed in (0, 1):
        train("small", "qmix", {**TINY, "seed": seed}, out=root / f"runs/small/qmix/seed{seed}")
    # 10 AGVs on a layout of another size and shape than small's 8 on 12x16.
    layout = generate_layout(block_rows=4, block_cols=3, stations=2, chargers=10, seed=3)
    path = root / "other.txt"
    path.write_text(layout.to_text())
    return root, path


def test_every_run_plays_every_layout_the_same_episodes(results):
    root, other = results
    runs = transfer.learner_runs([root, root / "runs/small/qmix/seed0"])
    assert [r.seed for r in runs] == [0, 1]  # a run named twice is played once
    cells = transfer.evaluate_transfer(
        runs, ["small", str(other)], ["greedy"], episodes=2, steps=80
    )
    assert [(c.algo, c.trained_on, c.evaluated_on) for c in cells] == [
        ("qmix", "small", "small"),
        ("qmix", "small", "other"),
        ("qmix", "small", "small"),
        ("qmix", "small", "other"),
        ("planner:greedy", "", "small"),
        ("planner:greedy", "", "other"),
    ]
    assert [c.in_domain for c in cells[:2]] == [True, False]
    # The transfer cell is exactly the run's policy in the other warehouse, same seeds.
    source = from_run(runs[0].path)
    first = HELD_OUT_SEED  # no run trained on these episodes
    direct = evaluate(source.policy, str(other), 2, first, WarehouseConfig(max_steps=80))
    assert cells[1].metrics == pytest.approx(direct.mean, nan_ok=True)
    assert cells[-1].metrics["deliveries"] > 0  # long enough for the planner to deliver
    assert all(c.metrics["collisions"] == 0 for c in cells)
    md = to_markdown(transfer.transfer_section(cells).tables)
    assert "| algorithm | trained on | runs | small | other |" in md
    assert "| qmix | small | 2 | **" in md  # in-domain in bold, 2 seeds with a CI
    assert "| planner:greedy | – | 1 |" in md
    _, path = write_section(transfer.transfer_section(cells), root / "t.md")
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6 and rows[1]["evaluated_on"] == "other"
    assert float(rows[1]["deliveries"]) == pytest.approx(direct.mean["deliveries"])


def test_transfer_cli_and_its_errors(results, tmp_path, capsys):
    root, other = results
    out = tmp_path / "tab" / "transfer.md"
    argv = ["transfer", str(root), "--layouts", f"small,{other}", "--episodes", "1"]
    assert main([*argv, "--steps", "10", "--out", str(out)]) == 0
    assert "qmix (small) on other" in capsys.readouterr().out
    assert out.is_file() and out.with_suffix(".csv").is_file()
    assert main([*argv[:3], "small,nowhere"]) == 2
    assert "nowhere" in capsys.readouterr().err
    assert main(["transfer", str(tmp_path), "--layouts", "small"]) == 2
    assert "not a results directory" in capsys.readouterr().err


def test_planner_runs_are_not_transfer_sources(tmp_path, capsys):
    run = tmp_path / "runs/small/planner-greedy/seed0"
    argv = ["baseline", "--planner", "greedy", "--episodes", "1", "--set", "max_steps=5"]
    assert main([*argv, "--out", str(run)]) == 0
    assert transfer.learner_runs([tmp_path]) == []
    capsys.readouterr()
    assert main(["transfer", str(tmp_path), "--layouts", "small"]) == 2
    assert "no finished learner runs in" in capsys.readouterr().err


def test_layout_show_and_generate(tmp_path, capsys):
    assert main(["layout", "show", "small"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("....CCCCCCCC....") and "12x16 cells, 8 AGVs" in text
    out = tmp_path / "g.txt"
    gen = ["layout", "generate", "--block-rows", "2", "--chargers", "5", "--seed", "1"]
    assert main([*gen, "--out", str(out)]) == 0
    assert "5 AGVs" in capsys.readouterr().out
    assert out.read_text() == generate_layout(block_rows=2, chargers=5, seed=1).to_text()
    assert main(["layout", "show", str(out)]) == 0  # the file parses as a layout
    capsys.readouterr()
    assert main(["layout", "generate", "--block-height", "3", "--block-width", "3"]) == 2
    assert "enclose their inner storage cells" in capsys.readouterr().err


def test_cells_round_trip_through_the_csv_and_resume_where_they_stopped(results, tmp_path):
    root, other = results
    runs = transfer.learner_runs([root])
    args = (runs, ["small", str(other)], ["greedy"])
    full = transfer.evaluate_transfer(*args, episodes=1, steps=20)
    _, path = write_section(transfer.transfer_section(full), tmp_path / "t.md")
    back = transfer.read_transfer_csv(path)
    assert [(c.source, c.evaluated_on, c.first_seed, c.steps) for c in back] == [
        (c.source, c.evaluated_on, HELD_OUT_SEED, 20) for c in full
    ]
    for a, b in zip(back, full, strict=True):
        assert a.metrics == pytest.approx(b.metrics, nan_ok=True)
    # Three cells logged one by one before an interruption: only the other three are played.
    partial = tmp_path / "p.csv"
    for cell in full[:3]:
        transfer.append_transfer_csv(cell, partial)
    played = []
    resumed = transfer.evaluate_transfer(
        *args,
        episodes=1,
        steps=20,
        progress=played.append,
        done=transfer.read_transfer_csv(partial),
    )
    assert [(c.source, c.evaluated_on) for c in played] == [
        (c.source, c.evaluated_on) for c in full[3:]
    ]
    assert [c.metrics["deliveries"] for c in resumed] == [c.metrics["deliveries"] for c in full]
    with pytest.raises(AgvmarlError, match="played with --episodes 1"):
        transfer.evaluate_transfer(*args, episodes=2, steps=20, done=back)


def test_a_damaged_transfer_csv_is_named(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("algo,layout\nqmix,small\n")
    with pytest.raises(AgvmarlError, match="bad.csv: not a transfer table"):
        transfer.read_transfer_csv(bad)
    head = ",".join(transfer.CSV_KEYS) + ",deliveries\n"
    bad.write_text(head + "qmix,small,small,r,1,5,,3.0\nqmix,small,large,r,1,5\n")
    with pytest.raises(AgvmarlError, match="bad.csv, line 3: 6 fields"):
        transfer.read_transfer_csv(bad)
    bad.write_text(head + "qmix,small,small,r,one,5,,3.0\n")
    with pytest.raises(AgvmarlError, match="line 2"):
        transfer.read_transfer_csv(bad)


def test_an_interrupted_transfer_keeps_its_cells_and_resumes(
    results, tmp_path, capsys, monkeypatch
):
    root, other = results
    out = tmp_path / "transfer.md"
    argv = ["transfer", str(root), "--layouts", f"small,{other}", "--episodes", "1"]
    argv += ["--steps", "10", "--planner", "greedy", "--out", str(out)]
    out.write_text("an earlier table\n")
    real = transfer.evaluate
    interrupt_transfer_at(monkeypatch, 3)
    assert main(argv) == 130
    err = capsys.readouterr().err
    partial = tmp_path / "transfer.partial.csv"
    assert f"2 cells kept in {partial}" in err and "--resume" in err
    assert len(transfer.read_transfer_csv(partial)) == 2
    assert out.read_text() == "an earlier table\n"  # replaced only by a finished table
    monkeypatch.setattr(transfer, "evaluate", real)
    assert main([*argv, "--resume"]) == 0
    text = capsys.readouterr().out
    assert "resuming: 2 cells kept" in text and text.count(" deliveries  [") == 4
    assert not partial.exists() and len(transfer.read_transfer_csv(out.with_suffix(".csv"))) == 6
    resumed_md = out.read_text()
    assert main(argv) == 0  # the same table played in one go
    assert out.read_text() == resumed_md
    assert main([*argv, "--resume"]) == 2
    assert "nothing to resume" in capsys.readouterr().err


def test_new_runs_merge_into_an_earlier_table_and_duplicates_are_refused(results, tmp_path):
    root, other = results
    seed0, seed1 = transfer.learner_runs([root])
    layouts = ["small", str(other)]
    both = transfer.evaluate_transfer([seed0, seed1], layouts, ["greedy"], episodes=1, steps=20)
    # An earlier table of seed 0 and the planner, read back from its CSV, grows by seed 1.
    first = transfer.evaluate_transfer([seed0], layouts, ["greedy"], episodes=1, steps=20)
    _, path = write_section(transfer.transfer_section(first), tmp_path / "first.md")
    earlier = transfer.read_transfer_csv(path)
    merged = transfer.evaluate_transfer([seed1], layouts, episodes=1, steps=20, merge=earlier)
    assert [(c.source, c.evaluated_on) for c in merged] == [
        (c.source, c.evaluated_on) for c in both
    ]  # learners (the earlier table's first), then the planner
    for a, b in zip(merged, both, strict=True):
        assert a.metrics == pytest.approx(b.metrics, nan_ok=True)
    refused = {
        "already in the table to merge": dict(runs=[seed0]),
        "planner greedy: already in": dict(runs=[seed1], planners=["greedy"]),
        "played with --episodes 1": dict(runs=[seed1], episodes=2),
        "covers the layouts other, small": dict(runs=[seed1], layouts=["small"]),
    }
    for message, asked in refused.items():
        call = {"runs": [seed1], "layouts": layouts, "episodes": 1, "steps": 20, **asked}
        with pytest.raises(AgvmarlError, match=message):
            transfer.evaluate_transfer(**call, merge=earlier)
    # A collected copy of a run (same <layout>/<algo>/seed<k>) is the same run.
    with pytest.raises(AgvmarlError, match="already in the table"):
        transfer.check_merge(earlier, ["elsewhere/runs/small/qmix/seed0"], layouts, (), 1, steps=20)
    with pytest.raises(AgvmarlError, match="twice"):
        transfer.check_merge([*earlier, earlier[0]], [], layouts, (), 1, steps=20)


def test_the_transfer_cli_merges_into_the_table_it_replaces(results, tmp_path, capsys):
    root, other = results
    out = tmp_path / "transfer.md"
    argv = ["transfer", "--layouts", f"small,{other}", "--episodes", "1", "--steps", "10"]
    argv += ["--out", str(out)]
    assert main([*argv, str(root / "runs/small/qmix/seed0"), "--planner", "greedy"]) == 0
    table = out.with_suffix(".csv")
    merge = [*argv, str(root / "runs/small/qmix/seed1"), "--merge", str(table)]
    assert main(merge) == 0
    assert "merging: 4 cells kept" in capsys.readouterr().out
    cells = transfer.read_transfer_csv(table)
    assert [c.source.split("/")[-1] for c in cells] == ["seed0"] * 2 + ["seed1"] * 2 + [
        "greedy (planner)"
    ] * 2
    assert "| qmix | small | 2 |" in out.read_text()
    assert main(merge) == 2  # seed 1 is in the table now
    assert "already in the table to merge" in capsys.readouterr().err
    assert main([*merge[:-1], str(tmp_path / "none.csv")]) == 2
    assert "none.csv" in capsys.readouterr().err


def test_a_runs_policy_plays_with_the_runs_torch_threads(results):
    import torch

    root, _ = results
    source = from_run(root / "runs/small/qmix/seed0")
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        evaluate(source.policy, "small", 1, 0, WarehouseConfig(max_steps=5))
        assert torch.get_num_threads() == 1  # the run's threads (its config's default)
    finally:
        torch.set_num_threads(before)
