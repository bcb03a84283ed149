"""Result tables as data, and their three renderings: Markdown, CSV and HTML.

A table builder (:func:`agvmarl.experiments.plots.final_section`,
:func:`~agvmarl.experiments.learning.learning_section`,
:func:`~agvmarl.experiments.transfer.transfer_section`, …) computes its rows once and
returns a :class:`Section`: what one ``tables/<name>.md`` shows (one or more
:class:`Table`, each with its notes) and, where there is one, the :class:`Table` of its
``<name>.csv``. ``agvmarl plot`` writes those files from it (:func:`write_section`);
``agvmarl report`` renders the same object into its page (:func:`to_html`,
:func:`to_markdown`) without reading any file back.

Cell text comes from run files (layout and algorithm names), so it is untrusted: the HTML
escapes every cell and note, and the Markdown escapes ``|`` inside cells.
"""

from __future__ import annotations

import csv
import html
import io
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Bold:
    """A cell shown in bold (the best mean of a column, an interval that excludes 0)."""

    text: str


Value = str | int | float | Bold
"""A table cell: shown text, or a number (a CSV value; NaN and inf are written empty)."""


@dataclass(frozen=True)
class Table:
    """One table: a header, rows of cells, and what is said around it.

    Attributes:
        columns: the header, one name per column.
        rows: one tuple of ``len(columns)`` cells per line.
        title: a bold line above the table ("" for none), e.g. the metric of the table.
        notes: paragraphs below the table.
        left: how many leading columns are text (left-aligned in Markdown); the rest are
            numbers (right-aligned).
    """

    columns: tuple[str, ...]
    rows: tuple[tuple[Value, ...], ...]
    title: str = ""
    notes: tuple[str, ...] = ()
    left: int = 2

    def __post_init__(self) -> None:
        for row in self.rows:
            if len(row) != len(self.columns):  # a builder's bug: say which row
                raise ValueError(
                    f"row {row!r} has {len(row)} cells, the header {len(self.columns)}"
                )


@dataclass(frozen=True)
class Section:
    """One result table as ``tables/`` holds it and the report shows it.

    Attributes:
        name: the file stem: ``tables/<name>.md`` and ``tables/<name>.csv``.
        heading: the report's section heading.
        tables: what the ``.md`` shows, in order; empty when there is nothing to show (then
            :func:`write_section` removes the files a former call left).
        data: the ``.csv`` (every value, unformatted), or None when the table has none.
    """

    name: str
    heading: str
    tables: tuple[Table, ...]
    data: Table | None = None


def _text(cell: Value) -> str:
    """A cell as plain text: numbers as the CSV writes them, non-finite ones empty."""
    if isinstance(cell, Bold):
        return cell.text
    if isinstance(cell, float) and not math.isfinite(cell):
        return ""
    return str(cell)


def _as_tables(tables: Table | Iterable[Table]) -> list[Table]:
    return [tables] if isinstance(tables, Table) else list(tables)


def to_markdown(tables: Table | Iterable[Table]) -> str:
    """Pipe tables, each with its bold title above and notes below, blank lines between
    blocks, a newline at the end ("" for no tables)."""

    def cell(value: Value) -> str:
        text = _text(value).replace("|", "\\|")  # a "|" in a name would split the cell
        return f"**{text}**" if isinstance(value, Bold) else text

    def line(cells: Iterable[str]) -> str:
        return "| " + " | ".join(cells) + " |"

    blocks: list[str] = []
    for table in _as_tables(tables):
        if table.title:
            blocks.append(f"**{table.title}**")
        aligns = ["---"] * table.left + ["--:"] * (len(table.columns) - table.left)
        lines = [line(table.columns), "|" + "|".join(aligns) + "|"]
        lines += [line(cell(c) for c in row) for row in table.rows]
        blocks.append("\n".join(lines))
        blocks.extend(table.notes)
    return "\n\n".join(blocks) + "\n" if blocks else ""


def to_csv(table: Table) -> str:
    """The header and rows as CSV (``csv`` module dialect, CRLF line ends); a title and
    notes are not data and are left out. Write it with ``newline=""``."""
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(table.columns)
    writer.writerows([_text(c) for c in row] for row in table.rows)
    return out.getvalue()


def to_html(tables: Table | Iterable[Table]) -> str:
    """HTML tables (class ``t``), each with its title and notes as ``note`` paragraphs;
    every text escaped."""

    def esc(text: str) -> str:
        return html.escape(text)

    def cell(tag: str, value: Value) -> str:
        text = esc(_text(value))
        return f"<{tag}>" + (f"<b>{text}</b>" if isinstance(value, Bold) else text) + f"</{tag}>"

    out: list[str] = []
    for table in _as_tables(tables):
        if table.title:
            out.append(f"<p class='note'><b>{esc(table.title)}</b></p>")
        out.append("<table class='t'><thead><tr>")
        out.extend(cell("th", c) for c in table.columns)
        out.append("</tr></thead><tbody>")
        out.extend("<tr>" + "".join(cell("td", c) for c in row) + "</tr>" for row in table.rows)
        out.append("</tbody></table>")
        out.extend(f"<p class='note'>{esc(note)}</p>" for note in table.notes)
    return "".join(out)


def write_section(section: Section, md_path: str | Path) -> list[Path]:
    """Write ``section`` to ``md_path`` and its data beside it (same stem, ``.csv``);
    returns the files written. An empty section removes both instead, so that no table of
    an earlier call outlives what it was about."""
    md_path = Path(md_path)
    csv_path = md_path.with_suffix(".csv")
    if not section.tables:
        for path in (md_path, csv_path):
            path.unlink(missing_ok=True)
        return []
    md_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.write_text(to_markdown(section.tables))
    written = [md_path]
    if section.data is not None:
        csv_path.write_text(to_csv(section.data), newline="")
        written.append(csv_path)
    return written


def write_sections(sections: Sequence[Section], tables_dir: str | Path) -> list[Path]:
    """Every section to ``tables_dir/<name>.md`` (and ``.csv``), in order: the files written."""
    tables_dir = Path(tables_dir)
    tables_dir.mkdir(parents=True, exist_ok=True)
    return [p for s in sections for p in write_section(s, tables_dir / f"{s.name}.md")]
