"""Result tables: the builders' rows on hand-made runs, the Markdown, CSV and HTML renderers,
and the report rendering the rows it built (never a table file read back)."""

import csv
import io
import math
import shutil
from pathlib import Path

import pytest

from agvmarl.experiments import plots
from agvmarl.experiments.learning import learning_section, learning_table
from agvmarl.experiments.report import write_report
from agvmarl.experiments.runs import find_runs
from agvmarl.experiments.tables import (
    Bold,
    Section,
    Table,
    to_csv,
    to_html,
    to_markdown,
    write_section,
    write_sections,
)
from agvmarl.experiments.transfer import CSV_KEYS, Cell, transfer_section

from .conftest import write_run

EVIL = "<script>alert('x')</script>"
# A run's algorithm name is one path component (runs.check_path_name refuses a "/"), so the
# names from run files that try to open a script carry no closing tag.
EVIL_NAME = "<script>alert('x')<script>"


def test_markdown_pipe_tables_with_titles_notes_and_escaped_pipes():
    table = Table(
        ("name", "kind", "value"),
        (("a|b", "x", Bold("1.5")), ("c", "y", math.nan), ("d", "z", 3)),
        title="T",
        notes=("first note", "second note"),
    )
    assert to_markdown(table) == (
        "**T**\n\n"
        "| name | kind | value |\n"
        "|---|---|--:|\n"
        "| a\\|b | x | **1.5** |\n"
        "| c | y |  |\n"
        "| d | z | 3 |\n\n"
        "first note\n\n"
        "second note\n"
    )
    other = Table(("k", "n"), (("v", "1"),), left=1)
    assert to_markdown([table, other]) == to_markdown(table) + "\n| k | n |\n|---|--:|\n| v | 1 |\n"
    assert to_markdown([]) == ""


def test_csv_has_the_header_and_rows_only_non_finite_numbers_empty():
    table = Table(
        ("a", "b", "c"),
        (("x,y", 1, 0.1), (Bold("z"), math.nan, -math.inf)),
        title="not data",
        notes=("not data either",),
    )
    text = to_csv(table)
    assert text == 'a,b,c\r\n"x,y",1,0.1\r\nz,,\r\n'
    assert list(csv.reader(io.StringIO(text))) == [
        ["a", "b", "c"],
        ["x,y", "1", "0.1"],
        ["z", "", ""],
    ]


def test_html_escapes_every_text_of_a_table():
    table = Table((EVIL, "v"), ((EVIL, Bold(EVIL)), ("1 < 2", 2.5)), title=EVIL, notes=(EVIL,))
    page = to_html(table)
    assert "<script>" not in page
    escaped = "&lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt;"
    assert page.count(escaped) == 5  # header, cell, bold cell, title, note
    assert page.startswith(f"<p class='note'><b>{escaped}</b></p><table class='t'><thead><tr>")
    assert f"<td><b>{escaped}</b></td>" in page and "<td>1 &lt; 2</td><td>2.5</td>" in page
    assert page.endswith(f"</tbody></table><p class='note'>{escaped}</p>")


def test_a_row_of_the_wrong_length_is_refused():
    with pytest.raises(ValueError, match="2 cells, the header 3"):
        Table(("a", "b", "c"), (("x", "y"),))


def _runs(root: Path, algo: str, finals: list[float], folder: str = "") -> None:
    """One run per final value: deliveries 0 at step 0, then the value at steps 1-5; path 9."""
    for seed, value in enumerate(finals):
        rows = [{"training_step": 0, "deliveries": 0.0, "avg_path_length": 20.0}] + [
            {"training_step": s, "deliveries": value, "avg_path_length": 9.0} for s in range(1, 6)
        ]
        config = {"algo": algo, "layout": "small", "seed": seed}
        write_run(root / f"runs/small/{folder or algo}/seed{seed}", config, rows)


