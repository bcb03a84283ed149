"""Packaging: the base install runs the simulator, the envs, the planners and their commands
without any extra; a command that needs a missing extra names it in one line; the extras,
the optional modules of the CLI and the CI constraints agree with pyproject.toml."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement  # pytest's own dependency

import agvmarl
from agvmarl import cli
from agvmarl.cli import OPTIONAL_MODULES, main, missing_extra
from agvmarl.errors import AgvmarlError

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _extras() -> dict[str, set[str]]:
    """Each extra's distributions, the extras it names (``agvmarl[a,b]``) expanded."""
    raw = PROJECT["project"]["optional-dependencies"]

    def names(extra: str) -> set[str]:
        out: set[str] = set()
        for line in raw[extra]:
            req = Requirement(line)
            if req.name == "agvmarl":
                for inner in req.extras:
                    out |= names(inner)
            else:
                out.add(req.name)
        return out

    return {extra: names(extra) for extra in raw}


def test_the_cli_knows_every_extras_modules() -> None:
    extras = _extras()
    by_extra: dict[str, set[str]] = {}
    for distribution, extra in OPTIONAL_MODULES.values():
        by_extra.setdefault(extra, set()).add(distribution)
    features = set(extras) - {"all", "dev"}  # the extras a user picks one by one
    assert by_extra == {e: extras[e] for e in features}
    # `all` is every feature an agvmarl command uses: not the benchmark's rware, nor TorchRL
    # (only its wrapper of our envs is tested); dev has every feature.
    assert extras["all"] == set().union(*(extras[e] for e in features - {"bench", "torchrl"}))
    assert extras["torchrl"] <= extras["dev"]
    assert extras["all"] <= extras["dev"]
    base = {Requirement(line).name for line in PROJECT["project"]["dependencies"]}
    assert base == {"numpy", "numba", "gymnasium", "pettingzoo", "pyyaml"}
    assert not base & set().union(*extras.values())


# Distributions CI pins that pyproject.toml does not name, and the declared one needing them.
PINNED_FOR = {"llvmlite": "numba"}


def test_ci_constraints_lie_in_the_declared_ranges() -> None:
    declared = {
        Requirement(line).name: Requirement(line).specifier
        for group in [
            PROJECT["project"]["dependencies"],
            *PROJECT["project"]["optional-dependencies"].values(),
        ]
        for line in group
        if not line.startswith("agvmarl")
    }
    lines = (ROOT / "constraints" / "ci.txt").read_text().splitlines()
    pins = [Requirement(x) for x in lines if x.strip() and not x.startswith("#")]
    assert {"torch", "numba", "llvmlite"} <= {p.name for p in pins}
    for pin in pins:
        if pin.name in PINNED_FOR:  # a dependency's own dependency, pinned with it
            assert PINNED_FOR[pin.name] in declared, pin
            continue
        (version,) = [s.version for s in pin.specifier if s.operator == "=="]
        assert declared[pin.name].contains(version), f"{pin} outside {declared[pin.name]}"
    assert "-c constraints/ci.txt" in (ROOT / "scripts" / "setup.sh").read_text()


