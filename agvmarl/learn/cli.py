"""``agvmarl train``, ``agvmarl eval`` and ``agvmarl export``. Torch is imported inside the
handlers only, so ``agvmarl --help`` stays fast."""

from __future__ import annotations

import argparse
import json
import math
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agvmarl.cli import seed_type
from agvmarl.config import ENV_PREFIX, parse_override, to_mapping, warehouse_key
from agvmarl.errors import ConfigError

if TYPE_CHECKING:
    from agvmarl.learn.config import TrainConfig


def register(sub: argparse._SubParsersAction) -> None:
    from agvmarl.learn.config import ALGOS, RUN_PRESETS, TrainConfig
    from agvmarl.learn.export import FORMATS

    algos = ", ".join(ALGOS)
    p = sub.add_parser(
        "train",
        help=f"train a learner ({algos})",
        description="Train a learner on a warehouse layout. Every config key listed below can\n"
        "be set with --set KEY=VALUE (warehouse options: --set env.KEY=VALUE); the\n"
        "algorithms and run presets are YAML data in agvmarl/presets/.",
        formatter_class=argparse.RawDescriptionHelpFormatter,  # the key table keeps its lines
        add_help=False,
    )
    p.add_argument(
        "-h", "--help", action=_HelpWithConfigKeys, help="show this help and every config key"
    )
    p.add_argument(
        "--algo", default=None, help=f"algorithm preset: {algos} (default {TrainConfig.algo})"
    )
    p.add_argument("--layout", default=None, help="built-in layout name or layout file")
    p.add_argument("--seed", type=seed_type, default=None)
    p.add_argument("--out", default=None, help="run directory (not needed with --print-config)")
    p.add_argument("--preset", default=None, help=f"run preset: {' or '.join(RUN_PRESETS)}")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override, e.g. --set lr=1e-3 --set env.pick_steps=5",
    )
    p.add_argument("--device", default=None, help="cpu (default), cuda, cuda:1, ...")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint (one that stopped before "
        f"its first starts over); --set may change {', '.join(sorted(RESUME_MAY_CHANGE))}",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--print-config",
        action="store_true",
        help="print the resolved config (the YAML a run's config.yaml holds) and exit; "
        "trains nothing, writes nothing",
    )
    p.set_defaults(func=run_train)

    e = sub.add_parser("eval", help="greedy episodes of a trained learner run")
    e.add_argument("run", help="run directory")
    e.add_argument("--episodes", type=int, default=5)
    e.add_argument(
        "--seed",
        type=seed_type,
        default=None,
        help="first episode seed (default: seeds never used in training)",
    )
    e.add_argument("--device", default="cpu")
    e.add_argument(
        "--layout",
        default=None,
        help="evaluate on another layout (name or file; default: the run's own): transfer",
    )
    e.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="env.KEY=VALUE",
        help="warehouse option for the evaluation, e.g. --set env.max_steps=1000",
    )
    e.add_argument(
        "--unstick-after",
        type=int,
        default=None,
        metavar="STEPS",
        help="an AGV that has come no closer to its target for STEPS steps samples from its "
        "policy instead of the argmax (default: the run's eval_unstick_after; 0: greedy)",
    )
    e.add_argument("--json", action="store_true", help="print per-episode metrics as JSON")
    e.set_defaults(func=run_eval)

    x = sub.add_parser(
        "export",
        help=f"write a trained run's agent network to one file ({', '.join(FORMATS)})",
        description="Write the agent network of a learner run as one file that runs without "
        "agvmarl: (obs (M, *obs_shape), hidden (M, rnn_hidden)) float32 -> (q (M, n_actions), "
        "hidden_out (M, rnn_hidden)), M agents at once, hidden zeros at an episode's start "
        "(docs/learners.md, 'Export and deployment').",
    )
    x.add_argument("run", help="learner run directory")
    x.add_argument(
        "--format",
        required=True,
        choices=list(FORMATS),
        help=f"{', '.join(FORMATS)} (onnx needs: pip install 'agvmarl[export]')",
    )
    x.add_argument("--out", required=True, help="file to write")
    x.set_defaults(func=run_export)


def train_argv(
    algo: str,
    layout: str,
    seed: int,
    out: str | Path,
    preset: str | None = None,
    overrides: Sequence[str] = (),
    resume: bool = False,
    progress: bool = True,
) -> list[str]:
    """The arguments of ``agvmarl train`` (from ``train`` on) that :func:`register`'s parser
    reads back as these values; what a sweep runs for one learner run.

    ``overrides`` are ``KEY=VALUE`` texts, one ``--set`` each, in order.
    """
    argv = ["train", "--algo", algo, "--layout", layout, "--seed", str(seed)]
    if preset is not None:
        argv += ["--preset", preset]
    for text in overrides:
        argv += ["--set", text]
    argv += ["--out", str(out)]
    if not progress:
        argv.append("--no-progress")
    if resume:
        argv.append("--resume")
    return argv


