"""`agvmarl train` refuses broken run directories with one line, before building anything."""

from __future__ import annotations

from pathlib import Path

import pytest

from agvmarl.cli import main


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{{{\n", "not valid YAML"),
        ("- a list\n", "expected a mapping"),
        ("", "config.yaml: empty"),
        ("algo: iql\nbogus: 1\n", "config.yaml: unknown config key bogus"),
    ],
)
def test_resume_with_a_broken_config(tmp_path: Path, capsys, text: str, message: str) -> None:
    (tmp_path / "config.yaml").write_text(text)
    assert main(["train", "--out", str(tmp_path), "--resume"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_out_that_is_a_file(tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out in (blocker, blocker / "run"):
        assert main(["train", "--algo", "iql", "--out", str(out)]) == 2
        assert "not a directory" in capsys.readouterr().err
