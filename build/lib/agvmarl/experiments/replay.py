"""Replays of one episode: an animated GIF (Pillow) and a self-contained HTML player.

The HTML page embeds the episode as JSON and draws it with vanilla JavaScript on a canvas:
no network access, no libraries. It has play/pause, single steps, a speed choice and a time
slider; AGVs are coloured by task state, each AGV's target is marked, and the episode's
metrics so far are shown for the current frame.
"""

from __future__ import annotations

import html
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agvmarl.experiments.sources import Source
from agvmarl.rundir import HELD_OUT_SEED
from agvmarl.sim.core import SCALAR_METRICS, STATUS_NAMES
from agvmarl.sim.episodes import evaluate
from agvmarl.sim.layout import CODE_TO_CHAR, DIRECTIONS, Layout

STATUS_COLOURS = {
    "WAITING": "#9e9e9e",
    "TO_SHELF": "#0072B2",
    "TO_PSE": "#D55E00",
    "PICKING": "#CC79A7",
    "TO_STORAGE": "#009E73",
}
CELL_COLOURS = {
    ".": "#f7f7f7",
    "#": "#5a5a5a",
    "s": "#e9e2d3",
    "o": "#e9e2d3",
    "C": "#fff1cc",
    "E": "#c7e9c0",
    "P": "#2ca25f",
}
SHELF_COLOUR = "#a6761d"


@dataclass
class Replay:
    """One recorded episode: per-step snapshots (``WarehouseBatch.snapshot``) and its layout."""

    label: str
    layout: Layout
    frames: list[dict[str, Any]]
    seed: int
    max_steps: int


def record(source: Source, seed: int = HELD_OUT_SEED, steps: int | None = 500) -> Replay:
    """Play one greedy episode of ``source`` with ``seed`` and keep every step's snapshot."""
    config = source.with_steps(steps)
    results = evaluate(source.policy, source.layout, 1, seed, config, record=True)
    return Replay(source.label, source.layout, results.frames, seed, config.max_steps)


def _finite(value: Any) -> Any:
    """JSON has no NaN: undefined metrics (no leg finished yet) become null."""
    return value if isinstance(value, int | str) or math.isfinite(value) else None


def compact(replay: Replay) -> dict[str, Any]:
    """The replay as small JSON-ready data (agents as arrays, shelves as flat cells)."""
    cols = replay.layout.cols
    status_index = {name: i for i, name in enumerate(STATUS_NAMES)}
    frames = []
    for f in replay.frames:
        agents = []
        for a in f["agents"]:
            target = a["target"] or [-1, -1]
            agents.append(
                [
                    a["pos"][0],
                    a["pos"][1],
                    a["heading"],
                    status_index[a["status"]],
                    int(a["loaded"]),
                    target[0],
                    target[1],
                ]
            )
        frames.append(
            {
                "t": f["t"],
                "a": agents,
                "s": sorted(r * cols + c for r, c in f["shelves"]),
                "m": {k: _finite(v) for k, v in f["metrics"].items()},
            }
        )
    grid = ["".join(CODE_TO_CHAR[int(c)] for c in row) for row in replay.layout.codes]
    return {
        "label": replay.label,
        "layout_name": replay.layout.name,
        "grid": grid,
        "seed": replay.seed,
        "max_steps": replay.max_steps,
        "status_names": list(STATUS_NAMES),
        "status_colours": [STATUS_COLOURS[s] for s in STATUS_NAMES],
        "cell_colours": CELL_COLOURS,
        "shelf_colour": SHELF_COLOUR,
        "metric_order": list(SCALAR_METRICS),
        "frames": frames,
    }


# ---------------------------------------------------------------------------------- GIF
def _rgb(hex_colour: str) -> tuple[int, int, int]:
    h = hex_colour.lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)


