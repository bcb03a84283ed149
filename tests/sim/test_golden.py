"""Behaviour is unchanged by refactors: recorded trajectories and CLI outputs still match.

The digests in tests/golden/ were recorded at commit a0fc242, before the simulator was split
into modules (issue 13). A digest covers every step's observations, state, state mask,
sequential masks, actions, rewards and ground truth (tests/golden/trajectories.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
sys.path.insert(0, str(GOLDEN))

import trajectories  # noqa: E402


@pytest.mark.parametrize("case", trajectories.CASES, ids=[c[0] for c in trajectories.CASES])
def test_trajectory_digest_unchanged(case):
    recorded = json.loads(trajectories.GOLDEN.read_text())
    assert trajectories.digest(*case[1:]) == recorded[case[0]]


@pytest.mark.parametrize(
    "argv, name",
    [
        (["simulate", "--layout", "small", "--episodes", "3", "--seed", "7"], "simulate_small"),
        (["simulate", "--layout", "large", "--episodes", "3", "--seed", "7"], "simulate_large"),
        (
            [
                "baseline",
                "--planner",
                "pibt",
                "--layout",
                "small",
                "--episodes",
                "2",
                "--seed",
                "3",
            ],
            "baseline_pibt_small",
        ),
        (
            [
                "baseline",
                "--planner",
                "pibt",
                "--layout",
                "large",
                "--episodes",
                "2",
                "--seed",
                "3",
            ],
            "baseline_pibt_large",
        ),
    ],
)
def test_cli_json_unchanged(argv, name):
    out = subprocess.run(
        [sys.executable, "-m", "agvmarl.cli", *argv, "--json"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    got, recorded = json.loads(out), json.loads((GOLDEN / f"{name}.json").read_text())
    for measured in ("wall_time_s",):  # timings differ run to run
        got.pop(measured, None)
        recorded.pop(measured, None)
    assert got == recorded
