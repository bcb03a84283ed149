"""Pictures of a warehouse without a display: an RGB array (NumPy) and a text grid.

``render_rgb`` draws every cell by kind (aisle, wall, storage slot, shelf at its *current*
position, charging cell, picking-station entrance, picking station), then for every AGV a
marker on its target in the AGV's own colour, and the AGV itself: a disc filled with the
colour of its status, ringed in its own colour, with a white arrowhead pointing to its
heading; a loaded AGV carries a shelf drawn under it. Shapes are anti-aliased by coverage;
text (the legend) uses Pillow when it is installed and is left out otherwise.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from agvmarl.sim.layout import AISLE, CHARGER, PICKER, PSE, WALL

if TYPE_CHECKING:
    from agvmarl.sim.core import WarehouseBatch

# Colours, RGB 0..255.
_AISLE = (244, 245, 247)
_GRID = (221, 224, 229)
_WALL = (60, 70, 80)
_SLOT_FLOOR = (239, 231, 216)
_SLOT_EDGE = (201, 185, 154)
_SHELF = (139, 107, 78)
_SHELF_EDGE = (94, 70, 52)
_SHELF_LINE = (170, 140, 110)
_CHARGER = (222, 242, 225)
_CHARGER_MARK = (67, 160, 71)
_PSE = (255, 243, 205)
_PSE_MARK = (245, 166, 35)
_PICKER = (230, 81, 0)
_PICKER_DESK = (255, 167, 38)
_OUTLINE = (38, 50, 56)
_WHITE = (255, 255, 255)
_BACKGROUND = (250, 250, 250)
_TEXT = (38, 50, 56)

#: Fill colour of an AGV by status: WAITING, TO_SHELF, TO_PSE, PICKING, TO_STORAGE.
STATUS_COLOURS = np.array(
    [(144, 164, 174), (30, 136, 229), (251, 140, 0), (142, 36, 170), (67, 160, 71)],
    dtype=np.float64,
)
#: Identity colour of AGV i is ``AGENT_COLOURS[i % 20]`` (Kelly's colours of maximum contrast).
AGENT_COLOURS = np.array(
    [
        (190, 0, 50),
        (0, 103, 165),
        (243, 195, 0),
        (0, 136, 86),
        (135, 86, 146),
        (243, 132, 0),
        (161, 202, 241),
        (230, 143, 172),
        (96, 78, 151),
        (141, 182, 0),
        (136, 45, 23),
        (246, 166, 0),
        (179, 68, 108),
        (132, 132, 130),
        (220, 211, 0),
        (101, 69, 34),
        (226, 88, 34),
        (249, 147, 121),
        (43, 61, 38),
        (194, 178, 128),
    ],
    dtype=np.float64,
)


# ---------------------------------------------------------------------------- primitives
def _blend(img: np.ndarray, alpha: np.ndarray, colour: tuple | np.ndarray) -> None:
    """In place: ``img (h, w, 3) float`` ← colour over img with coverage ``alpha (h, w)``."""
    a = np.clip(alpha, 0.0, 1.0)[..., None]
    img *= 1.0 - a
    img += a * np.asarray(colour, dtype=np.float64)


def _pixel_grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel-centre coordinates ``(h, w)`` y and x of a patch."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    return y + 0.5, x + 0.5


def _rect_cov(
    y: np.ndarray, x: np.ndarray, y0: float, x0: float, y1: float, x1: float, radius: float = 0.0
) -> np.ndarray:
    """Coverage of a (rounded) rectangle [y0, y1] × [x0, x1]."""
    cy, cx = (y0 + y1) / 2, (x0 + x1) / 2
    hy, hx = (y1 - y0) / 2 - radius, (x1 - x0) / 2 - radius
    qy, qx = np.abs(y - cy) - hy, np.abs(x - cx) - hx
    outside = np.hypot(np.maximum(qy, 0), np.maximum(qx, 0))
    inside = np.minimum(np.maximum(qy, qx), 0)
    return np.clip(0.5 - (outside + inside - radius), 0.0, 1.0)


def _rect_outline_cov(
    y: np.ndarray,
    x: np.ndarray,
    y0: float,
    x0: float,
    y1: float,
    x1: float,
    width: float,
    radius: float = 0.0,
) -> np.ndarray:
    outer = _rect_cov(y, x, y0, x0, y1, x1, radius)
    inner = _rect_cov(
        y, x, y0 + width, x0 + width, y1 - width, x1 - width, max(radius - width, 0.0)
    )
    return np.clip(outer - inner, 0.0, 1.0)


def _disc_cov(y: np.ndarray, x: np.ndarray, cy: float, cx: float, r: float) -> np.ndarray:
    return np.clip(r - np.hypot(y - cy, x - cx) + 0.5, 0.0, 1.0)


def _polygon_cov(y: np.ndarray, x: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Coverage of a convex polygon ``pts (k, 2)`` of (y, x) in counter-clockwise screen order."""
    dist = np.full(y.shape, np.inf)
    for i in range(len(pts)):
        (ay, ax), (by, bx) = pts[i], pts[(i + 1) % len(pts)]
        ey, ex = by - ay, bx - ax
        norm = np.hypot(ey, ex) or 1.0
        # Signed distance to the edge line, positive inside for either winding (fixed below).
        dist = np.minimum(dist, ((x - ax) * ey - (y - ay) * ex) / norm)
    cov = np.clip(dist + 0.5, 0.0, 1.0)
    if cov.max() == 0.0:  # the other winding
        return _polygon_cov(y, x, pts[::-1])
    return cov


