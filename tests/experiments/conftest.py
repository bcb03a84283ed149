"""Fixtures: synthetic run directories in the run-directory contract (docs/ARCHITECTURE.md)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import yaml

from agvmarl.experiments.synthetic import make_results

COLUMNS = [
    "training_step",
    "env_steps",
    "wall_time_s",
    "episode_reward",
    "deliveries",
    "avg_path_length",
    "path_optimality",
    "idle_fraction",
    "overridden_actions",
    "collisions",
]


def write_run(run_dir: Path, config: dict, rows: list[dict], state: str = "finished") -> Path:
    """A hand-made run directory: config.yaml, metrics.csv (missing columns empty), status."""
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(config))
    with (run_dir / "metrics.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({c: row.get(c, "") for c in COLUMNS})
    (run_dir / "status.json").write_text(json.dumps({"state": state}))
    return run_dir


@pytest.fixture(scope="session")
def results_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Synthetic results: 2 layouts × (3 learners + 1 planner) × 3 seeds, 11 evals each."""
    root = tmp_path_factory.mktemp("results")
    return make_results(
        root,
        ["qmix-local", "vdn", "iql", "planner:pibt"],
        ["small", "large"],
        3,
        total_steps=500,
        eval_every=50,
    )


def interrupt_transfer_at(monkeypatch: pytest.MonkeyPatch, call: int) -> None:
    """Make transfer's ``call``-th episode batch raise KeyboardInterrupt (a Ctrl-C there);
    ``monkeypatch.undo()`` or a new setattr puts the real one back."""
    from agvmarl.experiments import transfer

    real, calls = transfer.evaluate, []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == call:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(transfer, "evaluate", interrupted)
