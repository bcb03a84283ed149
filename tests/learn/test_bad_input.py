"""Bad input to the learner commands: one-line errors that name the problem, no silent changes."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from agvmarl.cli import main
from agvmarl.errors import ConfigError
from agvmarl.learn.api import train
from agvmarl.learn.config import TrainConfig, resolve_config

from .conftest import TINY


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny IQL run (8 training steps) with its model.pt and last.pt."""
    out = tmp_path_factory.mktemp("bad_input") / "run"
    train("small", "iql", dict(TINY), out=out)
    return out


def _error(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    code = main(args)
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("agvmarl: error:") and "\n" not in err, err
    return err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--seed", "3"], "seed 0 -> 3"),
        (["--set", "gamma=0.5"], "gamma 0.99 -> 0.5"),  # lr may change (RESUME_MAY_CHANGE)
        (["--set", "env.pick_steps=5"], "env.pick_steps"),
    ],
)
def test_resume_refuses_to_change_what_a_run_learns(
    run_dir: Path, args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    before = (run_dir / "config.yaml").read_text()
    err = _error(["train", "--out", str(run_dir), "--resume", "--no-progress", *args], capsys)
    assert "--resume keeps the run's config" in err and message in err
    assert (run_dir / "config.yaml").read_text() == before  # nothing rewritten


def test_resume_may_train_longer_with_the_same_options(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    train("small", "qmix-local", {**TINY, "w_local": 0.5}, out=out)
    # The sweep resumes with every option it started with; total_steps may grow.
    code = main(
        ["train", "--out", str(out), "--resume", "--no-progress", "--algo", "qmix-local"]
        + ["--set", "total_steps=10"]
    )
    assert code == 0, capsys.readouterr().err
    config = yaml.safe_load((out / "config.yaml").read_text())
    assert config["total_steps"] == 10
    assert config["w_local"] == 0.5  # the algo preset (w_local 1) does not undo the run's --set


def test_a_resumed_config_keeps_its_own_values_over_the_algo_preset() -> None:
    base = {"algo": "qmix-local", "w_local": 0.5, "lr": 0.01}
    cfg = resolve_config(base=base)
    assert (cfg.w_local, cfg.lr, cfg.mixer) == (0.5, 0.01, "qmix")


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"buffer_size": 10}, "learning_starts \\(16\\) must be <= buffer_size \\(10\\)"),
        ({"device": "cudaa"}, "device must be cpu, cuda, cuda:N or mps .*; got 'cudaa'"),
        ({"seed": -1}, "seed must be in 0"),
        ({"seed": 2**31}, "seed must be in 0"),
    ],
)
def test_learner_options_that_could_never_work(overrides: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        resolve_config("iql", overrides=overrides)


def test_a_bad_device_is_not_blamed_on_the_checkpoint(
    run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _error(["eval", str(run_dir), "--device", "foo"], capsys)
    assert "device must be" in err and "checkpoint" not in err
    if not torch.cuda.is_available():
        err = _error(["eval", str(run_dir), "--device", "cuda:1"], capsys)
        assert "finds no CUDA GPU" in err


def test_eval_refuses_a_negative_unstick_after(
    run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _error(["eval", str(run_dir), "--episodes", "1", "--unstick-after", "-2"], capsys)
    assert "unstick_after must be an integer >= 0, got -2" in err


def test_eval_with_another_view_size_is_refused(
    run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _error(["eval", str(run_dir), "--episodes", "1", "--set", "env.view_size=5"], capsys)
    assert "trained on observations of shape (2, 9, 9)" in err and "(2, 5, 5)" in err


def test_a_model_without_its_network_is_named(
    run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = tmp_path / "run"
    (broken / "checkpoints").mkdir(parents=True)
    (broken / "config.yaml").write_text((run_dir / "config.yaml").read_text())
    model = torch.load(run_dir / "checkpoints" / "model.pt", weights_only=True)
    del model["agent"]
    torch.save(model, broken / "checkpoints" / "model.pt")
    err = _error(["eval", str(broken), "--episodes", "1"], capsys)
    assert "incomplete model checkpoint (no 'agent' entry)" in err
    model = torch.load(run_dir / "checkpoints" / "model.pt", weights_only=True)
    model["shapes"]["n_agents"] = "eight"
    torch.save(model, broken / "checkpoints" / "model.pt")
    assert "unusable model checkpoint" in _error(["eval", str(broken)], capsys)
    # An edited algorithm name is not taken as the run's label.
    model = torch.load(run_dir / "checkpoints" / "model.pt", weights_only=True)
    model["config"]["algo"] = "sarsa"
    torch.save(model, broken / "checkpoints" / "model.pt")
    err = _error(["eval", str(broken), "--episodes", "1"], capsys)
    assert "unusable model checkpoint (unknown algo 'sarsa'; known algos: " in err
    assert "iql," in err


@pytest.mark.parametrize(
    ("algo", "mixer", "fits"),
    [("iql", "qmix", "qmix-local or qmix"), ("qmix", "vdn", "vdn-local or vdn")],
)
def test_a_mixer_that_is_not_the_algos_is_refused(
    algo: str, mixer: str, fits: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r"
    err = _error(["train", "--algo", algo, "--set", f"mixer={mixer}", "--out", str(out)], capsys)
    assert f"algo {algo} trains mixer=" in err and f"use --algo {fits}" in err
    assert not out.exists()
    # Loss weights are ablations and stay allowed.
    assert resolve_config("qmix", overrides={"w_local": 0.5}).w_local == 0.5


def test_train_seed_is_checked_by_the_parser(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["train", "--out", str(tmp_path / "r"), "--seed", "-1"])
    assert stop.value.code == 2 and "argument --seed" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_eval_says_why_there_is_nothing_to_load(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert "no such run directory" in _error(["eval", str(tmp_path / "nosuch")], capsys)
    planner = tmp_path / "planner"
    planner.mkdir()
    (planner / "config.yaml").write_text("planner: greedy\nlayout: small\nseed: 0\n")
    assert "a planner run" in _error(["eval", str(planner)], capsys)
    collected = tmp_path / "collected"
    collected.mkdir()
    (collected / "config.yaml").write_text("algo: iql\nlayout: small\nseed: 0\n")
    assert "a collected copy" in _error(["eval", str(collected)], capsys)


def test_cpu_and_mps_take_an_index_like_cuda() -> None:
    assert resolve_config("iql", overrides={"device": "cpu:0"}).device == "cpu:0"


def test_scientific_notation_on_the_command_line_is_a_number() -> None:
    from agvmarl.config import parse_override

    assert parse_override("lr=1e-3") == ("lr", 0.001)  # YAML 1.1 alone reads a string
    assert resolve_config("iql", overrides=dict([parse_override("lr=1e-3")])).lr == 0.001


def test_resume_with_algo_on_an_empty_config_says_it_is_empty(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "config.yaml").write_text("")
    err = _error(["train", "--algo", "iql", "--out", str(tmp_path), "--resume"], capsys)
    assert "config.yaml: empty" in err


def test_the_sweeps_own_resume_command_is_accepted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    out = tmp_path / "run"
    sets = [f"--set={k}={json.dumps(v)}" for k, v in TINY.items() if k != "env"]
    argv = ["train", "--algo", "qmix", "--layout", "small", "--seed", "3", "--preset", "quick"]
    argv += [*sets, "--set", "env.max_steps=20", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    capsys.readouterr()
    assert main([*argv, "--resume"]) == 0, capsys.readouterr().err


def test_train_refuses_what_it_cannot_honour_before_any_work(tmp_path: Path) -> None:
    out = tmp_path / "r"
    with pytest.raises(ConfigError, match="layout 'small' as an argument but 'large' in config"):
        train("small", config={**TINY, "layout": "large"}, out=out)
    with pytest.raises(ConfigError, match="algo 'iql' as an argument but 'vdn' in config"):
        train("small", "iql", {**TINY, "algo": "vdn"}, out=out)
    with pytest.raises(ConfigError, match="config must be a mapping .* preset="):
        train("small", config="quick", out=out)  # type: ignore[arg-type]
    # A TrainConfig built by hand is checked like any other.
    with pytest.raises(ConfigError, match="total_steps must be >= 1"):
        train("small", config=TrainConfig(total_steps=-3), out=out)
    with pytest.raises(ConfigError, match="preset applies to config keys"):
        train("small", config=TrainConfig(), preset="quick", out=out)
    with pytest.raises(ConfigError, match="algo 'vdn' as an argument but 'iql' in config"):
        train("small", "vdn", TrainConfig(algo="iql", mixer="none", w_global=0.0), out=out)
    file = tmp_path / "a-file"
    file.write_text("x")
    with pytest.raises(ConfigError, match="is a file, not a run directory"):
        train("small", config=dict(TINY), out=file)
    assert not out.exists()


def test_a_config_layout_alone_chooses_the_layout(tmp_path: Path) -> None:
    cfg = resolve_config("iql", overrides={**TINY, "layout": "large"})
    assert cfg.layout == "large"  # what train(config={"layout": "large"}) now trains on


def test_evaluate_and_policies_check_their_arguments(run_dir: Path) -> None:
    from agvmarl.learn.api import load_run
    from agvmarl.learn.policy import load_learned_policy
    from agvmarl.sim.config import WarehouseConfig
    from agvmarl.sim.episodes import evaluate

    run = load_run(run_dir)
    for bad in (0, 1.5, "2", True):
        with pytest.raises(ConfigError, match="episodes must be a positive integer"):
            run.evaluate(episodes=bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="seed must be"):
        run.evaluate(episodes=1, seed=1.5)  # type: ignore[arg-type]
    policy = load_learned_policy(run_dir)
    with pytest.raises(ConfigError, match=r"observations of shape \(2, 9, 9\).*\(2, 5, 5\)"):
        evaluate(policy, "small", 1, config=WarehouseConfig(view_size=5, max_steps=3))
    with pytest.raises(ConfigError, match="policy must have reset"):
        evaluate("greedy", "small", 1)  # type: ignore[arg-type]