def _segment_cov(y: np.ndarray, x: np.ndarray, p: tuple, q: tuple, width: float) -> np.ndarray:
    (py, px), (qy, qx) = p, q
    dy, dx = qy - py, qx - px
    length2 = dy * dy + dx * dx or 1.0
    t = np.clip(((y - py) * dy + (x - px) * dx) / length2, 0.0, 1.0)
    d = np.hypot(y - (py + t * dy), x - (px + t * dx))
    return np.clip(width / 2 - d + 0.5, 0.0, 1.0)


# ---------------------------------------------------------------------------- cell tiles
def _tiles(s: int) -> dict[str, np.ndarray]:
    """One ``(s, s, 3)`` float tile per kind of cell (PSEs are finished per cell later)."""
    y, x = _pixel_grid(s, s)
    inset = max(1.0, 0.1 * s)
    line = max(1.0, s / 24)

    def base(colour: tuple) -> np.ndarray:
        tile = np.empty((s, s, 3))
        tile[:] = colour
        # Grid lines on the top and left edges; the frame closes the picture.
        _blend(tile, (y < 1.0) | (x < 1.0), _GRID)
        return tile

    tiles = {"aisle": base(_AISLE)}
    wall = np.empty((s, s, 3))
    wall[:] = _WALL
    tiles["wall"] = wall
    slot = base(_AISLE)
    _blend(
        slot,
        _rect_cov(
            y, x, inset * 0.5, inset * 0.5, s - inset * 0.5, s - inset * 0.5, radius=0.12 * s
        ),
        _SLOT_FLOOR,
    )
    _blend(
        slot,
        _rect_outline_cov(
            y, x, inset * 0.5, inset * 0.5, s - inset * 0.5, s - inset * 0.5, line, radius=0.12 * s
        ),
        _SLOT_EDGE,
    )
    tiles["slot"] = slot
    tiles["shelf"] = _draw_shelf(slot.copy(), y, x, s)
    charger = base(_CHARGER)
    _blend(
        charger,
        _rect_outline_cov(y, x, inset, inset, s - inset, s - inset, line * 1.5, radius=0.15 * s),
        _CHARGER_MARK,
    )
    bolt = np.array([[0.22, 0.56], [0.22, 0.36], [0.52, 0.30], [0.52, 0.46]]) * s
    bolt2 = np.array([[0.48, 0.54], [0.48, 0.70], [0.78, 0.44], [0.78, 0.44]]) * s
    _blend(
        charger, np.maximum(_polygon_cov(y, x, bolt), _polygon_cov(y, x, bolt2[:3])), _CHARGER_MARK
    )
    tiles["charger"] = charger
    tiles["pse"] = base(_PSE)
    picker = np.empty((s, s, 3))
    picker[:] = _PICKER
    _blend(
        picker,
        _rect_cov(y, x, 0.22 * s, 0.18 * s, 0.78 * s, 0.82 * s, radius=0.08 * s),
        _PICKER_DESK,
    )
    _blend(picker, _disc_cov(y, x, 0.5 * s, 0.5 * s, 0.14 * s), _PICKER)
    tiles["picker"] = picker
    return tiles


