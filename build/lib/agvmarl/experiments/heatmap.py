"""Heat maps of cumulative AGV visits over greedy episodes (the paper's Fig. 5).

Each source (a run directory, a planner or random actions) plays ``episodes`` seeded episodes
of ``steps`` steps; the visit counts of every cell are summed over the episodes and drawn over
the layout, all panels on one colour scale so they can be compared.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agvmarl.experiments.sources import Source
from agvmarl.rundir import HELD_OUT_SEED
from agvmarl.sim.episodes import evaluate
from agvmarl.sim.layout import CHARGER, EMPTY_STORAGE, PICKER, PSE, SHELF, WALL, Layout


@dataclass
class VisitMap:
    """Summed visits of one source, with what is needed to draw and label it."""

    label: str
    layout: Layout
    visits: np.ndarray
    episodes: int
    steps: int
    metrics: dict[str, float]


def collect(
    source: Source, episodes: int = 5, seed: int = HELD_OUT_SEED, steps: int | None = 500
) -> VisitMap:
    """Run ``episodes`` greedy episodes (seeds ``seed…``) of ``source`` and sum the visits."""
    config = source.with_steps(steps)
    results = evaluate(source.policy, source.layout, episodes, seed, config)
    assert results.visits is not None  # a warehouse counts its visits
    return VisitMap(
        source.label, source.layout, results.visits, episodes, config.max_steps, results.mean
    )


def _layout_overlay(ax: Any, layout: Layout) -> None:
    """Walls and picking desks solid; storage, PSEs and chargers outlined, so visits show."""
    from matplotlib.patches import Rectangle

    codes = layout.codes
    styles: dict[int, dict[str, Any]] = {
        WALL: {"facecolor": "#6b6b6b", "edgecolor": "none"},
        PICKER: {"facecolor": "#2ca25f", "edgecolor": "none"},
        PSE: {"facecolor": "none", "edgecolor": "#66c2a4", "linewidth": 1.4},
        SHELF: {"facecolor": "none", "edgecolor": "#9ecae1", "linewidth": 0.5},
        EMPTY_STORAGE: {
            "facecolor": "none",
            "edgecolor": "#9ecae1",
            "linewidth": 0.5,
            "linestyle": (0, (2, 1.5)),
        },
        CHARGER: {
            "facecolor": "none",
            "edgecolor": "white",
            "linewidth": 0.8,
            "linestyle": (0, (1, 1)),
        },
    }
    for (r, c), code in np.ndenumerate(codes):
        style = styles.get(int(code))
        if style is None:
            continue
        inset = 0.0 if style["facecolor"] != "none" else 0.08
        ax.add_patch(
            Rectangle(
                (c - 0.5 + inset, r - 0.5 + inset), 1 - 2 * inset, 1 - 2 * inset, zorder=3, **style
            )
        )


def draw(
    maps: Sequence[VisitMap], out: str | Path, scale: str = "sqrt", title: str | None = None
) -> Path:
    """Draw the visit maps side by side on one colour scale; PNG/SVG/PDF by ``out``'s suffix.

    ``scale``: ``linear``, ``sqrt`` (default: parked AGVs pile up counts on single cells, and
    a square root keeps the main paths visible next to them) or ``log``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm, Normalize, PowerNorm
    from matplotlib.patches import Patch

    from agvmarl.experiments.plots import STYLE

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    vmax = max(float(m.visits.max()) for m in maps) or 1.0
    if scale == "linear":
        norm: Any = Normalize(0, vmax)
    elif scale == "sqrt":
        norm = PowerNorm(0.5, 0, vmax)
    elif scale == "log":
        norm = LogNorm(1, max(vmax, 2))
    else:
        raise ValueError(f"scale must be linear, sqrt or log, got {scale!r}")
    rows, cols = maps[0].layout.rows, maps[0].layout.cols
    panel_w = 3.6 * cols / max(rows, cols) + 0.2
    panel_h = 3.6 * rows / max(rows, cols) + 0.6
    style = {**STYLE, "axes.grid": False, "axes.spines.top": True, "axes.spines.right": True}
    with plt.rc_context(style):  # type: ignore[arg-type]  # stubs want literal rc keys
        fig, axes = plt.subplots(
            1,
            len(maps),
            figsize=(panel_w * len(maps) + 0.9, panel_h),
            squeeze=False,
            layout="constrained",
        )
        image = None
        for ax, m in zip(axes[0], maps, strict=True):
            data = m.visits.astype(float)
            if scale == "log":
                data = np.where(data > 0, data, np.nan)
            image = ax.imshow(data, cmap="inferno", norm=norm, interpolation="nearest", zorder=1)
            ax.set_facecolor("black")
            _layout_overlay(ax, m.layout)
            ax.set_xticks([])
            ax.set_yticks([])
            deliveries = m.metrics.get("deliveries", float("nan"))
            ax.set_title(
                f"{m.label}\n{m.layout.name}, {m.episodes}×{m.steps} steps, "
                f"{deliveries:.1f} deliveries/ep.",
                fontsize=8.5,
            )
        assert image is not None  # maps is not empty
        cbar = fig.colorbar(image, ax=axes[0].tolist(), shrink=0.85, pad=0.02)
        cbar.set_label(f"cumulative visits ({scale} scale)")
        legend = [
            Patch(facecolor="#6b6b6b", label="wall"),
            Patch(facecolor="#2ca25f", label="picking station"),
            Patch(facecolor="none", edgecolor="#66c2a4", label="PSE"),
            Patch(facecolor="none", edgecolor="#9ecae1", label="storage"),
            Patch(facecolor="none", edgecolor="#999999", linestyle=":", label="charging"),
        ]
        fig.legend(
            handles=legend,
            loc="upper center",
            bbox_to_anchor=(0.5, 0.0),
            ncol=len(legend),
            frameon=False,
            fontsize=7.5,
            handlelength=1.2,
        )
        if title:
            fig.suptitle(title)
        meta = {"Date": None} if out.suffix == ".svg" else {}
        fig.savefig(out, dpi=200, metadata=meta)
        plt.close(fig)
    return out


def heatmaps(
    sources: Sequence[Source],
    out: str | Path,
    episodes: int = 5,
    seed: int = HELD_OUT_SEED,
    steps: int | None = 500,
    scale: str = "sqrt",
) -> tuple[Path, list[VisitMap]]:
    """Collect and draw the visit maps of ``sources``; returns the figure and the maps."""
    if not sources:
        raise ValueError("heatmaps needs at least one source")
    names = {s.layout.name for s in sources}
    if len(names) > 1:
        from agvmarl.errors import AgvmarlError

        raise AgvmarlError(
            f"runs on different layouts ({', '.join(sorted(names))}) cannot "
            "share one heat map; make one per layout"
        )
    maps = [collect(s, episodes, seed, steps) for s in sources]
    return draw(maps, out, scale), maps