def test_final_rows_by_hand(tmp_path):
    _runs(tmp_path, "iql", [10.0, 12.0, 14.0])  # mean 12, sd 2, t_{0.975,2} 4.302653: ± 4.97
    write_run(
        tmp_path / "runs/small/planner-whca/seed0",
        {"planner": "whca", "layout": "small", "seed": 0},
        [{"training_step": 0, "deliveries": 30.0, "avg_path_length": 7.5}],
    )
    rows = plots.final_table(find_runs(tmp_path))
    section = plots.final_section(rows, ("deliveries", "avg_path_length"), window=5, note="N.")
    (table,) = section.tables
    assert table.columns[:5] == (
        "layout",
        "algorithm",
        "runs",
        "final step",
        "shelves arrived at PSEs (mean ± 95 % CI)",
    )
    # The planner has the best mean of both metrics (more shelves, shorter paths): bold.
    assert table.rows == (
        ("small", "iql", "3", "5", "12.00 ± 4.97", "12.00", "9.00 ± 0.00", "9.00"),
        ("small", "planner:whca", "1", "–", Bold("30.00"), "30.00", Bold("7.50"), "7.50"),
    )
    assert table.notes[0].startswith("Final performance of a run: mean of its last 5 ")
    assert table.notes[0].endswith(" N.")
    assert section.data is not None
    data = dict(zip(section.data.columns, section.data.rows[0], strict=True))
    assert (data["layout"], data["algo"], data["n_runs"], data["final_step"]) == (
        "small",
        "iql",
        3,
        5.0,
    )
    assert data["deliveries_mean"] == 12.0 and data["deliveries_n"] == 3
    assert data["deliveries_sd"] == pytest.approx(2.0)
    assert data["deliveries_ci95"] == pytest.approx(4.302653 * 2 / math.sqrt(3), rel=1e-6)
    planner = dict(zip(section.data.columns, section.data.rows[1], strict=True))
    assert math.isnan(planner["final_step"])  # written empty: planners are not trained


def test_comparison_rows_by_hand(tmp_path):
    _runs(tmp_path, "iql", [10.0, 12.0, 14.0])
    _runs(tmp_path, "qmix-local", [20.0, 22.0, 24.0])
    runs = find_runs(tmp_path)
    rows = plots.comparison_table(runs, "iql", ("deliveries",))
    section = plots.compare_section(rows, "iql", ("deliveries",))
    assert section.heading == "Against iql"
    (table,) = section.tables
    # Welch: diff 10, se sqrt(4/3 + 4/3), df 4, t_{0.975,4} 2.776445: ± 4.53; p 0.0036.
    assert table.rows == (
        ("small", "qmix-local − iql", "3 vs 3", Bold("+10.00 [+5.47, +14.53]"), "0.004"),
    )
    assert section.data is not None
    ((*head, diff, half, df, t, p),) = section.data.rows
    assert head == ["small", "qmix-local", "iql", 3, 3]
    assert (diff, df) == (10.0, 4.0) and half == pytest.approx(2.776445 * math.sqrt(8 / 3))
    assert t == pytest.approx(10 / math.sqrt(8 / 3)) and p == pytest.approx(0.0036, abs=1e-4)
    # No runs of the reference: nothing to show, and no files.
    assert plots.compare_section(plots.comparison_table(runs, "vdn"), "vdn").tables == ()


def test_learning_rows_one_csv_line_per_run(tmp_path):
    rising = [0, 2, 4, 6, 8, 10, 12, 8, 12, 8]  # final 10, 90 % at step 80, late sd 2
    for seed in (0, 1):
        rows = [{"training_step": 10 * i, "deliveries": d} for i, d in enumerate(rising)]
        write_run(tmp_path / f"s{seed}", {"algo": "iql", "layout": "small", "seed": seed}, rows)
    section = learning_section(learning_table(find_runs(tmp_path)))
    (table,) = section.tables  # no pairs given: no second table
    assert table.rows == (
        ("small", "iql", "0, 1", "80 ± 0", "80, 80", "2.00 ± 0.00", "2.00, 2.00", "10.0, 10.0"),
    )
    assert to_markdown(table).splitlines()[1] == "|---|---|---|--:|--:|--:|--:|--:|"
    assert section.data is not None
    assert [row[:3] for row in section.data.rows] == [("small", "iql", 0), ("small", "iql", 1)]
    line = dict(zip(section.data.columns, section.data.rows[0], strict=True))
    assert line["steps_to_fraction"] == 80.0 and line["late_evals"] == 5
    assert line["late_sd"] == pytest.approx(2.0)
    assert learning_section([]).tables == ()  # planners only


