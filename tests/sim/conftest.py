"""Shared strategies and fixtures of the simulator tests."""

from __future__ import annotations

import sys
from pathlib import Path

from hypothesis import strategies as st

# The independent checker lives next to the tests.
sys.path.insert(0, str(Path(__file__).parent))

from agvmarl.sim.layout import Layout, generate_layout, load_layout  # noqa: E402


@st.composite
def layouts(draw: st.DrawFn) -> Layout:
    """A built-in layout or a generated one with varied parameters (at most 20 x 20)."""
    if draw(st.booleans()):
        return load_layout(draw(st.sampled_from(["small", "large"])))
    block_rows = draw(st.integers(1, 4))
    block_height = draw(st.integers(1, 3))
    while block_rows * (block_height + 1) + 3 > 20:
        block_rows -= 1
    block_cols = draw(st.integers(1, 5))
    block_width = draw(st.integers(1, 3 if block_height < 3 else 2))  # 3x3 blocks enclose cells
    while block_cols * (block_width + 1) + 1 > 20:
        block_cols -= 1
    cols = block_cols * (block_width + 1) + 1
    if block_rows * block_cols * block_height * block_width < 2:
        block_width += 1  # at least one shelf and one empty slot
        cols = block_cols * (block_width + 1) + 1
    return generate_layout(
        block_rows=block_rows,
        block_cols=block_cols,
        block_height=block_height,
        block_width=block_width,
        stations=draw(st.integers(1, max(1, cols // 2))),
        chargers=draw(st.integers(1, min(cols, 8))),
        empty_fraction=draw(st.sampled_from([0.0, 0.1, 0.3, 0.6])),
        seed=draw(st.integers(0, 1000)),
    )
