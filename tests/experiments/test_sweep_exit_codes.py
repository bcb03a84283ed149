"""How a sweep reads its runs' exit codes: a run stopped by a signal exits 130 or 143 and
is an interrupted run, not a failed one; any other non-zero code is a failure."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from agvmarl.errors import AgvmarlError
from agvmarl.experiments import sweep
from agvmarl.rundir import INTERRUPTED_EXIT_CODES, LOCK_FD_ENV


@pytest.fixture
def fake_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> sweep.RunSpec:
    """A spec whose "agvmarl" writes status.json's $STATE and exits with $CODE."""
    script = tmp_path / "fake-python"
    script.write_text(
        "#!/bin/sh\n"
        f'[ -n "${LOCK_FD_ENV}" ] || exit 99\n'  # the sweep hands its lock down
        'printf \'{"state": "%s"}\' "$STATE" > "$RUN/status.json"\n'
        'exit "$CODE"\n'
    )
    script.chmod(0o755)
    run = tmp_path / "run"
    monkeypatch.setattr(sys, "executable", str(script))
    monkeypatch.setenv("RUN", str(run))
    return sweep.RunSpec("planner:pibt", "small", 0, str(run))


@pytest.mark.parametrize("code", INTERRUPTED_EXIT_CODES)
def test_a_run_stopped_by_a_signal_is_interrupted_not_failed(
    fake_run: sweep.RunSpec, monkeypatch: pytest.MonkeyPatch, code: int
) -> None:
    monkeypatch.setenv("STATE", "interrupted")
    monkeypatch.setenv("CODE", str(code))
    assert sweep.run_one(fake_run) == "interrupted"
    report = sweep.run_sweep([fake_run], sweep.run_one, log=None)
    assert report.ran == [(report.ran[0][0], "interrupted")] and report.failed == []
    assert not report.ok  # an interrupted run is not a finished one


@pytest.mark.parametrize(("code", "state"), [(143, "finished"), (2, "failed"), (1, "running")])
def test_any_other_exit_code_is_a_failure(
    fake_run: sweep.RunSpec, monkeypatch: pytest.MonkeyPatch, code: int, state: str
) -> None:
    monkeypatch.setenv("STATE", state)
    monkeypatch.setenv("CODE", str(code))
    with pytest.raises(AgvmarlError, match=f"exited with {code}"):
        sweep.run_one(fake_run)