def test_transfer_rows_from_hand_made_cells():
    cells = [
        Cell("iql", "small", "small", "r0", 2, {"deliveries": 10.0, "avg_path_length": 9.0}),
        Cell("iql", "small", "large", "r0", 2, {"deliveries": 7.0}),
        Cell("iql", "small", "small", "r1", 2, {"deliveries": 12.0, "avg_path_length": 11.0}),
        Cell("iql", "small", "large", "r1", 2, {"deliveries": 9.0}),
        Cell("planner:greedy", "", "small", "greedy (planner)", 2, {"deliveries": 5.0}),
    ]
    section = transfer_section(cells)
    shelves, path = section.tables
    assert (shelves.title, path.title) == ("shelves arrived at PSEs", "average path length (steps)")
    assert shelves.columns == ("algorithm", "trained on", "runs", "small", "large")
    # Two runs: t_{0.975,1} 12.706 * sd 1.414 / sqrt 2 = 12.71; in-domain in bold.
    assert shelves.rows == (
        ("iql", "small", "2", Bold("11.00 ± 12.71"), "8.00 ± 12.71"),
        ("planner:greedy", "–", "1", "5.00", "–"),
    )
    assert path.rows[0] == ("iql", "small", "2", Bold("10.00 ± 12.71"), "–")
    assert shelves.notes == () and path.notes[0].startswith("Each run plays the same 2 seeded")
    assert section.data is not None
    assert section.data.columns == (*CSV_KEYS, "deliveries", "avg_path_length")
    assert section.data.rows[1] == ("iql", "small", "large", "r0", 2, 999000000, "", 7.0, "")


def test_an_empty_section_removes_the_files_of_an_earlier_call(tmp_path):
    table = Table(("a", "b"), (("x", 1.5),))
    full = Section("t", "T", (table,), table)
    assert write_sections([full], tmp_path) == [tmp_path / "t.md", tmp_path / "t.csv"]
    assert (tmp_path / "t.csv").read_bytes() == b"a,b\r\nx,1.5\r\n"
    assert write_section(Section("t", "T", ()), tmp_path / "t.md") == []
    assert not (tmp_path / "t.md").exists() and not (tmp_path / "t.csv").exists()


def test_the_report_reads_no_table_file_back(results_dir, tmp_path, monkeypatch):
    root = tmp_path / "res"
    shutil.copytree(results_dir, root)
    tables = (root / "tables").resolve()
    real_open = Path.open

    def guarded_open(self, mode="r", *args, **kwargs):
        if "r" in mode and tables in self.resolve().parents:
            raise AssertionError(f"the report read {self} back")
        return real_open(self, mode, *args, **kwargs)

    monkeypatch.setattr(Path, "open", guarded_open)
    for name in ("read_text", "read_bytes"):
        real = getattr(Path, name)
        monkeypatch.setattr(Path, name, _guard(real, tables))
    html_path, md_path = write_report(root)
    monkeypatch.undo()
    page, md = html_path.read_text(), md_path.read_text()
    for name in ("summary", "final", "compare", "learning"):  # the files hold what the page shows
        assert (root / "tables" / f"{name}.md").read_text() in md
    assert "<h2>At a glance</h2><table class='t'>" in page and "<h2>Final performance</h2>" in page


def _guard(real, tables: Path):
    """``real`` (a Path reading method), raising for a file under ``tables``."""

    def guarded(self, *args, **kwargs):
        if tables in self.resolve().parents:
            raise AssertionError(f"the report read {self} back")
        return real(self, *args, **kwargs)

    return guarded


def test_the_report_takes_the_transfer_table_from_its_cells(results_dir, tmp_path):
    root = tmp_path / "res"
    shutil.copytree(results_dir, root)
    cells = [Cell("iql", "small", "large", "r0", 2, {"deliveries": 7.0})]
    write_section(transfer_section(cells), root / "tables" / "transfer.md")
    (root / "tables" / "transfer.md").write_text("| stale | table |\n|---|---|\n")
    html_path, md_path = write_report(root)
    page = html_path.read_text()
    assert "stale" not in page and "stale" not in md_path.read_text()
    section = page.split("<h2>Transfer to other layouts</h2>")[1].split("<h2>")[0]
    assert "<tr><td>iql</td><td>small</td><td>1</td><td>7.00</td></tr>" in section


def test_names_from_run_files_are_escaped_in_the_page(tmp_path):
    _runs(tmp_path, "iql", [10.0, 12.0])
    _runs(tmp_path, EVIL_NAME, [10.0, 12.0], folder="evil")
    html_path, md_path = write_report(tmp_path, reference="iql")
    page = html_path.read_text()
    assert "<script>" not in page
    assert "&lt;script&gt;alert(&#x27;x&#x27;)&lt;script&gt; − iql" in page  # compare table
    assert f"| small | {EVIL_NAME} | 2 |" in md_path.read_text()  # final table, as Markdown