class _HelpWithConfigKeys(argparse.Action):
    """``train -h``: the usual help, then :func:`config_help`. Built when asked for, not with
    the parser: the mixer registry it lists imports torch, which ``agvmarl`` loads lazily."""

    def __init__(self, option_strings: list[str], dest: str, help: str | None = None) -> None:
        super().__init__(
            option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, nargs=0, help=help
        )

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: object,
        option_string: str | None = None,
    ) -> None:
        parser.epilog = config_help()
        parser.print_help()
        parser.exit()


HELP_WIDTH = 100  # columns of the config key table in ``train --help``


def config_help() -> str:
    """Every ``TrainConfig`` key and warehouse option (``env.*``) with its default and doc,
    then the algorithms, run presets and mixers: the epilog of ``agvmarl train --help``."""
    from agvmarl.config import FieldDoc, field_docs, format_value
    from agvmarl.learn.config import ALGOS, RUN_PRESETS, TrainConfig
    from agvmarl.learn.envs import warehouse_options
    from agvmarl.learn.mixers import MIXERS

    learner = field_docs(TrainConfig)
    warehouse = field_docs(warehouse_options(), prefix=ENV_PREFIX)
    width = max(len(f.key) for f in learner + warehouse)
    dwidth = min(12, max(len(f.default) for f in learner + warehouse))

    def row(head: str, text: str) -> str:
        """``head``, then ``text`` wrapped at HELP_WIDTH and continued under its start."""
        if not text:
            return head.rstrip()
        indent = " " * len(head)
        return textwrap.fill(
            text, HELP_WIDTH, initial_indent=head, subsequent_indent=indent, break_on_hyphens=False
        )

    def keys(preset: dict[str, Any]) -> str:
        return ", ".join(f"{k}={format_value(v)}" for k, v in preset.items()) or "(no keys)"

    def table(docs: list[FieldDoc]) -> list[str]:
        return [row(f"  {f.key:<{width}}  {f.default:<{dwidth}}  ", f.doc) for f in docs]

    lines = ["config keys (--set KEY=VALUE; defaults <- --algo <- --preset <- --set):"]
    lines += table(learner)
    lines += [
        "",
        "warehouse options (--set env.KEY=VALUE):",
    ]
    lines += table(warehouse)
    lines += ["", "algorithms (--algo):"]
    lines += [row(f"  {name:<{width}}  ", keys(preset)) for name, preset in ALGOS.items()]
    lines += ["", "run presets (--preset):"]
    lines += [row(f"  {name:<{width}}  ", keys(preset)) for name, preset in RUN_PRESETS.items()]
    lines += ["", f"mixers (--set mixer=NAME): {', '.join(MIXERS)}"]
    lines += ["", "--print-config shows the config these resolve to, e.g.:"]
    lines += ["  agvmarl train --algo iql --preset quick --set lr=1e-3 --print-config"]
    return "\n".join(lines)


# What a resumed run may change: how long it trains and where, and how the optimiser steps
# (a run that diverged goes on from its last good checkpoint with a lower lr), not what it
# learns from. A change is recorded in status.json (config_changes) with its training step.
RESUME_MAY_CHANGE = frozenset(
    {
        "total_steps",
        "total_env_steps",
        "checkpoint_every_env_steps",
        "device",
        "threads",
        "log_every",
        "checkpoint_every",
        "lr",
        "adam_eps",
        "grad_clip",
    }
)


def _differences(
    old: dict[str, object], new: dict[str, object], prefix: str = ""
) -> list[tuple[str, object, object]]:
    """``(dotted key, old value, new value)`` for every leaf where two configs differ."""
    out: list[tuple[str, object, object]] = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append((f"{prefix}{key}", a, b))
    return out


def _overrides(args: argparse.Namespace) -> dict[str, object]:
    pairs = dict(parse_override(o) for o in args.overrides)
    for key in ("layout", "seed", "device"):
        value = getattr(args, key)
        if value is not None:
            pairs[key] = value
    return pairs


def _train_config(args: argparse.Namespace, out: Path | None) -> TrainConfig:
    """The config ``agvmarl train`` runs: resolved from --algo/--preset/--set, or, with
    --resume, the run's own config with the changes a resumed run may make."""
    from agvmarl.config import load_yaml_mapping
    from agvmarl.learn.config import resolve_config

    overrides = _overrides(args)
    if not args.resume:
        return resolve_config(algo=args.algo, preset=args.preset, overrides=overrides)
    if out is None:
        raise ConfigError("--resume needs --out, the run directory to continue")
    cfg_path = out / "config.yaml"
    if not cfg_path.is_file():
        from agvmarl.errors import CheckpointError

        raise CheckpointError(f"{out}: no run to resume (no config.yaml)")
    base = load_yaml_mapping(cfg_path)
    if not base:
        raise ConfigError(f"{cfg_path}: empty; cannot resume a run without its config")
    try:
        kept = to_mapping(resolve_config(base=base))
    except ConfigError as exc:
        raise ConfigError(f"{cfg_path}: {exc}") from None
    if args.algo is not None and args.algo != kept["algo"]:
        raise ConfigError(f"--resume: the run in {out} is {kept['algo']!r}, not {args.algo!r}")
    cfg = resolve_config(base=base, preset=args.preset, overrides=overrides)
    changed = [
        f"{key} {kept_value!r} -> {new_value!r}"
        for key, kept_value, new_value in _differences(kept, to_mapping(cfg))
        if key not in RESUME_MAY_CHANGE
    ]
    if changed:
        raise ConfigError(
            f"--resume keeps the run's config ({cfg_path}); these would change: "
            + ", ".join(changed)
        )
    return cfg


