"""Typed config, presets as data, and one-line errors from the CLI."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest
import yaml

from agvmarl.cli import main
from agvmarl.config import format_value, to_mapping
from agvmarl.errors import ConfigError
from agvmarl.learn.config import (
    ALGOS,
    RUN_PRESETS,
    TrainConfig,
    algo_preset,
    preset_names,
    resolve_config,
)
from agvmarl.learn.mixers import MIXERS
from agvmarl.rundir import config_text
from agvmarl.sim.config import WarehouseConfig


def test_defaults_follow_spec() -> None:
    cfg = TrainConfig()
    assert (cfg.algo, cfg.mixer, cfg.w_global, cfg.w_local) == ("qmix-local", "qmix", 1.0, 1.0)
    assert (cfg.eval_every, cfg.eval_episodes) == (10, 5)
    assert cfg.double_q


def test_presets_are_data() -> None:
    algos, runs = preset_names()
    q_family = {"iql", "vdn", "vdn-local", "qmix", "qmix-local"}
    ppo = {"ippo", "mappo", "mappo-local", "mappo-local-relative", "bc-ppo", "dagger-ppo"}
    ppo |= {"dagger-ppo-leaders", "dagger-ppo-loads"}
    assert set(algos) == q_family | ppo
    assert {"quick", "paper"} <= set(runs)
    for name in q_family:
        assert set(algo_preset(name)) <= {"mixer", "w_global", "w_local"}
    for name in set(algos) - q_family:
        assert algo_preset(name)["family"] in ("ppo", "bc-ppo")
    relative = resolve_config("mappo-local-relative")
    assert relative.env == {"observation": "relative"} and relative.w_local == 1.0
    loads = algo_preset("dagger-ppo-loads")
    assert loads["env"] == {"observation": "loads", "agent_order": "leaders-oldest"}
    assert (
        loads["eval_unstick_after"] == 2 == algo_preset("dagger-ppo-leaders")["eval_unstick_after"]
    )
    presets_dir = Path(__file__).parents[2] / "agvmarl" / "presets"
    data = yaml.safe_load((presets_dir / "iql.yaml").read_text())
    assert data == {"mixer": "none", "w_global": 0.0, "w_local": 1.0}


def test_resolution_order_and_dotted_keys() -> None:
    cfg = resolve_config("iql", preset="quick", overrides={"lr": 0.01, "env.pick_steps": 5})
    assert cfg.algo == "iql" and cfg.mixer == "none" and cfg.lr == 0.01
    assert cfg.env == {"pick_steps": 5}
    assert resolve_config(overrides={"algo": "vdn", "preset": "quick"}).mixer == "vdn"


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"learning_rate": 0.1}, "unknown config key learning_rate"),
        ({"lr": "fast"}, "lr: expected a number"),
        ({"lr": -1.0}, "lr must be > 0"),
        ({"mixer": "attention"}, "mixer"),
        ({"batch_size": 0}, "batch_size must be >= 1"),
        ({"mixer": "none"}, "mixer=none"),
        ({"double_q": "yes"}, "double_q: expected true or false"),
    ],
)
def test_bad_keys_and_values_are_named(overrides: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        resolve_config("qmix-local", overrides=overrides)


def test_unknown_algo_and_preset() -> None:
    with pytest.raises(ConfigError, match="unknown algo 'qmax'.*qmix-local"):
        resolve_config("qmax")
    with pytest.raises(ConfigError, match="unknown preset 'slow'"):
        resolve_config("qmix", preset="slow")


def _cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(args)
    err = capsys.readouterr().err.strip()
    return code, err


BAD_TRAIN_ARGS = [
    (["--algo", "qmax"], "unknown algo 'qmax'"),
    (["--set", "lr_x=1"], "unknown config key lr_x"),
    (["--set", "lr"], "not of the form key=value"),
    (["--set", "env.pick_stepz=3"], "env.pick_stepz"),
    (["--layout", "nowhere.txt"], "nowhere.txt"),
]


@pytest.mark.parametrize(("args", "message"), BAD_TRAIN_ARGS)
def test_cli_train_errors_are_one_line(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = _cli(["train", "--out", str(tmp_path / "r"), "--no-progress", *args], capsys)
    assert code == 2
    assert err.startswith("agvmarl: error:") and message in err and "\n" not in err


def test_algos_registry_is_the_algorithm_presets() -> None:
    assert list(ALGOS) == preset_names()[0] and list(RUN_PRESETS) == preset_names()[1]
    assert ALGOS["qmix-local"] == {"mixer": "qmix", "w_global": 1.0, "w_local": 1.0}
    algo_preset("iql")["mixer"] = "qmix"  # a copy: the registry keeps its keys
    assert ALGOS["iql"]["mixer"] == "none"


def test_every_config_key_has_a_doc_and_list_defaults_are_not_shared() -> None:
    for f in dataclasses.fields(TrainConfig):
        assert f.metadata.get("doc", "").strip(), f"{f.name} has no doc"
    assert TrainConfig().obs_channels == [16]
    assert TrainConfig().obs_channels is not TrainConfig().obs_channels


def _train_help(capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as stop:
        main(["train", "--help"])
    assert stop.value.code == 0
    return capsys.readouterr().out


def test_train_help_lists_every_key_with_its_default_and_doc(
    capsys: pytest.CaptureFixture[str],
) -> None:
    text = _train_help(capsys)
    for f in dataclasses.fields(TrainConfig):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        doc_start = f.metadata["doc"].split()[0]
        line = rf"^  {f.name} +{re.escape(format_value(default))} +{re.escape(doc_start)}"
        assert re.search(line, text, re.M), f"{f.name} missing from train --help"
    for f in dataclasses.fields(WarehouseConfig):  # docs where the simulator gives them
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        assert re.search(rf"^  env\.{f.name} +{re.escape(format_value(default))}", text, re.M)
    for name in [*ALGOS, *RUN_PRESETS]:
        assert re.search(rf"^  {re.escape(name)} +\S+=", text, re.M), name
    assert f"mixers (--set mixer=NAME): {', '.join(MIXERS)}" in text


@pytest.mark.parametrize(
    ("args", "algo", "preset", "overrides"),
    [
        ([], None, None, {}),
        (
            ["--algo", "iql", "--preset", "quick", "--set", "lr=1e-3", "--set", "env.pick_steps=5"],
            "iql",
            "quick",
            {"lr": 1e-3, "env.pick_steps": 5},
        ),
        (
            ["--algo", "vdn", "--layout", "large", "--seed", "7", "--device", "cpu"],
            "vdn",
            None,
            {"layout": "large", "seed": 7, "device": "cpu"},
        ),
    ],
)
def test_print_config_prints_the_resolved_config_and_writes_nothing(
    args: list[str],
    algo: str | None,
    preset: str | None,
    overrides: dict,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["train", *args, "--print-config"]) == 0
    out = capsys.readouterr().out
    cfg = resolve_config(algo, preset=preset, overrides=overrides)
    assert out == config_text(to_mapping(cfg))  # the text a run's config.yaml gets
    assert resolve_config(base=yaml.safe_load(out)) == cfg
    assert list(tmp_path.iterdir()) == []  # no run directory, no file


@pytest.mark.parametrize(("args", "message"), BAD_TRAIN_ARGS)
def test_print_config_errors_are_one_line(
    args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, err = _cli(["train", "--print-config", *args], capsys)
    assert code == 2 and capsys.readouterr().out == ""
    assert err.startswith("agvmarl: error:") and message in err and "\n" not in err


def test_train_needs_out_unless_it_prints_the_config(capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _cli(["train", "--no-progress"], capsys)
    assert code == 2 and "--out DIR is required" in err and "\n" not in err
    code, err = _cli(["train", "--resume", "--print-config"], capsys)
    assert code == 2 and "--resume needs --out" in err


def test_cli_checkpoint_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _cli(["eval", str(tmp_path)], capsys)
    assert code == 2 and "no checkpoint" in err and "\n" not in err
    code, err = _cli(["train", "--out", str(tmp_path), "--resume", "--no-progress"], capsys)
    assert code == 2 and "no run to resume" in err
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "model.pt").write_bytes(b"not a checkpoint")
    code, err = _cli(["eval", str(tmp_path)], capsys)
    assert code == 2 and "corrupted" in err and "\n" not in err


def test_help_does_not_import_torch() -> None:
    import subprocess
    import sys

    code = (
        "import sys, agvmarl.cli; agvmarl.cli.build_parser(); import agvmarl; "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_cli_train_then_eval_per_episode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    from .conftest import TINY

    sets = [f"--set={k}={json.dumps(v)}" for k, v in TINY.items() if k != "env"]
    out = tmp_path / "run"
    code = main(
        [
            "train",
            "--algo",
            "vdn",
            "--out",
            str(out),
            "--no-progress",
            "--set",
            "env.max_steps=20",
            *sets,
        ]
    )
    text = capsys.readouterr().out
    assert code == 0 and "finished: vdn on small" in text and str(out) in text
    assert "deliveries" in text
    assert main(["eval", str(out), "--episodes", "3", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert len(doc["episodes"]) == 3 and doc["algo"] == "vdn"
    assert set(doc["mean"]) >= {"episode_reward", "deliveries", "avg_path_length"}
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    assert "mean" in capsys.readouterr().out
    # Transfer: the same network on another layout and episode length.
    assert main(["eval", str(out), "--episodes", "2", "--layout", "large", "--json"]) == 0
    moved = json.loads(capsys.readouterr().out)
    assert (moved["layout"], moved["trained_on"]) == ("large", "small")
    assert len(moved["episodes"]) == 2 and moved["mean"]["collisions"] == 0
    # Naming its own layout and options changes nothing: the same seeded episodes.
    assert main(["eval", str(out), "--episodes", "3", "--json", "--layout", "small"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == doc["episodes"]
    assert main(["eval", str(out), "--episodes", "3", "--json", "--set", "env.max_steps=20"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == doc["episodes"]
    assert main(["eval", str(out), "--set", "lr=1e-3"]) == 2
    assert "eval takes warehouse options only (env.KEY=VALUE)" in capsys.readouterr().err
    assert main(["eval", str(out), "--layout", "nowhere"]) == 2
    assert "nowhere" in capsys.readouterr().err
