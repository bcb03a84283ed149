"""Warehouse layouts: the text format of SPEC §1, validation, built-ins and a generator.

A layout is a grid of characters::

    .  aisle                 #  wall / obstacle
    s  storage with a shelf  o  storage, empty at reset
    C  charging station      E  picking-station entrance (PSE)
    P  picking station (the worker's desk)

Cells are addressed by flat index ``row * cols + col`` everywhere in the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from agvmarl.config import check_seed, is_integer
from agvmarl.errors import ConfigError, LayoutError
from agvmarl.limits import MAX_LAYOUT_BYTES, MAX_LAYOUT_CELLS
from agvmarl.sim.grid import DIRECTIONS as DIRECTIONS  # re-exported: its old home
from agvmarl.sim.grid import breadth_first, neighbour_table

AISLE, WALL, SHELF, EMPTY_STORAGE, CHARGER, PSE, PICKER = range(7)
CHAR_TO_CODE = {
    ".": AISLE,
    "#": WALL,
    "s": SHELF,
    "o": EMPTY_STORAGE,
    "C": CHARGER,
    "E": PSE,
    "P": PICKER,
}
CODE_TO_CHAR = {v: k for k, v in CHAR_TO_CODE.items()}
BUILTIN_LAYOUTS = ("small", "large")


@dataclass(frozen=True, eq=False)
class Layout:
    """A validated warehouse layout.

    Attributes:
        name: file name or built-in name, used in messages.
        codes: ``(rows, cols)`` uint8 cell codes (``AISLE`` … ``PICKER``).
        storage_cells: ``(K,)`` flat indices of all storage cells (``s`` and ``o``).
        shelf_cells: ``(S,)`` flat indices of the storage cells holding a shelf at reset.
        charger_cells: ``(C,)`` flat indices of the charging cells.
        pse_cells: ``(E,)`` flat indices of the picking-station entrances.
        pse_station: ``(E,)`` station index of each entrance.
        n_stations: number of picking stations (``P`` cells).
    """

    name: str
    codes: np.ndarray
    storage_cells: np.ndarray = field(repr=False)
    shelf_cells: np.ndarray = field(repr=False)
    charger_cells: np.ndarray = field(repr=False)
    pse_cells: np.ndarray = field(repr=False)
    pse_station: np.ndarray = field(repr=False)
    n_stations: int = 0

    @property
    def rows(self) -> int:
        return int(self.codes.shape[0])

    @property
    def cols(self) -> int:
        return int(self.codes.shape[1])

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    @property
    def n_chargers(self) -> int:
        return int(self.charger_cells.size)

    @property
    def passable_unloaded(self) -> np.ndarray:
        """``(rows*cols,)`` bool: cells an unloaded AGV may stand on (all but ``#`` and ``P``)."""
        flat = self.codes.ravel()
        return (flat != WALL) & (flat != PICKER)

    @property
    def is_storage(self) -> np.ndarray:
        """``(rows*cols,)`` bool: storage cells (``s`` or ``o``)."""
        flat = self.codes.ravel()
        return (flat == SHELF) | (flat == EMPTY_STORAGE)

    def to_text(self) -> str:
        return "\n".join("".join(CODE_TO_CHAR[int(c)] for c in row) for row in self.codes) + "\n"

    def cell(self, row: int, col: int) -> int:
        """Flat index of (row, col), 0-based."""
        return row * self.cols + col

    def rc(self, cell: int | np.ndarray) -> tuple:
        """(row, col) of a flat index (or of an array of them)."""
        return divmod(cell, self.cols)


def parse_layout(text: str, name: str = "<string>") -> Layout:
    """Parse and validate layout text; raises :class:`LayoutError` naming file, row and column."""
    if not isinstance(text, str):
        raise LayoutError(name, f"layout text must be a str, got {type(text).__name__}")
    lines = [line.rstrip("\r") for line in text.splitlines()]
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise LayoutError(name, "layout is empty")
    width = len(lines[0])
    if width == 0:
        raise LayoutError(name, "first row is empty", row=1)
    if len(lines) * width > MAX_LAYOUT_CELLS:  # before the per-cell checks, which take a while
        raise LayoutError(
            name,
            f"{len(lines)} x {width} cells; a layout may have at most {MAX_LAYOUT_CELLS:_} "
            "(agvmarl.limits.MAX_LAYOUT_CELLS)",
        )
    for r, line in enumerate(lines):
        if len(line) != width:
            raise LayoutError(
                name,
                f"row has {len(line)} cells, expected {width} like row 1 (ragged rows)",
                row=r + 1,
                col=min(len(line), width) + 1,
            )
        for c, ch in enumerate(line):
            if ch not in CHAR_TO_CODE:
                raise LayoutError(
                    name, f"unknown character {ch!r} (allowed: .#soCEP)", row=r + 1, col=c + 1
                )
    codes = np.array([[CHAR_TO_CODE[ch] for ch in line] for line in lines], dtype=np.uint8)
    return _validate(codes, name)


def _validate(codes: np.ndarray, name: str) -> Layout:
    rows, cols = codes.shape
    HW = rows * cols
    flat = codes.ravel()
    nbr = neighbour_table(rows, cols)
    # Stations: every E touches exactly one P, every P at least one E.
    pickers = np.flatnonzero(flat == PICKER)
    station_of = {int(p): i for i, p in enumerate(pickers)}
    pse_cells, pse_station = [], []
    for e in np.flatnonzero(flat == PSE).tolist():
        touching = [c for c in nbr[e, :4].tolist() if c < HW and flat[c] == PICKER]
        if len(touching) != 1:
            raise LayoutError(
                name,
                f"picking-station entrance 'E' touches {len(touching)} 'P' cells, "
                "expected exactly 1",
                row=e // cols + 1,
                col=e % cols + 1,
            )
        pse_cells.append(e)
        pse_station.append(station_of[touching[0]])
    for i, p in enumerate(pickers.tolist()):
        if i not in pse_station:
            raise LayoutError(
                name,
                "picking station 'P' has no entrance 'E' next to it",
                row=p // cols + 1,
                col=p % cols + 1,
            )
    if not pickers.size:
        raise LayoutError(name, "layout has no picking station ('P' with an 'E')")
    chargers = np.flatnonzero(flat == CHARGER)
    if chargers.size == 0:
        raise LayoutError(name, "layout has no charging cell 'C' (AGVs start there)")
    shelves = np.flatnonzero(flat == SHELF)
    storage = np.flatnonzero((flat == SHELF) | (flat == EMPTY_STORAGE))
    if shelves.size == 0:
        raise LayoutError(name, "layout has no shelf 's' to fetch")
    if storage.size == shelves.size:
        raise LayoutError(name, "layout has no empty storage cell 'o' to return shelves to")
    # Reachability of every passable cell from the charging cells (unloaded AGV).
    passable = (flat != WALL) & (flat != PICKER)
    seen = breadth_first(nbr, np.append(passable, False), chargers, HW)[:HW] < HW
    unreachable = np.flatnonzero(passable & ~seen)
    if unreachable.size:
        r, c = divmod(int(unreachable[0]), cols)
        raise LayoutError(
            name,
            f"cell {CODE_TO_CHAR[int(codes[r, c])]!r} cannot be reached from the charging cells",
            row=r + 1,
            col=c + 1,
        )
    _check_loaded_routes(codes, nbr, name)
    return Layout(
        name=name,
        codes=codes,
        storage_cells=storage.astype(np.int64),
        shelf_cells=shelves.astype(np.int64),
        charger_cells=chargers.astype(np.int64),
        pse_cells=np.asarray(pse_cells, dtype=np.int64),
        pse_station=np.asarray(pse_station, dtype=np.int64),
        n_stations=int(pickers.size),
    )


def _check_loaded_routes(codes: np.ndarray, nbr: np.ndarray, name: str) -> None:
    """A loaded AGV must get between every storage cell and every entrance without crossing
    storage (any storage cell may hold a shelf, and a loaded AGV cannot pass a shelf).

    Checked on the static graph of non-storage passable cells (aisles, chargers, entrances):
    all entrances lie in one component of it, and every storage cell touches that component.
    ``nbr`` is the layout's :func:`~agvmarl.sim.grid.neighbour_table`.
    """
    rows, cols = codes.shape
    HW = rows * cols
    flat = codes.ravel()
    storage = (flat == SHELF) | (flat == EMPTY_STORAGE)
    free = (flat != WALL) & (flat != PICKER) & ~storage
    pses = np.flatnonzero(flat == PSE)
    start = int(pses[0])
    # seen: (cells+1,) in start's component; the sentinel (off the grid) is not.
    seen = breadth_first(nbr, np.append(free, False), [start], HW) < HW
    for e in pses[1:].tolist():
        if not seen[e]:
            raise LayoutError(
                name,
                f"entrance 'E' cannot be reached by a loaded AGV from the entrance at row "
                f"{start // cols + 1}, column {start % cols + 1} without crossing storage cells",
                row=e // cols + 1,
                col=e % cols + 1,
            )
    cut_off = np.flatnonzero(storage & ~seen[nbr[:HW, :4]].any(axis=1))
    if cut_off.size:
        r, c = divmod(int(cut_off[0]), cols)
        raise LayoutError(
            name,
            f"storage cell {CODE_TO_CHAR[int(codes[r, c])]!r} has no neighbouring aisle that "
            "leads to the picking stations: a loaded AGV could never bring its shelf there "
            "or take it away",
            row=r + 1,
            col=c + 1,
        )


def load_layout(spec: str | Path | Layout) -> Layout:
    """A built-in layout by name (``"small"``, ``"large"``), a layout file, or a Layout as is."""
    if isinstance(spec, Layout):
        return spec
    text_spec = str(spec)
    if text_spec in BUILTIN_LAYOUTS:
        text = resources.files("agvmarl.layouts").joinpath(f"{text_spec}.txt").read_text()
        return parse_layout(text, name=text_spec)
    path = Path(text_spec)
    if not text_spec.strip():
        raise LayoutError(
            "layout", f"empty name; a built-in ({', '.join(BUILTIN_LAYOUTS)}) or a file"
        )
    if path.is_dir():
        raise LayoutError(text_spec, "a folder, not a layout file")
    if not path.is_file():
        raise LayoutError(
            text_spec,
            "no such layout: not a built-in "
            f"({', '.join(BUILTIN_LAYOUTS)}) and no file of that name",
        )
    try:
        size = path.stat().st_size
        if size > MAX_LAYOUT_BYTES:  # refused before reading: a 4 MB file parses for minutes
            raise LayoutError(
                text_spec,
                f"{size:_} bytes; a layout file may have at most {MAX_LAYOUT_BYTES:_} "
                f"(agvmarl.limits.MAX_LAYOUT_BYTES: {MAX_LAYOUT_CELLS:_} cells and their "
                "line ends)",
            )
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise LayoutError(text_spec, f"cannot read layout file: {exc}") from exc
    return parse_layout(text, name=text_spec)


def generate_layout(
    block_rows: int = 3,
    block_cols: int = 3,
    block_height: int = 2,
    block_width: int = 2,
    stations: int = 2,
    chargers: int = 4,
    empty_fraction: float = 0.15,
    seed: int = 0,
) -> Layout:
    """A Kiva-style warehouse: a grid of shelf blocks separated by one-cell aisles.

    Charging cells line the top row (several rows when there are more chargers than
    columns), picking stations the bottom (``E`` above a ``P`` set in a
    wall row). ``empty_fraction`` of the storage cells (at least one) start without a shelf,
    chosen with ``seed``. Blocks of at least 3 x 3 cells are rejected: their inner cells
    would be enclosed by storage, out of reach of a loaded AGV.

    Returns a validated :class:`Layout` of ``(charger_rows + block_rows*(block_height+1) + 2)
    x (block_cols*(block_width+1)+1)`` cells, ``charger_rows = ceil(chargers / cols)``.
    """
    for label, value, low in (
        ("block_rows", block_rows, 1),
        ("block_cols", block_cols, 1),
        ("block_height", block_height, 1),
        ("block_width", block_width, 1),
        ("stations", stations, 1),
        ("chargers", chargers, 1),
    ):
        if not is_integer(value):
            raise LayoutError("<generated>", f"{label} must be an integer, got {value!r}")
        if value < low:
            raise LayoutError("<generated>", f"{label} must be >= {low}, got {value}")
    if isinstance(empty_fraction, bool) or not isinstance(empty_fraction, int | float):
        raise LayoutError("<generated>", f"empty_fraction must be a number, got {empty_fraction!r}")
    try:
        check_seed(seed)
    except ConfigError as exc:
        raise LayoutError("<generated>", str(exc)) from None
    if not 0.0 <= empty_fraction < 1.0:
        raise LayoutError("<generated>", f"empty_fraction must be in [0, 1), got {empty_fraction}")
    if block_height >= 3 and block_width >= 3:
        raise LayoutError(
            "<generated>",
            f"blocks of {block_height}x{block_width} enclose their inner storage cells (a loaded "
            "AGV could not reach them); make block_height or block_width at most 2",
        )
    cols = block_cols * (block_width + 1) + 1
    # Charger rows (as many as the chargers need), an aisle, blocks + aisles, PSE row, wall row.
    charger_rows = -(-chargers // cols)
    rows = charger_rows + block_rows * (block_height + 1) + 2
    # Checked before building anything, so a typo in a parameter cannot ask for terabytes.
    if rows * cols > MAX_LAYOUT_CELLS:
        raise LayoutError(
            "<generated>", f"{rows} x {cols} cells; at most {MAX_LAYOUT_CELLS} are generated"
        )
    if 2 * stations > cols:
        raise LayoutError("<generated>", f"{stations} stations do not fit in {cols} columns")
    grid = np.full((rows, cols), ".", dtype="<U1")
    for r in range(charger_rows):
        in_row = min(cols, chargers - r * cols)
        start = (cols - in_row) // 2
        grid[r, start : start + in_row] = "C"
    storage = []
    for br in range(block_rows):
        for bc in range(block_cols):
            r0 = charger_rows + 1 + br * (block_height + 1)
            c0 = 1 + bc * (block_width + 1)
            for r in range(r0, r0 + block_height):
                for c in range(c0, c0 + block_width):
                    if r < rows - 2:
                        storage.append((r, c))
    # When the last block row would touch the PSE row, it is cut; keep at least one storage.
    if not storage:
        raise LayoutError("<generated>", "parameters leave no room for storage")
    rng = np.random.default_rng(seed)
    n_empty = max(1, int(round(empty_fraction * len(storage))))
    if n_empty >= len(storage):
        raise LayoutError("<generated>", "parameters leave no shelf in storage")
    empty = set(rng.choice(len(storage), size=n_empty, replace=False).tolist())
    for i, (r, c) in enumerate(storage):
        grid[r, c] = "o" if i in empty else "s"
    grid[rows - 1, :] = "#"
    spacing = cols / stations
    for s in range(stations):
        c = int(spacing * s + spacing / 2)
        grid[rows - 2, c] = "E"
        grid[rows - 1, c] = "P"
    text = "\n".join("".join(row) for row in grid)
    name = (
        f"generated(block_rows={block_rows},block_cols={block_cols},stations={stations},"
        f"chargers={chargers},seed={seed})"
    )
    return parse_layout(text, name=name)