def run_train(args: argparse.Namespace) -> int:
    from agvmarl.rundir import config_text

    if args.out is None and not args.print_config:
        raise ConfigError("--out DIR is required: the run directory (or use --print-config)")
    out = None if args.out is None else Path(args.out)
    if out is not None and out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    if out is not None and any(p.exists() and not p.is_dir() for p in out.parents):
        raise ConfigError(f"--out {out}: a parent path is a file, not a directory")
    cfg = _train_config(args, out)

    from agvmarl.learn.envs import env_factory

    env = env_factory(cfg.layout, cfg.env)  # a bad layout or env.* option fails here
    if args.print_config:
        print(config_text(to_mapping(cfg)), end="")
        return 0
    assert out is not None

    from agvmarl.learn.trainer import Trainer

    trainer = Trainer(
        cfg,
        env,
        out,
        resume=args.resume,
        progress=not args.no_progress,
    )
    try:
        status = trainer.run()  # TrainingFailed (one line, exit code 2) if it fails
    except KeyboardInterrupt:  # a second Ctrl-C: checkpointed all the same
        print(f"agvmarl: interrupted; continue with: agvmarl train --out {out} --resume")
        return _interrupted_exit_code(trainer.stop_signal)
    last = status.get("last_eval", {})
    print(
        f"{status['state']}: {cfg.algo} on {cfg.layout}, {status['training_step']} training "
        f"steps, {status['env_steps']} env steps, {status['wall_time_s']:.0f} s "
        f"({status['sim_fraction']:.0%} in the simulator)"
    )
    for key, value in last.items():
        print(f"  {key:20s} {value:10.3f}")
    print(f"results: {out}/metrics.csv, {out}/episodes.csv, {out}/tb, {out}/checkpoints")
    if status["state"] == "interrupted":
        print(f"continue with: agvmarl train --out {out} --resume")
        return _interrupted_exit_code(trainer.stop_signal)
    return 0


def _interrupted_exit_code(signum: int | None) -> int:
    """128 + the signal that stopped the run (130 for Ctrl-C, 143 for SIGTERM), as a shell
    reports a process a signal ended: scripts and schedulers see that it did not finish."""
    import signal

    return 128 + int(signum if signum is not None else signal.SIGINT)


def run_eval(args: argparse.Namespace) -> int:
    from agvmarl.learn.api import load_run

    run = load_run(args.run, device=args.device)
    options = {}
    for text in args.overrides:
        key, value = parse_override(text)
        option = warehouse_key(key)
        if option is None:
            raise ConfigError(f"--set {text}: eval takes warehouse options only (env.KEY=VALUE)")
        options[option] = value
    if args.layout is not None or options:
        run = run.on(args.layout or run.config.layout, options)
    result = run.evaluate(episodes=args.episodes, seed=args.seed, unstick_after=args.unstick_after)
    if args.json:
        print(
            json.dumps(
                {
                    "run": str(args.run),
                    "algo": run.config.algo,
                    "layout": run.env.name,
                    "trained_on": run.config.layout,
                    "episodes": [_nan_to_none(e) for e in result.episodes],
                    "mean": _nan_to_none(result.mean),
                },
                indent=2,
            )
        )
        return 0
    keys = list(result.mean)
    where = run.env.name
    if where != run.config.layout:
        where += f" (trained on {run.config.layout})"
    print(f"{run.config.algo} on {where}: {args.episodes} greedy episodes")
    print("episode " + " ".join(f"{k[:16]:>16s}" for k in keys))
    for i, ep in enumerate(result.episodes):
        print(f"{i:7d} " + " ".join(_cell(ep.get(k)) for k in keys))
    print("   mean " + " ".join(_cell(result.mean[k]) for k in keys))
    return 0


def _cell(v: float | None) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return f"{'-':>16s}"
    return f"{v:16.3f}"


def _nan_to_none(d: dict[str, float]) -> dict[str, float | None]:
    """JSON has no NaN: a metric without a value (no leg completed) becomes null."""
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}


def run_export(args: argparse.Namespace) -> int:
    from agvmarl.learn.export import export

    sig = export(args.run, args.format, args.out)
    obs = ", ".join(map(str, sig["inputs"]["obs"]))
    print(
        f"wrote {args.out}: {sig['algo']} agent network ({args.format}); "
        f"obs ({obs}), hidden (M, {sig['rnn_hidden']}) -> q (M, {sig['n_actions']}), "
        f"hidden_out (M, {sig['rnn_hidden']})"
    )
    return 0
