"""One page per results directory: figures, tables, configs and software versions.

``write_report(RESULTS)`` (re)draws the curves and writes the tables as ``agvmarl plot`` does,
then writes ``report.html`` (images embedded, so the file can be mailed or archived alone)
and ``report.md`` (images linked relative to the results directory). The page's tables are
rendered from the same :class:`~agvmarl.experiments.tables.Section` objects the table files
are written from; the transfer table, made by ``agvmarl transfer``, is built from the cells of
``tables/transfer.csv``.
"""

from __future__ import annotations

import base64
import html
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from agvmarl.experiments.plots import draw_and_tabulate
from agvmarl.experiments.runs import Run, find_runs, group_runs
from agvmarl.experiments.tables import Section, Table, to_html, to_markdown
from agvmarl.experiments.transfer import read_transfer_csv, transfer_section
from agvmarl.provenance import software_versions

# The order of the tables on the page (by Section.name); any other comes after them.
PAGE_ORDER = ("summary", "final", "transfer", "compare", "learning")


def _config_summary(group: Sequence[Run]) -> tuple[dict[str, Any], dict[str, list[Any]]]:
    """The configuration shared by a group's runs, and the keys whose values differ."""
    first = group[0].config
    keys = sorted({k for r in group for k in r.config})
    shared, varying = {}, {}
    for key in keys:
        values = [r.config.get(key) for r in group]
        if all(v == values[0] for v in values):
            shared[key] = first.get(key)
        else:
            varying[key] = values
    return shared, varying