def test_metadata_license_version_and_typing_marker() -> None:
    project = PROJECT["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert PROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "agvmarl.__version__"}
    assert re.fullmatch(r"\d+\.\d+\.\d+", agvmarl.__version__)
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert "py.typed" in PROJECT["tool"]["setuptools"]["package-data"]["agvmarl"]
    assert (ROOT / "agvmarl" / "py.typed").is_file()
    # PEP 639 (license expressions, license-files) needs setuptools 77.
    assert PROJECT["build-system"]["requires"] == ["setuptools>=77"]


def test_missing_extra_follows_the_exception_chain() -> None:
    torch = ModuleNotFoundError("No module named 'torch.nn'", name="torch.nn")
    assert missing_extra(torch) == ("torch", "learn")
    wrapped = AgvmarlError("cannot load the policy")
    wrapped.__cause__ = torch
    assert missing_extra(wrapped) == ("torch", "learn")
    try:
        try:
            raise ModuleNotFoundError("No module named 'PIL'", name="PIL")
        except ImportError:
            raise RuntimeError("drawing failed") from None  # context kept, cause suppressed
    except RuntimeError as exc:
        assert missing_extra(exc) is None  # `from None`: the user was not meant to see it
    try:
        try:
            raise ModuleNotFoundError("No module named 'matplotlib'", name="matplotlib")
        except ImportError:
            raise RuntimeError("plotting failed")  # noqa: B904  (implicit context)
    except RuntimeError as exc:
        assert missing_extra(exc) == ("matplotlib", "experiments")
    assert missing_extra(ModuleNotFoundError("No module named 'numpy'", name="numpy")) is None
    assert missing_extra(ValueError("x")) is None


def _main_raising(monkeypatch: pytest.MonkeyPatch, exc: Exception) -> int:
    """``agvmarl.cli.main`` with a command whose handler raises ``exc``."""

    def handler(args: argparse.Namespace) -> int:
        raise exc

    parser = argparse.ArgumentParser()
    parser.set_defaults(func=handler)
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    return main([])


def test_a_missing_extra_is_one_line_naming_it(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _main_raising(monkeypatch, ModuleNotFoundError("no ray", name="ray")) == 2
    assert capsys.readouterr().err == (
        "agvmarl: error: this command needs ray, which is not installed: "
        "pip install 'agvmarl[ray]'\n"
    )
    wrapped = AgvmarlError("run/x: loading its policy needs torch")
    wrapped.__cause__ = ModuleNotFoundError("no torch", name="torch")
    assert _main_raising(monkeypatch, wrapped) == 2
    assert capsys.readouterr().err == (
        "agvmarl: error: run/x: loading its policy needs torch; "
        "pip install 'agvmarl[learn]' installs it\n"
    )


def test_a_missing_base_module_stays_a_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    # Not an extra: a broken install or a bug, which the traceback helps to find.
    with pytest.raises(ModuleNotFoundError, match="numpy"):
        _main_raising(monkeypatch, ModuleNotFoundError("No module named 'numpy'", name="numpy"))


# A child Python in which every optional module fails to import, as in a base install.
BLOCKER = """
import importlib.abc, sys
BLOCKED = set(sys.argv[1].split(","))

class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, Blocker())
"""

CHECKS = """
import contextlib, io, json
import agvmarl, agvmarl.sim.core, agvmarl.pettingzoo_env, agvmarl.planners, agvmarl.gym_env
import gymnasium
from agvmarl.cli import main

env = gymnasium.make("agvmarl/small-v0", max_steps=3)
env.reset(seed=0)
steps = [env.step([0] * 8)[3] for _ in range(3)]
pz = agvmarl.parallel_env("small", max_steps=2)
pz.reset(seed=0)
pz.step({a: 0 for a in pz.agents})

out = {"gym": steps}
for name, argv in COMMANDS.items():
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        rc = main(argv)
    out[name] = [rc, stdout.getvalue(), stderr.getvalue()]
out["loaded"] = sorted(m for m in BLOCKED if m in sys.modules)
print(json.dumps(out))
"""


def test_the_base_install_runs_without_any_extra(tmp_path: Path) -> None:
    commands = {
        "simulate": ["simulate", "--episodes", "1", "--json"],
        "baseline": ["baseline", "--planner", "pibt", "--episodes", "1", "--json"],
        "bound": ["bound", "--layout", "small"],
        "layout": ["layout", "show", "small"],
        "train": ["train", "--algo", "iql", "--preset", "quick", "--out", str(tmp_path / "t")],
        "plot": ["plot", str(ROOT / "docs" / "results"), "--out", str(tmp_path / "p")],
    }
    code = BLOCKER + f"COMMANDS = {commands!r}\n" + CHECKS
    blocked = ",".join(OPTIONAL_MODULES)
    proc = subprocess.run(
        [sys.executable, "-c", code, blocked],
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.splitlines()[-1])
    assert out["gym"] == [False, False, True]
    for name in ("simulate", "baseline", "bound", "layout"):
        rc, stdout, stderr = out[name]
        assert (rc, stderr) == (0, ""), (name, stderr)
    assert json.loads(out["simulate"][1]) and json.loads(out["baseline"][1])
    for name, extra, module in (("train", "learn", "torch"), ("plot", "experiments", "matplotlib")):
        rc, stdout, stderr = out[name]
        assert rc == 2
        assert stderr == (
            f"agvmarl: error: this command needs {module}, which is not installed: "
            f"pip install 'agvmarl[{extra}]'\n"
        )
    assert out["loaded"] == []
    assert not (tmp_path / "t").exists()  # nothing half-written
