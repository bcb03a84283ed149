"""Sizes are checked before allocating: huge layouts, batches, episodes and episode counts
are refused at once with the estimate and the limit, normal ones accepted."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from agvmarl import limits
from agvmarl.errors import ConfigError, LayoutError
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import WarehouseBatch, memory_estimate
from agvmarl.sim.episodes import RandomPolicy, evaluate
from agvmarl.sim.layout import generate_layout, load_layout, parse_layout


@pytest.fixture(autouse=True)
def _four_gb(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same limit on every machine."""
    monkeypatch.setenv(limits.MEMORY_LIMIT_ENV, "4")


@contextmanager
def quickly(seconds: float = 2.0) -> Iterator[None]:
    start = time.perf_counter()
    yield
    assert time.perf_counter() - start < seconds


def test_a_layout_whose_distance_tables_would_not_fit_is_refused() -> None:
    layout = generate_layout(block_rows=130, block_cols=130)  # 393 x 391, 67,600 shelves
    assert (layout.rows, layout.cols) == (393, 391)
    with quickly(), pytest.raises(limits.MemoryLimitError) as info:
        WarehouseBatch(layout, num_envs=1, state_size=400)
    message = str(info.value)
    assert "393x391" in message and "shortest paths 83.1 GB" in message
    assert "more than the limit of 4 GB (AGVMARL_MEMORY_LIMIT_GB=4)" in message
    assert info.value.estimate > 80e9 and info.value.limit == 4e9


def test_a_batch_of_too_many_environments_is_refused() -> None:
    with quickly(), pytest.raises(limits.MemoryLimitError, match=r"1000000000 warehouse\(s\)"):
        WarehouseBatch("small", num_envs=10**9)


def test_normal_batches_are_accepted_and_estimated_close_to_what_they_allocate() -> None:
    for name, options in (("small", {}), ("large", {"observation": "shortest"})):
        env = WarehouseBatch(name, num_envs=16, **options)
        tables = env.grid._paths.nbytes + env.observer._src.nbytes  # type: ignore[attr-defined]
        tables += sum(d.values.nbytes for d in env.distances.values())
        parts = memory_estimate(env.layout, 16, env.config)
        counted = parts["shortest paths"] + parts["distance planes"]
        counted += parts["observation planes"]
        assert counted == tables
        assert sum(parts.values()) < limits.memory_limit()[0]


def test_absurd_episode_lengths_are_refused_with_the_limit() -> None:
    with pytest.raises(ConfigError, match="max_steps must be at most 10_000_000, got 1_000_000"):
        WarehouseConfig(max_steps=10**12)
    assert WarehouseConfig(max_steps=limits.MAX_STEPS).max_steps == 10**7


def test_absurd_episode_counts_are_refused_before_building_anything() -> None:
    with quickly(), pytest.raises(ConfigError, match="episodes must be at most 100_000, got"):
        evaluate(RandomPolicy(), "small", episodes=10**6)
    with quickly(), pytest.raises(limits.MemoryLimitError, match="limit of 4 GB"):
        evaluate(RandomPolicy(), "large", episodes=10**5, config={"state_size": 100})
    assert len(evaluate(RandomPolicy(), "small", episodes=2, config={"max_steps": 5}).episodes) == 2


def test_a_huge_layout_file_is_refused_before_it_is_read(tmp_path: Path) -> None:
    path = tmp_path / "huge.txt"
    path.write_text(("." * 2000 + "\n") * 2000)  # 4 MB: parsing it took minutes
    with quickly(), pytest.raises(LayoutError, match="4_002_000 bytes; a layout file may have"):
        load_layout(path)


def test_a_layout_of_too_many_cells_is_refused_before_its_cells_are_checked() -> None:
    text = ("." * 1001 + "\n") * 1000
    with quickly(0.5), pytest.raises(LayoutError, match=r"1000 x 1001 cells; a layout may have"):
        parse_layout(text, "wide")
    small = load_layout("small")
    assert parse_layout(small.to_text()).n_cells == small.n_cells


def test_the_memory_limit_comes_from_the_machine_or_the_environment(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert limits.memory_limit() == (4 * 10**9, "AGVMARL_MEMORY_LIMIT_GB=4")
    monkeypatch.setenv(limits.MEMORY_LIMIT_ENV, "0.5")
    assert limits.memory_limit()[0] == 5 * 10**8
    for bad in ("lots", "-1", "0", "nan", "inf"):
        monkeypatch.setenv(limits.MEMORY_LIMIT_ENV, bad)
        with pytest.raises(ConfigError, match="AGVMARL_MEMORY_LIMIT_GB must be a positive"):
            limits.memory_limit()
    monkeypatch.delenv(limits.MEMORY_LIMIT_ENV)
    limit, source = limits.memory_limit()
    assert limit > 0 and source.startswith("80% of the ") and "AGVMARL_MEMORY_LIMIT_GB" in source


def test_bytes_are_written_with_three_digits() -> None:
    assert [limits.format_bytes(n) for n in (999, 1500, 83.14e9, 2.5e15)] == [
        "999 B",
        "1.5 kB",
        "83.1 GB",
        "2.5 PB",
    ]