def _states(runs: Sequence[Run]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in runs:
        out[r.state] = out.get(r.state, 0) + 1
    return out


def _page_order(sections: Sequence[Section]) -> list[Section]:
    """The sections with something to show, in :data:`PAGE_ORDER` (others after them)."""
    rank = {name: i for i, name in enumerate(PAGE_ORDER)}
    shown = [s for s in sections if s.tables]
    return sorted(shown, key=lambda s: rank.get(s.name, len(rank)))


def _display_name(root: Path) -> str:
    """The results folder as the user knows it: relative to the working directory when it
    is inside it (``docs/results``, not just ``results``), else its own name."""
    resolved = root.resolve()
    try:
        relative = resolved.relative_to(Path.cwd().resolve())
    except ValueError:
        return resolved.name
    return relative.as_posix() if relative.parts else resolved.name


def _link(target: Path, page: Path) -> str:
    """``target`` as a relative link from the page ``page`` (which may live outside RESULTS)."""
    return Path(os.path.relpath(target.resolve(), page.resolve().parent)).as_posix()


def _img_tag(path: Path, alt: str) -> str:
    mime = {".png": "image/png", ".gif": "image/gif", ".svg": "image/svg+xml"}[path.suffix]
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f"<img src='data:{mime};base64,{data}' alt='{html.escape(alt)}'>"


_CSS = """
body { font: 15px/1.45 system-ui, sans-serif; max-width: 1180px; margin: 24px auto;
       padding: 0 16px; color: #222; }
h1 { font-size: 24px; } h2 { font-size: 19px; margin-top: 32px; border-bottom: 1px solid #ddd; }
img { max-width: 100%; } .warn { background: #fff3cd; border: 1px solid #e0c36a;
padding: 8px 12px; } table.t { border-collapse: collapse; font-size: 13px; margin: 8px 0; }
table.t th, table.t td { border: 1px solid #ddd; padding: 3px 7px; text-align: right; }
table.t th:nth-child(-n+2), table.t td:nth-child(-n+2) { text-align: left; }
.note { color: #555; font-size: 13px; } pre { background: #f6f6f6; padding: 8px;
overflow-x: auto; font-size: 12px; } details { margin: 6px 0; }
"""


def write_report(
    root: str | Path,
    out_html: str | Path | None = None,
    out_md: str | Path | None = None,
    smooth: int = 1,
    final_window: int = 5,
    reference: str = "qmix-local",
) -> tuple[Path, Path]:
    """Write the report of results directory ``root``; returns the HTML and Markdown paths.

    Draws the curves into ``root/figures`` and writes the tables into ``root/tables`` as
    :func:`~agvmarl.experiments.plots.plot_results` does, then renders the page's tables
    from the sections those files were written from.
    """
    root = Path(root)
    runs = find_runs(root)
    out_html = Path(out_html) if out_html else root / "report.html"
    out_md = Path(out_md) if out_md else root / "report.md"
    figures, tables = root / "figures", root / "tables"
    _, sections = draw_and_tabulate(
        runs, figures, tables, smooth=smooth, final_window=final_window, reference=reference
    )
    transfer_csv = tables / "transfer.csv"
    if transfer_csv.is_file():  # written by `agvmarl transfer RESULTS --out RESULTS/tables/…`
        sections.append(transfer_section(read_transfer_csv(transfer_csv)))
    grouped = group_runs(runs)
    versions = software_versions()
    manifest_path = root / "sweep.yaml"
    manifest = yaml.safe_load(manifest_path.read_text()) if manifest_path.is_file() else None
    synthetic = any(r.synthetic for r in runs)
    states = _states(runs)
    unfinished = sum(n for s, n in states.items() if s != "finished")
    title = f"agvmarl results: {_display_name(root)}"
    h: list[str] = [
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    md: list[str] = [f"# {title}", ""]
    stamp = time.strftime("%Y-%m-%d %H:%M")
    summary = (
        f"{len(runs)} runs on {len(grouped)} layout(s) ("
        + ", ".join(f"{n} {s}" for s, n in sorted(states.items()))
        + f"); made {stamp}."
    )
    h.append(f"<p>{html.escape(summary)}</p>")
    md += [summary, ""]
    warnings = []
    if synthetic:
        warnings.append(
            "These runs are SYNTHETIC (made-up curves from `agvmarl sweep "
            "--synthetic`), for testing the pipeline: they are not results."
        )
    if unfinished:
        warnings.append(f"{unfinished} run(s) did not finish; their curves end early.")
    for w in warnings:
        h.append(f"<p class='warn'>{html.escape(w)}</p>")
        md += [f"> **Warning:** {w}", ""]

    h.append(
        "<h2>Learning curves</h2><p class='note'>Mean over seeds with a 95 % Student-t "
        "confidence band at each training step (runs aligned on training_step); dashed: "
        "planners, dotted: throughput bound, where available.</p>"
    )
    md += [
        "## Learning curves",
        "",
        "Mean over seeds with a 95 % Student-t confidence band at each training step; "
        "dashed: planners, dotted: throughput bound, where available.",
        "",
    ]
    for layout in grouped:
        png = figures / f"curves_{layout}.png"
        if png.is_file():
            h.append(f"<h3>{html.escape(layout)}</h3>" + _img_tag(png, f"curves {layout}"))
            rel = Path(_link(png, out_md))
            md += [
                f"### {layout}",
                "",
                f"![curves {layout}]({rel.as_posix()}) "
                f"([SVG]({rel.with_suffix('.svg').as_posix()}))",
                "",
            ]

    for section in _page_order(sections):
        h.append(f"<h2>{html.escape(section.heading)}</h2>" + to_html(section.tables))
        md += [f"## {section.heading}", "", to_markdown(section.tables)]
        if section.name == "final":
            link = html.escape(_link(tables / "final.csv", out_html))
            h[-1] += (
                f"<p class='note'>Also as <a href='{link}'>tables/final.csv</a> "
                "(all metrics, with sd and n).</p>"
            )
            md += ["All metrics: `tables/final.csv`.", ""]

    heatmaps = sorted(figures.glob("heatmap*.png"))
    if heatmaps:
        h.append(
            "<h2>Heat maps</h2><p class='note'>Cumulative visits over five 500-step "
            "greedy episodes, one colour scale per figure.</p>"
        )
        md += ["## Heat maps", ""]
        for p in heatmaps:
            h.append(_img_tag(p, p.stem))
            md += [f"![{p.stem}]({_link(p, out_md)})", ""]
    replays = sorted((root / "replays").glob("*.html")) + sorted((root / "replays").glob("*.gif"))
    if replays:
        h.append("<h2>Replays</h2><ul>")
        md += ["## Replays", ""]
        for p in replays:
            name = p.relative_to(root).as_posix()
            href = html.escape(_link(p, out_html))
            h.append(f"<li><a href='{href}'>{html.escape(name)}</a></li>")
            md.append(f"- [{name}]({_link(p, out_md)})")
        h.append("</ul>")
        md.append("")

    h.append("<h2>Configurations</h2>")
    md += ["## Configurations", ""]
    if manifest:
        text = yaml.safe_dump(manifest, sort_keys=False)
        h.append(
            f"<details open><summary>sweep.yaml</summary><pre>{html.escape(text)}</pre></details>"
        )
        md += ["`sweep.yaml`:", "", "```yaml", text.rstrip(), "```", ""]
    for layout, by_algo in grouped.items():
        for algo, group in by_algo.items():
            shared, varying = _config_summary(group)
            text = yaml.safe_dump(shared, sort_keys=False)
            if varying:
                text += "# differs between runs:\n" + yaml.safe_dump(
                    {k: v for k, v in varying.items()}, sort_keys=False, default_flow_style=None
                )
            label = f"{layout} / {algo} ({len(group)} runs)"
            h.append(
                f"<details><summary>{html.escape(label)}</summary>"
                f"<pre>{html.escape(text)}</pre></details>"
            )
            md += [
                f"<details><summary>{label}</summary>",
                "",
                "```yaml",
                text.rstrip(),
                "```",
                "</details>",
                "",
            ]

    software = Table(("package", "version"), tuple(versions.items()))
    h.append("<h2>Software</h2>" + to_html(software))
    md += ["## Software", "", to_markdown(software).rstrip("\n")]
    recorded = {
        str(r.path.relative_to(root)): r.config["versions"]
        for r in runs
        if isinstance(r.config.get("versions"), dict)
    }
    if recorded:
        first = next(iter(recorded.values()))
        same = all(v == first for v in recorded.values())
        text = yaml.safe_dump(first if same else recorded, sort_keys=False)
        h.append(
            "<p>Versions recorded by the runs themselves"
            + (" (the same in all runs)" if same else "")
            + f":</p><pre>"
            f"{html.escape(text)}</pre>"
        )
        md += ["", "Versions recorded by the runs:", "", "```yaml", text.rstrip(), "```"]
    h.append("</body></html>")
    md.append("")
    out_html.parent.mkdir(parents=True, exist_ok=True)
    out_html.write_text("\n".join(h), encoding="utf-8")
    out_md.write_text("\n".join(md), encoding="utf-8")
    return out_html, out_md
