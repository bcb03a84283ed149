"""A list of dicts to a CSV file, for the benchmark scripts that run as
``python benchmarks/NAME.py`` (this folder is then on ``sys.path``)."""

from __future__ import annotations

import csv
from pathlib import Path


def write_rows(path: Path, rows: list[dict]) -> None:
    """Write ``rows`` (same keys, in order) to ``path`` with a header; say where."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {path}")