def _draw_shelf(
    tile: np.ndarray, y: np.ndarray, x: np.ndarray, s: int, lifted: bool = False
) -> np.ndarray:
    """A shelf seen from above: a brown square with two lighter boards."""
    inset = 0.12 * s if not lifted else 0.06 * s
    line = max(1.0, s / 20)
    if lifted:  # a soft shadow says "off the floor"
        _blend(
            tile,
            0.35
            * _rect_cov(y, x, inset + 2, inset + 2, s - inset + 2, s - inset + 2, radius=0.1 * s),
            (0, 0, 0),
        )
    _blend(tile, _rect_cov(y, x, inset, inset, s - inset, s - inset, radius=0.1 * s), _SHELF)
    for frac in (0.38, 0.62):
        _blend(
            tile,
            _segment_cov(
                y, x, (frac * s, inset + 2 * line), (frac * s, s - inset - 2 * line), line
            ),
            _SHELF_LINE,
        )
    _blend(
        tile,
        _rect_outline_cov(y, x, inset, inset, s - inset, s - inset, line, radius=0.1 * s),
        _SHELF_EDGE,
    )
    return tile


# ---------------------------------------------------------------------------- public API
def render_rgb(
    core: WarehouseBatch, env_index: int = 0, cell_px: int = 32, legend: bool = True
) -> np.ndarray:
    """Draw environment ``env_index`` of ``core``.

    Args:
        core: the warehouse batch.
        env_index: which of its environments.
        cell_px: side of a cell in pixels (at least 8).
        legend: add a strip below the grid with the step, deliveries and status colours.

    Returns:
        ``(rows * cell_px + L, cols * cell_px, 3)`` uint8, where ``L`` is the legend height
        (0 without legend).
    """
    if cell_px < 8:
        raise ValueError(f"cell_px must be >= 8, got {cell_px}")
    b = int(env_index)
    if not 0 <= b < core.num_envs:
        raise IndexError(f"env_index {env_index} out of range for {core.num_envs} environments")
    lay = core.layout
    H, W, s = lay.rows, lay.cols, int(cell_px)
    codes = lay.codes
    shelf = core.shelf[b, : H * W].reshape(H, W)
    kind = np.zeros((H, W), dtype=np.int64)  # index into the tile stack below
    names = ["aisle", "wall", "slot", "shelf", "charger", "pse", "picker"]
    kind[codes == WALL] = 1
    kind[lay.is_storage.reshape(H, W)] = 2
    kind[shelf] = 3  # current shelf positions, not the reset ones
    kind[codes == CHARGER] = 4
    kind[codes == PSE] = 5
    kind[codes == PICKER] = 6
    tiles = _tiles(s)
    stack = np.stack([tiles[n] for n in names])
    img = stack[kind].transpose(0, 2, 1, 3, 4).reshape(H * s, W * s, 3).copy()
    y, x = _pixel_grid(s, s)

    def patch(cell: int) -> np.ndarray:
        r, c = divmod(int(cell), W)
        return img[r * s : (r + 1) * s, c * s : (c + 1) * s]

    # PSE cells: a stripe on the side of their picking station.
    for cell in lay.pse_cells.tolist():
        r, c = divmod(cell, W)
        p = patch(cell)
        band = 0.2 * s
        for d, (dr, dc) in enumerate(((-1, 0), (0, 1), (1, 0), (0, -1))):
            rr, cc = r + dr, c + dc
            if 0 <= rr < H and 0 <= cc < W and codes[rr, cc] == PICKER:
                area = ((y < band), (x > s - band), (y > s - band), (x < band))[d]
                _blend(p, area, _PSE_MARK)
        _blend(
            p,
            _rect_outline_cov(
                y, x, 0.1 * s, 0.1 * s, 0.9 * s, 0.9 * s, max(1.0, s / 24), radius=0.15 * s
            ),
            _PSE_MARK,
        )

    pos = core.pos[b]
    target = core.target[b]
    status = core.status[b]
    heading = core.heading[b]
    loaded = core.loaded[b]
    N = pos.size
    # Targets first (under the AGVs): nested rounded squares when several share a cell.
    ring_w = max(2.0, s / 12)
    seen: dict[int, int] = {}
    for n in range(N):
        t = int(target[n])
        if t < 0:
            continue
        k = seen.get(t, 0)
        seen[t] = k + 1
        off = 1.0 + k * (ring_w + 1.0)
        if off * 2 + ring_w * 2 >= s:
            continue
        _blend(
            patch(t),
            _rect_outline_cov(y, x, off, off, s - off, s - off, ring_w, radius=0.18 * s),
            AGENT_COLOURS[n % 20],
        )
    # AGVs.
    for n in range(N):
        p = patch(int(pos[n]))
        if loaded[n]:
            _draw_shelf(p, y, x, s, lifted=True)
        c = s / 2
        _blend(p, _disc_cov(y, x, c, c, 0.40 * s), AGENT_COLOURS[n % 20])
        _blend(p, _disc_cov(y, x, c, c, 0.40 * s - max(2.0, s / 12)), STATUS_COLOURS[status[n]])
        # Arrowhead towards the heading, in (y, x) offsets: N, E, S, W.
        fy, fx = ((-1, 0), (0, 1), (1, 0), (0, -1))[int(heading[n])]
        py, px = -fx, fy  # perpendicular
        tip = (c + fy * 0.27 * s, c + fx * 0.27 * s)
        back = (c - fy * 0.12 * s, c - fx * 0.12 * s)
        half = 0.17 * s
        tri = np.array(
            [
                tip,
                (back[0] + py * half, back[1] + px * half),
                (back[0] - py * half, back[1] - px * half),
            ]
        )
        _blend(p, _polygon_cov(y, x, tri), _WHITE)
        if not loaded[n] and shelf.ravel()[int(pos[n])]:
            # An unloaded AGV drives *under* a resting shelf: show the shelf over it.
            ghost = _draw_shelf(p.copy(), y, x, s)
            p *= 0.6
            p += 0.4 * ghost
    # Frame closing the grid lines on the right and bottom.
    img[-1, :] = _GRID
    img[:, -1] = _GRID
    if legend:
        img = _add_legend(img, core, b, s)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def _add_legend(img: np.ndarray, core: WarehouseBatch, b: int, s: int) -> np.ndarray:
    from agvmarl.sim.core import STATUS_NAMES

    width = img.shape[1]
    font_px = max(10, min(16, int(s * 0.45)))
    line_h = int(font_px * 1.8)
    sw = int(font_px * 0.9)
    # Lay out "swatch NAME" items in as many lines as the width needs.
    items = [(STATUS_COLOURS[i], STATUS_NAMES[i]) for i in range(len(STATUS_NAMES))]
    font: Any = None
    try:
        from PIL import Image, ImageDraw, ImageFont

        font = ImageFont.load_default(size=font_px)
        measure = ImageDraw.Draw(Image.new("RGB", (1, 1))).textlength
    except Exception:  # Pillow missing or without a usable font: swatches only
        font = None
    pad = max(6, s // 4)
    x = pad
    lines: list[list[tuple[int, np.ndarray, str]]] = []
    row_items: list[tuple[int, np.ndarray, str]] = []
    for colour, name in items:
        w = sw + 6 + (int(measure(name, font=font)) if font is not None else 0) + 2 * pad
        if row_items and x + w > width:
            lines.append(row_items)
            row_items, x = [], pad
        row_items.append((x, colour, name))
        x += w
    lines.append(row_items)
    header = 1
    strip = np.empty((line_h * (len(lines) + header) + pad // 2, width, 3))
    strip[:] = _BACKGROUND
    texts = []
    metrics = core.episode_metrics()
    texts.append(
        (
            pad,
            line_h // 2,
            f"t = {int(core.t[b])} / {core.config.max_steps}    "
            f"deliveries = {int(metrics['deliveries'][b])}    AGVs = {core.n_agents}",
        )
    )
    for li, row_items in enumerate(lines):
        cy = line_h * (li + header) + line_h // 2
        for x0, colour, name in row_items:
            yy, xx = _pixel_grid(sw, sw)
            box = strip[cy - sw // 2 : cy - sw // 2 + sw, x0 : x0 + sw]
            _blend(box, _disc_cov(yy, xx, sw / 2, sw / 2, sw / 2 - 0.5), colour)
            texts.append((x0 + sw + 6, cy, name))
    out = np.concatenate([img, strip], axis=0)
    if font is not None:
        pil = Image.fromarray(np.clip(np.rint(out), 0, 255).astype(np.uint8))
        draw = ImageDraw.Draw(pil)
        top = img.shape[0]
        for x0, cy, text in texts:
            draw.text((x0, top + cy), text, fill=_TEXT, font=font, anchor="lm")
        out = np.asarray(pil, dtype=np.float64)
    return out


_ANSI_CELLS = {AISLE: " .", WALL: "##", CHARGER: " C", PSE: " E", PICKER: "PP"}
_ARROWS = "^>v<"  # unloaded AGV heading N, E, S, W
_LOADED_ARROWS = "\u25b2\u25b6\u25bc\u25c0"  # filled triangles: carrying a shelf


def render_ansi(core: WarehouseBatch, env_index: int = 0) -> str:
    """A text picture of environment ``env_index``: a header, the grid, one line per AGV.

    Two characters per cell: `` .`` aisle, ``##`` wall, ``[]`` shelf (where it rests now),
    ``__`` empty storage, `` C`` charging cell, `` E`` entrance, ``PP`` picking station; a
    ``*`` in front marks some AGV's target (``*E``, ``*]``). An AGV is its heading arrow and
    its index in base 36: ``^ > v <`` when unloaded (``>3``), filled triangles when it
    carries a shelf (``\u25b63``).
    """
    b = int(env_index)
    lay = core.layout
    H, W = lay.rows, lay.cols
    codes = lay.codes.ravel()
    shelf = core.shelf[b, : H * W]
    storage = lay.is_storage
    cells = []
    for cell in range(H * W):
        if storage[cell]:
            cells.append("[]" if shelf[cell] else "__")
        else:
            cells.append(_ANSI_CELLS[int(codes[cell])])
    for t in core.target[b].tolist():
        if t >= 0:
            cells[t] = "*" + cells[t][1]
    for n in range(core.n_agents):
        cell = int(core.pos[b, n])
        arrow = _ARROWS[int(core.heading[b, n])]
        if core.loaded[b, n]:
            arrow = _LOADED_ARROWS[int(core.heading[b, n])]
        cells[cell] = arrow + np.base_repr(n, 36).lower()[-1]
    grid = "\n".join("".join(cells[r * W : (r + 1) * W]) for r in range(H))
    metrics = core.episode_metrics()
    head = f"t={int(core.t[b])}/{core.config.max_steps} deliveries={int(metrics['deliveries'][b])}"
    rows = []
    for n, info in enumerate(core.agent_info(b)):
        ident = np.base_repr(n, 36).lower()[-1]
        target = "-" if info["target"] is None else f"{info['target']}"
        rows.append(
            f"{ident} agv_{n:<3d} {info['status']:<10s} {info['heading']} "
            f"at {info['position']} {'loaded  ' if info['loaded'] else 'unloaded'} "
            f"target {target}"
        )
    return head + "\n" + grid + "\n" + "\n".join(rows) + "\n"
