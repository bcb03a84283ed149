import shutil

from agvmarl.cli import main
from agvmarl.experiments.report import software_versions, write_report

from .conftest import interrupt_transfer_at


def test_report_has_figures_tables_configs_and_versions(results_dir, tmp_path):
    root = tmp_path / "res"
    shutil.copytree(results_dir, root)
    html_path, md_path = write_report(root)
    page = html_path.read_text()
    assert "SYNTHETIC" in page  # made-up runs are never mistaken for results
    assert page.count("data:image/png;base64,") == 2  # one curve figure per layout
    assert "<table class='t'>" in page and "qmix-local" in page and "±" in page
    assert "large / planner:pibt (3 runs)" in page
    assert "numpy" in page and "python" in page
    md = md_path.read_text()
    assert "![curves small](figures/curves_small.png)" in md
    assert "| small | qmix-local | 3 | 500 |" in md
    assert (root / "figures" / "curves_large.svg").is_file()
    assert "<h2>Against qmix-local</h2>" in page and "iql − qmix-local" in page
    assert "## Against qmix-local" in md
    assert "<h2>Learning speed and steadiness</h2>" in page and "## Learning speed" in md
    assert "<h2>At a glance</h2>" in page and "## At a glance" in md
    assert "| planner:pibt | 3 |" in md  # one line per algorithm, the layouts side by side
    versions = software_versions()
    assert versions["python"].count(".") == 2 and "agvmarl" in versions


def test_reproduce_quick_end_to_end(tmp_path, capsys):
    out = tmp_path / "quick"
    assert main(["reproduce", "--quick", "--synthetic", "--out", str(out)]) == 0
    for name in (
        "figures/curves_small.png",
        "figures/curves_small.svg",
        "figures/heatmap_small.png",
        "tables/final.md",
        "tables/final.csv",
        "replays/small_qmix-local_seed0.gif",
        "replays/small_qmix-local_seed0.html",
        "report.html",
        "report.md",
        "sweep.yaml",
    ):
        assert (out / name).is_file(), name
    assert "replays/small_qmix-local_seed0.html" in (out / "report.html").read_text()
    assert len(list((out / "runs" / "small").glob("*/seed1"))) == 7  # 4 learners, 3 planners


def test_report_against_another_reference_and_an_absent_one(results_dir, tmp_path, capsys):
    root = tmp_path / "res"
    shutil.copytree(results_dir, root)
    assert main(["report", str(root), "--reference", "iql"]) == 0
    assert "qmix-local − iql" in (root / "report.md").read_text()
    assert main(["plot", str(root), "--reference", "qmix", "--format", "png"]) == 2
    err = capsys.readouterr().err
    assert "--reference 'qmix': no runs of it" in err and "iql, planner:pibt" in err


def test_report_links_work_from_a_page_outside_results(results_dir, tmp_path):
    root = tmp_path / "res"
    shutil.copytree(results_dir, root)
    (root / "replays").mkdir()
    (root / "replays" / "r.html").write_text("<html></html>")
    html_path, md_path = write_report(root, tmp_path / "pages" / "r.html", tmp_path / "r.md")
    md = md_path.read_text()
    assert "![curves small](res/figures/curves_small.png)" in md
    assert "- [replays/r.html](res/replays/r.html)" in md
    page = html_path.read_text()
    assert "href='../res/replays/r.html'" in page and "href='../res/tables/final.csv'" in page
    for link in ("res/figures/curves_small.png", "res/replays/r.html"):
        assert (md_path.parent / link).is_file()


def test_bad_report_and_output_arguments_are_refused_before_work(tmp_path, capsys):
    for argv, message in [
        (["report", str(tmp_path), "--final-window", "0"], "--final-window must be >= 1"),
        (["report", str(tmp_path), "--out", "r.pdf"], "must end in .html or .htm"),
        (["heatmap", "--random", "--out", "h.txt"], "must end in .png or .svg or .pdf"),
        (["watch", "--random", "--gif", "w.png"], "--gif w.png: the file must end in .gif"),
    ]:
        assert main(argv) == 2
        assert message in capsys.readouterr().err


