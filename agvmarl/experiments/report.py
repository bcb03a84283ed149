"""One page per results directory: figures, tables, configs and software versions.

``write_report(RESULTS)`` (re)draws the curves and tables, then writes ``report.html`` (images
embedded, so the file can be mailed or archived alone) and ``report.md`` (images linked
relative to the results directory).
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

from agvmarl.experiments.plots import plot_results
from agvmarl.experiments.runs import Run, find_runs, group_runs
from agvmarl.provenance import software_versions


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


def _md_table_to_html(md: str) -> str:
    """The Markdown pipe tables (one or more, with text lines between them) that our table
    writers produce, as HTML (no Markdown dependency)."""

    def cells(line: str) -> list[str]:
        return [c.strip() for c in line.strip().strip("|").split("|")]

    def fmt(text: str) -> str:
        text = html.escape(text)
        if text.startswith("**") and text.endswith("**"):
            return f"<b>{text[2:-2]}</b>"
        return text

    out: list[str] = []
    block: list[str] = []

    def flush() -> None:
        if len(block) >= 2:  # header and separator, then the rows
            out.append("<table class='t'><thead><tr>")
            out.extend(f"<th>{fmt(c)}</th>" for c in cells(block[0]))
            out.append("</tr></thead><tbody>")
            for line in block[2:]:
                out.append("<tr>" + "".join(f"<td>{fmt(c)}</td>" for c in cells(line)) + "</tr>")
            out.append("</tbody></table>")
        elif block:
            out.append(f"<p>{html.escape(block[0])}</p>")
        block.clear()

    for line in (ln for ln in md.splitlines() if ln.strip()):
        if line.startswith("|"):
            block.append(line)
            continue
        flush()
        out.append(f"<p class='note'>{fmt(line.strip())}</p>")
    flush()
    return "".join(out)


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
    """Write the report of results directory ``root``; returns the HTML and Markdown paths."""
    root = Path(root)
    runs = find_runs(root)
    plot_results(root, smooth=smooth, final_window=final_window, reference=reference)
    out_html = Path(out_html) if out_html else root / "report.html"
    out_md = Path(out_md) if out_md else root / "report.md"
    figures, tables = root / "figures", root / "tables"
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

    glance = tables / "summary.md"
    if glance.is_file():  # written by plot_results beside final.md
        summary_md = glance.read_text()
        h.append("<h2>At a glance</h2>" + _md_table_to_html(summary_md))
        md += ["## At a glance", "", summary_md]
    table_md = (tables / "final.md").read_text()
    h.append(
        "<h2>Final performance</h2>"
        + _md_table_to_html(table_md)
        + f"<p class='note'>Also as <a href='{html.escape(_link(tables / 'final.csv', out_html))}'>"
        "tables/final.csv</a> "
        "(all metrics, with sd and n).</p>"
    )
    md += ["## Final performance", "", table_md, "All metrics: `tables/final.csv`.", ""]

    transfer = tables / "transfer.md"
    if transfer.is_file():  # written by `agvmarl transfer RESULTS --out RESULTS/tables/…`
        transfer_md = transfer.read_text()
        h.append("<h2>Transfer to other layouts</h2>" + _md_table_to_html(transfer_md))
        md += ["## Transfer to other layouts", "", transfer_md]

    compare = tables / "compare.md"
    if compare.is_file():
        compare_md = compare.read_text()
        title = f"Against {reference}"
        h.append(f"<h2>{html.escape(title)}</h2>" + _md_table_to_html(compare_md))
        md += [f"## {title}", "", compare_md]

    learning = tables / "learning.md"
    if learning.is_file():
        learning_md = learning.read_text()
        title = "Learning speed and steadiness"
        h.append(f"<h2>{title}</h2>" + _md_table_to_html(learning_md))
        md += [f"## {title}", "", learning_md]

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

    h.append("<h2>Software</h2><table class='t'>")
    md += ["## Software", "", "| package | version |", "|---|---|"]
    for name, version in versions.items():
        h.append(f"<tr><td>{html.escape(name)}</td><td>{html.escape(version)}</td></tr>")
        md.append(f"| {name} | {version} |")
    h.append("</table>")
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
