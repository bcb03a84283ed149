"""The randomized invariant corpus (corpus.py): a small run in CI, 10⁶ agent-steps as a
``slow`` test (``pytest -m slow tests/sim/test_invariant_corpus.py``), and proof that it
reports a broken invariant."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
from corpus import LAYOUT_KINDS, OPTION_SETS, ORDERS, POLICY_WEIGHTS, draw_case, run_corpus

from agvmarl.sim.core import WarehouseBatch

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "invariant_corpus.py"


def _script():
    spec = importlib.util.spec_from_file_location("invariant_corpus_script", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _check(report, agent_steps: int) -> None:
    assert report.violations == []
    assert report.agent_steps >= agent_steps
    assert set(report.by_kind) == set(LAYOUT_KINDS)  # small, large and generated all ran
    assert report.deliveries > 0, "no shelf reached a station: the task cycle went unchecked"
    assert report.overridden > 0, "no raw action was overridden: nothing pushed AGVs together"


def test_a_small_corpus_keeps_every_invariant():
    report = run_corpus(20_000, seed=0)
    _check(report, 20_000)
    assert set(report.by_orders) == set(ORDERS)


@pytest.mark.slow
def test_a_million_agent_steps_keep_every_invariant():
    report = run_corpus(1_000_000, seed=0)
    _check(report, 1_000_000)
    # Every option set, policy and order mode had its turn.
    assert set(report.by_options) == set(OPTION_SETS)
    assert set(report.by_policy) == set(POLICY_WEIGHTS)
    assert set(report.by_orders) == set(ORDERS)
    assert len(report.generated_shapes) >= 20


def test_cases_are_drawn_the_same_every_time():
    assert [draw_case(3, i) for i in range(12)] == [draw_case(3, i) for i in range(12)]
    assert draw_case(3, 5) != draw_case(4, 5)
    assert [draw_case(0, i).kind for i in range(6)] == list(LAYOUT_KINDS) * 2


def test_a_broken_invariant_is_reported_and_fails_the_command(monkeypatch, capsys):
    step = WarehouseBatch.step

    def turning_step(self, actions, order=None):  # headings turn without a move (SPEC §3)
        result = step(self, actions, order)
        if int(self.t[0]) == 3:
            self.heading[:] = (self.heading + 1) % 4
        return result

    monkeypatch.setattr(WarehouseBatch, "step", turning_step)
    report = run_corpus(5_000, seed=0, max_violations=3)
    assert len(report.violations) == 3 and report.agent_steps == 0
    assert all(v.startswith(f"case {i}: ") for i, v in enumerate(report.violations))
    # Named with the check that failed and the step before it (t=2 -> t=3).
    assert all("t=2: agv 0" in v and "simcheck.py:" in v for v in report.violations)
    assert _script().main(["--agent-steps", "1000", "--max-violations", "1"]) == 1
    out = capsys.readouterr().out
    assert "violations: 1\n  case 0: " in out


def test_one_case_runs_again_alone():
    report = run_corpus(10**9, seed=0, only=4)  # the budget is not what stops it
    assert report.cases == 1 and report.violations == []
    case = draw_case(0, 4)  # a whole episode of every environment of its batch
    assert report.agent_steps > 0 and report.agent_steps % (case.num_envs * case.steps) == 0


def test_the_command_prints_what_it_checked():
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--agent-steps", "300", "--seed", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = dict(line.split(": ", 1) for line in proc.stdout.splitlines() if ": " in line)
    assert int(lines["agent-steps checked"].split()[0].replace(",", "")) >= 300
    assert lines["violations"] == "0" and float(lines["seconds"].split()[0]) > 0
    assert "layouts" in lines
    proc = subprocess.run(
        [sys.executable, "-O", str(SCRIPT), "--agent-steps", "1"], capture_output=True, text=True
    )
    assert proc.returncode == 2 and "drops the checks" in proc.stderr