def write_gif(
    replay: Replay, path: str | Path, fps: float = 10.0, cell: int = 24, every: int = 1
) -> Path:
    """Animated GIF of the replay, every ``every``-th frame at ``fps`` frames per second."""
    from PIL import Image, ImageDraw, ImageFont

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lay = replay.layout
    width, grid_h = lay.cols * cell, lay.rows * cell
    panel_h = 40
    try:
        font = ImageFont.load_default(size=max(10, cell // 2))
    except TypeError:  # Pillow < 10.1 has no sized default font
        font = ImageFont.load_default()
    background = Image.new("RGB", (width, grid_h + panel_h), "white")
    draw = ImageDraw.Draw(background)
    for r in range(lay.rows):
        for c in range(lay.cols):
            ch = CODE_TO_CHAR[int(lay.codes[r, c])]
            draw.rectangle(
                [c * cell, r * cell, (c + 1) * cell - 1, (r + 1) * cell - 1],
                fill=_rgb(CELL_COLOURS[ch]),
                outline=(221, 221, 221),
            )
    # Status legend in the panel, drawn once.
    x = 4
    for name in STATUS_NAMES:
        draw.ellipse([x, grid_h + 24, x + 10, grid_h + 34], fill=_rgb(STATUS_COLOURS[name]))
        nice = name.lower().replace("_", " ").replace("pse", "PSE")
        draw.text((x + 13, grid_h + 22), nice, fill=(40, 40, 40), font=font)
        x += 14 + int(draw.textlength(name, font=font)) + 6
    palette = _palette()
    frames = replay.frames[:: max(1, every)]
    if frames[-1] is not replay.frames[-1]:
        frames.append(replay.frames[-1])
    images = []
    for f in frames:
        im = background.copy()
        d = ImageDraw.Draw(im)
        inset = max(2, cell // 6)
        for r, c in f["shelves"]:
            d.rectangle(
                [
                    c * cell + inset,
                    r * cell + inset,
                    (c + 1) * cell - 1 - inset,
                    (r + 1) * cell - 1 - inset,
                ],
                fill=_rgb(SHELF_COLOUR),
            )
        for a in f["agents"]:
            colour = _rgb(STATUS_COLOURS[a["status"]])
            if a["target"] is not None:
                tr, tc = a["target"]
                cx, cy = tc * cell + cell / 2, tr * cell + cell / 2
                s = cell * 0.32
                d.polygon(
                    [(cx, cy - s), (cx + s, cy), (cx, cy + s), (cx - s, cy)],
                    outline=colour,
                    width=2,
                )
        for a in f["agents"]:
            r, c = a["pos"]
            colour = _rgb(STATUS_COLOURS[a["status"]])
            cx, cy = c * cell + cell / 2, r * cell + cell / 2
            if a["loaded"]:
                d.rectangle(
                    [c * cell + 1, r * cell + 1, (c + 1) * cell - 2, (r + 1) * cell - 2],
                    fill=_rgb(SHELF_COLOUR),
                )
            rad = cell * 0.36
            d.ellipse([cx - rad, cy - rad, cx + rad, cy + rad], fill=colour, outline=(0, 0, 0))
            dr, dc = DIRECTIONS[a["heading"]]
            d.line([cx, cy, cx + dc * rad, cy + dr * rad], fill=(255, 255, 255), width=2)
        m = f["metrics"]
        path_len = m.get("avg_path_length", math.nan)
        text = (
            f"t={f['t']}/{replay.max_steps}  deliveries {m.get('deliveries', 0):.0f}  "
            f"reward {m.get('episode_reward', 0):.1f}  avg path "
            + ("–" if not math.isfinite(path_len) else f"{path_len:.1f}")
        )
        d.text((4, grid_h + 4), text, fill=(0, 0, 0), font=font)
        # A fixed palette (every colour drawn plus a grey ramp for anti-aliased text) is
        # much faster than adaptive quantisation and keeps colours stable across frames.
        images.append(im.quantize(palette=palette, dither=Image.Dither.NONE))
    images[0].save(
        path,
        save_all=True,
        append_images=images[1:],
        loop=0,
        duration=max(20, int(round(1000 / fps))),
        disposal=1,
    )
    return path


def _palette() -> Any:
    from PIL import Image

    colours = [(255, 255, 255), (0, 0, 0), (221, 221, 221), (40, 40, 40), _rgb(SHELF_COLOUR)]
    colours += [_rgb(c) for c in CELL_COLOURS.values()]
    colours += [_rgb(c) for c in STATUS_COLOURS.values()]
    colours += [(g, g, g) for g in range(0, 256, 8)]
    flat = [v for rgb in colours[:256] for v in rgb]
    pal = Image.new("P", (1, 1))
    pal.putpalette(flat + flat[-3:] * (256 - len(flat) // 3))
    return pal


# ---------------------------------------------------------------------------------- HTML
_HTML = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>agvmarl replay: __TITLE__</title>
<style>
  body { font: 14px/1.4 system-ui, sans-serif; margin: 16px; color: #222; }
  h1 { font-size: 18px; margin: 0 0 4px; }
  .sub { color: #666; margin-bottom: 10px; }
  .wrap { display: flex; gap: 20px; align-items: flex-start; flex-wrap: wrap; }
  .side { flex: 0 1 300px; min-width: 240px; }
  canvas { border: 1px solid #ccc; image-rendering: pixelated; }
  .controls { display: flex; gap: 6px; align-items: center; margin: 8px 0; flex-wrap: wrap; }
  button { font: inherit; padding: 3px 10px; min-width: 38px; }
  #slider { width: 320px; }
  table { border-collapse: collapse; }
  td { padding: 2px 8px; border-bottom: 1px solid #eee; }
  td.v { text-align: right; font-variant-numeric: tabular-nums; }
  .legend span { display: inline-block; margin-right: 10px; }
  .dot { display: inline-block; width: 11px; height: 11px; border-radius: 50%;
         vertical-align: -1px; margin-right: 4px; border: 1px solid #000; }
  #frame { font-variant-numeric: tabular-nums; min-width: 90px; display: inline-block; }
</style>
</head>
<body>
<h1 id="title"></h1>
<div class="sub" id="subtitle"></div>
<div class="controls">
  <button id="first" title="first frame (Home)">|&#x25C0;</button>
  <button id="prev" title="step back (&larr;)">&#x25C0;&#x25C0;</button>
  <button id="play" title="play / pause (space)">Play</button>
  <button id="next" title="step forward (&rarr;)">&#x25B6;&#x25B6;</button>
  <label>speed <select id="speed">
    <option value="0.25">0.25&times;</option><option value="0.5">0.5&times;</option>
    <option value="1" selected>1&times;</option><option value="2">2&times;</option>
    <option value="4">4&times;</option><option value="8">8&times;</option>
    <option value="16">16&times;</option></select></label>
  <input type="range" id="slider" min="0" value="0" step="1" aria-label="time">
  <span id="frame"></span>
  <label><input type="checkbox" id="lines" checked> target lines</label>
</div>
<div class="wrap">
  <canvas id="view"></canvas>
  <div class="side">
    <table id="metrics"></table>
    <p class="legend" id="legend"></p>
    <table id="counts"></table>
  </div>
</div>
<script type="application/json" id="replay-data">__DATA__</script>
<script>
"use strict";
(function () {
  const D = JSON.parse(document.getElementById("replay-data").textContent);
  const rows = D.grid.length, cols = D.grid[0].length, n = D.frames.length;
  const cell = Math.max(12, Math.min(36, Math.floor(640 / Math.max(rows, cols))));
  const canvas = document.getElementById("view");
  canvas.width = cols * cell; canvas.height = rows * cell;
  const ctx = canvas.getContext("2d");
  const $ = (id) => document.getElementById(id);
  const slider = $("slider"), playBtn = $("play"), frameLabel = $("frame");
  slider.max = String(n - 1);
  $("title").textContent = D.label;
  $("subtitle").textContent = D.layout_name + " layout, seed " + D.seed + ", " + (n - 1) +
    " steps";
  const LABELS = {episode_reward: "episode reward", deliveries: "deliveries",
    avg_path_length: "avg. path length", path_optimality: "path optimality",
    idle_fraction: "idle fraction", overridden_actions: "overridden actions",
    collisions: "collisions"};
  const DIRS = [[-1, 0], [0, 1], [1, 0], [0, -1]];

  // The static layout is drawn once to an offscreen canvas.
  const bg = document.createElement("canvas");
  bg.width = canvas.width; bg.height = canvas.height;
  const b = bg.getContext("2d");
  for (let r = 0; r < rows; r++) {
    for (let c = 0; c < cols; c++) {
      b.fillStyle = D.cell_colours[D.grid[r][c]] || "#fff";
      b.fillRect(c * cell, r * cell, cell, cell);
      b.strokeStyle = "#ddd"; b.lineWidth = 1;
      b.strokeRect(c * cell + 0.5, r * cell + 0.5, cell - 1, cell - 1);
    }
  }

  let legend = "";
  D.status_names.forEach((s, i) => {
    legend += '<span><i class="dot" style="background:' + D.status_colours[i] + '"></i>' +
      s.toLowerCase().replace("_", " ").replace("pse", "PSE") + "</span>";
  });
  legend += '<span><i class="dot" style="background:' + D.shelf_colour +
    ';border-radius:2px"></i>shelf</span><span>&#x25C7; target</span>';
  $("legend").innerHTML = legend;

  function fmt(v, k) {
    if (v === null || v === undefined) return "\\u2013";
    if (k === "deliveries" || k === "overridden_actions" || k === "collisions")
      return String(Math.round(v));
    return v.toFixed(k === "idle_fraction" || k === "path_optimality" ? 3 : 2);
  }

  function draw(i) {
    const f = D.frames[i];
    ctx.drawImage(bg, 0, 0);
    const inset = Math.max(2, cell / 6);
    ctx.fillStyle = D.shelf_colour;
    for (const s of f.s) {
      const r = Math.floor(s / cols), c = s % cols;
      ctx.fillRect(c * cell + inset, r * cell + inset, cell - 2 * inset, cell - 2 * inset);
    }
    const showLines = $("lines").checked;
    for (const a of f.a) {
      if (a[5] < 0) continue;
      const colour = D.status_colours[a[3]];
      const tx = a[6] * cell + cell / 2, ty = a[5] * cell + cell / 2, s = cell * 0.32;
      if (showLines) {
        ctx.globalAlpha = 0.35; ctx.strokeStyle = colour; ctx.lineWidth = 1.5;
        ctx.beginPath(); ctx.moveTo(a[1] * cell + cell / 2, a[0] * cell + cell / 2);
        ctx.lineTo(tx, ty); ctx.stroke(); ctx.globalAlpha = 1;
      }
      ctx.strokeStyle = colour; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.moveTo(tx, ty - s); ctx.lineTo(tx + s, ty); ctx.lineTo(tx, ty + s);
      ctx.lineTo(tx - s, ty); ctx.closePath(); ctx.stroke();
    }
    const counts = new Array(D.status_names.length).fill(0);
    f.a.forEach((a, k) => {
      counts[a[3]]++;
      const cx = a[1] * cell + cell / 2, cy = a[0] * cell + cell / 2, rad = cell * 0.36;
      if (a[4]) {
        ctx.fillStyle = D.shelf_colour;
        ctx.fillRect(a[1] * cell + 1, a[0] * cell + 1, cell - 2, cell - 2);
      }
      ctx.fillStyle = D.status_colours[a[3]];
      ctx.beginPath(); ctx.arc(cx, cy, rad, 0, 2 * Math.PI); ctx.fill();
      ctx.strokeStyle = "#000"; ctx.lineWidth = 1; ctx.stroke();
      // Heading: a white notch on the rim; the AGV's index in the middle.
      const d = DIRS[a[2]], px = -d[0], py = d[1];
      ctx.fillStyle = "#fff";
      ctx.beginPath();
      ctx.moveTo(cx + d[1] * rad, cy + d[0] * rad);
      ctx.lineTo(cx + d[1] * rad * 0.45 + px * rad * 0.4, cy + d[0] * rad * 0.45 + py * rad * 0.4);
      ctx.lineTo(cx + d[1] * rad * 0.45 - px * rad * 0.4, cy + d[0] * rad * 0.45 - py * rad * 0.4);
      ctx.closePath(); ctx.fill();
      if (cell >= 20) {
        ctx.fillStyle = "#fff"; ctx.font = Math.floor(cell * 0.34) + "px sans-serif";
        ctx.textAlign = "center"; ctx.textBaseline = "middle";
        ctx.fillText(String(k), cx - d[1] * rad * 0.2, cy - d[0] * rad * 0.2);
      }
    });
    let html = "<tr><td>step</td><td class='v'>" + f.t + " / " + D.max_steps + "</td></tr>";
    for (const k of D.metric_order) {
      if (!(k in f.m)) continue;
      html += "<tr><td>" + (LABELS[k] || k) + "</td><td class='v'>" + fmt(f.m[k], k) +
        "</td></tr>";
    }
    $("metrics").innerHTML = html;
    let ch = "";
    D.status_names.forEach((s, j) => {
      ch += "<tr><td><i class='dot' style='background:" + D.status_colours[j] + "'></i>" +
        s.toLowerCase().replace("_", " ").replace("pse", "PSE") + "</td><td class='v'>" +
        counts[j] + "</td></tr>";
    });
    $("counts").innerHTML = ch;
  }

  let frame = 0, playing = false, last = null, acc = 0;
  function show(i) {
    frame = Math.max(0, Math.min(n - 1, i));
    slider.value = String(frame);
    frameLabel.textContent = "frame " + frame + " / " + (n - 1);
    frameLabel.dataset.frame = String(frame);
    draw(frame);
  }
  function setPlaying(p) {
    playing = p && n > 1;
    playBtn.textContent = playing ? "Pause" : "Play";
    last = null; acc = 0;
    if (playing) requestAnimationFrame(tick);
  }
  function tick(now) {
    if (!playing) return;
    if (last !== null) {
      acc += (now - last) / 1000 * 10 * parseFloat($("speed").value);
      const steps = Math.floor(acc);
      if (steps > 0) {
        acc -= steps;
        if (frame + steps >= n - 1) { show(n - 1); setPlaying(false); return; }
        show(frame + steps);
      }
    }
    last = now;
    requestAnimationFrame(tick);
  }
  playBtn.addEventListener("click", () => {
    if (!playing && frame >= n - 1) show(0);
    setPlaying(!playing);
  });
  $("prev").addEventListener("click", () => { setPlaying(false); show(frame - 1); });
  $("next").addEventListener("click", () => { setPlaying(false); show(frame + 1); });
  $("first").addEventListener("click", () => { setPlaying(false); show(0); });
  slider.addEventListener("input", () => show(parseInt(slider.value, 10)));
  $("lines").addEventListener("change", () => draw(frame));
  document.addEventListener("keydown", (e) => {
    if (e.target === slider) return;
    if (e.key === " ") { e.preventDefault(); playBtn.click(); }
    else if (e.key === "ArrowRight") $("next").click();
    else if (e.key === "ArrowLeft") $("prev").click();
    else if (e.key === "Home") $("first").click();
  });
  show(0);
})();
</script>
</body>
</html>
"""


# In JSON strings these are the same characters; in the page they can no longer end the
# script element (</script>), open a comment or a nested script (<!--, <script>) or start a
# character reference.
_SCRIPT_SAFE = str.maketrans({"<": "\\u003c", ">": "\\u003e", "&": "\\u0026"})


def script_json(data: Any) -> str:
    """``data`` as JSON that is safe inside a ``<script>`` element: no ``<``, ``>`` or ``&``."""
    return json.dumps(data, separators=(",", ":"), allow_nan=False).translate(_SCRIPT_SAFE)


def html_page(replay: Replay) -> str:
    """The self-contained HTML player for ``replay`` as a string."""
    fields = {
        "__TITLE__": html.escape(replay.label),
        "__DATA__": script_json(compact(replay)),
    }
    # One pass: a label holding "__DATA__" stays text and is not replaced in its turn.
    return re.sub("__TITLE__|__DATA__", lambda m: fields[m.group(0)], _HTML)


def write_html(replay: Replay, path: str | Path) -> Path:
    """Write the HTML player; the page needs no network and no other file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(html_page(replay), encoding="utf-8")
    return path