def test_two_grids_in_one_folder_are_refused(results_dir, tmp_path, capsys):
    shutil.copytree(results_dir, tmp_path / "a")
    shutil.copytree(results_dir, tmp_path / "b")
    assert main(["plot", str(tmp_path), "--format", "png"]) == 2
    err = capsys.readouterr().err
    assert "two runs of small/qmix-local seed 0" in err and "one grid" in err


def test_report_shows_a_transfer_table_when_there_is_one(results_dir, tmp_path):
    from agvmarl.experiments.tables import write_section
    from agvmarl.experiments.transfer import Cell, transfer_section

    root = tmp_path / "res"
    shutil.copytree(results_dir, root)
    cells = [
        Cell("iql", "small", target, f"run{seed}", 2, {"deliveries": d, "avg_path_length": 9.0})
        for seed, (target, d) in enumerate([("small", 10.0), ("large", 7.0), ("small", 12.0)])
    ]
    write_section(transfer_section(cells), root / "tables" / "transfer.md")  # and its CSV
    html_path, md_path = write_report(root)
    page = html_path.read_text()
    assert "<h2>Transfer to other layouts</h2>" in page
    # Two tables (one per metric), each with its own header row.
    section = page.split("<h2>Transfer to other layouts</h2>")[1].split("<h2>")[0]
    assert section.count("<table class='t'>") == 2 and section.count("<th>large</th>") == 2
    assert "<td><b>11.00 ± 12.71</b></td>" in section  # in-domain: 2 runs, t_{0.975,1}
    assert "## Transfer to other layouts" in md_path.read_text()


def test_reproduce_on_two_layouts_adds_the_transfer_table(tmp_path, monkeypatch, capsys):
    from agvmarl.experiments import cli as experiments_cli

    # The paper's grid shrunk to one seed of two learners and a planner, synthetic runs.
    grid = (["qmix-local", "iql", "planner:greedy"], ["small", "large"], [0], "paper")
    monkeypatch.setattr(experiments_cli, "paper_grid", lambda *a, **k: grid)
    out = tmp_path / "paper"
    assert main(["reproduce", "--synthetic", "--out", str(out), "--set", "env.max_steps=30"]) == 0
    table = (out / "tables" / "transfer.md").read_text()
    assert "| algorithm | trained on | runs | small | large |" in table
    for row in ("| qmix-local | small | 1 |", "| iql | large | 1 |", "| planner:greedy | – |"):
        assert row in table
    with (out / "tables" / "transfer.csv").open() as fh:
        assert sum(1 for _ in fh) == 1 + 4 * 2 + 2  # header, 4 runs x 2 layouts, planner x 2
    assert "Transfer to other layouts" in (out / "report.html").read_text()


def test_the_report_title_names_the_folder_as_given(results_dir, tmp_path, monkeypatch):
    root = tmp_path / "docs" / "results"
    shutil.copytree(results_dir, root)
    monkeypatch.chdir(tmp_path)
    _, md_path = write_report(root)
    assert md_path.read_text().startswith("# agvmarl results: docs/results\n")
    monkeypatch.chdir(root)  # the folder itself, or one outside the working directory: its name
    _, md_path = write_report(root)
    assert md_path.read_text().startswith("# agvmarl results: results\n")


def test_reproduce_interrupted_in_its_transfer_table_resumes_it(tmp_path, monkeypatch, capsys):
    from agvmarl.experiments import cli as experiments_cli
    from agvmarl.experiments import transfer

    grid = (["qmix-local", "iql", "planner:greedy"], ["small", "large"], [0], "paper")
    monkeypatch.setattr(experiments_cli, "paper_grid", lambda *a, **k: grid)
    real = transfer.evaluate
    interrupt_transfer_at(monkeypatch, 3)
    out = tmp_path / "paper"
    argv = ["reproduce", "--synthetic", "--out", str(out), "--set", "env.max_steps=30"]
    assert main(argv) == 130
    err = capsys.readouterr().err
    assert "2 cells kept in" in err and "reproduce again plays the rest" in err
    monkeypatch.setattr(transfer, "evaluate", real)
    assert main(argv) == 0
    assert "resuming: 2 cells kept" in capsys.readouterr().out
    with (out / "tables" / "transfer.csv").open() as fh:
        assert sum(1 for _ in fh) == 1 + 4 * 2 + 2
    assert not (out / "tables" / "transfer.partial.csv").exists()
