"""The command lines a sweep runs: built by the layer that owns each command, read back by
that command's own parser, and the same as before the builders existed."""

import pytest

from agvmarl.cli import build_parser
from agvmarl.errors import ConfigError
from agvmarl.experiments import sweep
from agvmarl.experiments.runs import PAPER_LEARNERS
from agvmarl.learn.cli import train_argv
from agvmarl.learn.config import preset_names
from agvmarl.planners import PLANNERS
from agvmarl.planners.cli import baseline_argv


@pytest.mark.parametrize(
    ("kwargs", "preset", "overrides", "resume", "progress"),
    [
        ({"algo": "qmix", "layout": "small", "seed": 3}, "quick", ["lr=0.1"], True, False),
        ({"algo": "iql", "layout": "large", "seed": 0}, None, [], False, True),
        (
            {"algo": "qmix-local", "layout": "layouts/x.yaml", "seed": 2**31 - 1},
            "paper",
            ["env.pick_steps=3", "obs_channels=[4, 8]", "lr=1e-3"],
            False,
            False,
        ),
    ],
)
def test_train_argv_parses_back_to_its_values(
    tmp_path, kwargs, preset, overrides, resume, progress
):
    out = tmp_path / "run dir"  # a space: one argv item, not two
    argv = train_argv(
        **kwargs, out=out, preset=preset, overrides=overrides, resume=resume, progress=progress
    )
    args = build_parser().parse_args(argv)
    assert args.command == "train"
    assert (args.algo, args.layout, args.seed) == (kwargs["algo"], kwargs["layout"], kwargs["seed"])
    assert args.out == str(out) and args.preset == preset and args.overrides == overrides
    assert args.resume is resume and args.no_progress is not progress
    assert args.device is None  # left to the config


@pytest.mark.parametrize(
    ("planner", "out", "episodes", "overrides", "options"),
    [
        ("pibt", "OUT", None, ["max_steps=50"], []),
        ("whca", None, 7, ["pick_steps=5", "env.n_agents=4"], ["window=4"]),
        ("greedy", "OUT", 1, [], ["patience=2", "seed=9"]),
    ],
)
def test_baseline_argv_parses_back_to_its_values(
    tmp_path, planner, out, episodes, overrides, options
):
    out = None if out is None else tmp_path / out
    argv = baseline_argv(planner, "large", 5, out, episodes, overrides, options)
    args = build_parser().parse_args(argv)
    assert args.command == "baseline"
    assert (args.planner, args.layout, args.seed) == (planner, "large", 5)
    assert args.out == (None if out is None else str(out))
    assert args.episodes == (20 if episodes is None else episodes)  # None: the default
    assert args.overrides == overrides and args.options == options and args.json is False


# What the sweep ran before its command lines came from the commands' own layers (recorded
# from the argparse-reading _command_argv of commit 29b355a): the builders must not change it.
S = sweep.RunSpec
RECORDED = [
    (
        S("qmix", "small", 3, "/r/small/qmix/seed3", "quick", ("lr=0.1",), resume=True),
        ["train", "--algo", "qmix", "--layout", "small", "--seed", "3", "--preset", "quick",
         "--set", "lr=0.1", "--out", "/r/small/qmix/seed3", "--no-progress", "--resume"],
    ),
    (
        S("iql", "large", 1, "/r/large/iql/seed1"),
        ["train", "--algo", "iql", "--layout", "large", "--seed", "1",
         "--out", "/r/large/iql/seed1", "--no-progress"],
    ),
    (
        S("qmix-local", "layouts/custom.yaml", 0, "/r/c/qmix-local/seed0", "paper",
          ("env.pick_steps=3", "total_steps=200", "obs_channels=[4]")),
        ["train", "--algo", "qmix-local", "--layout", "layouts/custom.yaml", "--seed", "0",
         "--preset", "paper", "--set", "env.pick_steps=3", "--set", "total_steps=200",
         "--set", "obs_channels=[4]", "--out", "/r/c/qmix-local/seed0", "--no-progress"],
    ),
    (
        S("vdn", "small", 7, "/r/small/vdn/seed7", None, (), resume=True, threads=2),
        ["train", "--algo", "vdn", "--layout", "small", "--seed", "7",
         "--out", "/r/small/vdn/seed7", "--no-progress", "--resume"],
    ),
    (
        # As in `reproduce`: the learners' run preset and learner keys mean nothing here.
        S("planner:pibt", "large", 2, "/r/large/planner-pibt/seed2", "paper",
          ("lr=0.1", "env.max_steps=50"), resume=True),
        ["baseline", "--planner", "pibt", "--layout", "large", "--seed", "2",
         "--set", "max_steps=50", "--out", "/r/large/planner-pibt/seed2"],
    ),
    (
        S("planner:greedy", "small", 0, "/r/small/planner-greedy/seed0"),
        ["baseline", "--planner", "greedy", "--layout", "small", "--seed", "0",
         "--out", "/r/small/planner-greedy/seed0"],
    ),
    (
        S("planner:whca", "small", 4, "/r/small/planner-whca/seed4", "quick",
          ("env.pick_steps=5", "env.n_agents=4", "total_steps=9")),
        ["baseline", "--planner", "whca", "--layout", "small", "--seed", "4",
         "--set", "pick_steps=5", "--set", "n_agents=4", "--out", "/r/small/planner-whca/seed4"],
    ),
]  # fmt: skip


@pytest.mark.parametrize(("spec", "expected"), RECORDED, ids=[s.name for s, _ in RECORDED])
def test_the_sweep_runs_the_same_command_lines_as_before(spec, expected, capsys):
    assert sweep._command_argv(spec) == expected
    err = capsys.readouterr().err
    if spec.is_planner and spec.resume:  # planners start again; the sweep says so
        assert err == (
            f"agvmarl: warning: {spec.name}: `agvmarl baseline` has no --resume; running it again\n"
        )
    else:
        assert err == ""


def test_names_are_checked_against_the_registries():
    algos, runs = preset_names()
    # Every algorithm preset and every planner, not only the paper's grid.
    sweep.check_algos([*algos, *(f"planner:{name}" for name in PLANNERS)])
    assert "vdn-local" in algos and "vdn-local" not in PAPER_LEARNERS
    assert sweep.PAPER_PLANNERS == tuple(PLANNERS)
    with pytest.raises(ConfigError, match=f"unknown algo 'qmax'; known: {', '.join(algos)} or"):
        sweep.check_algos(["qmax"])
    with pytest.raises(ConfigError, match=f"unknown planner 'astar'; known: {', '.join(PLANNERS)}"):
        sweep.check_algos(["planner:astar"])
    for preset in runs:
        sweep.check_preset(preset)
    with pytest.raises(ConfigError, match="unknown preset 'fast'; the learners offer: "):
        sweep.check_preset("fast")
