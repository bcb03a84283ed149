"""``agvmarl train`` and ``agvmarl eval``. Torch is imported inside the handlers only, so
``agvmarl --help`` stays fast."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from pathlib import Path

from agvmarl.cli import seed_type
from agvmarl.config import parse_override, to_mapping
from agvmarl.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train a learner (iql, vdn, vdn-local, qmix, qmix-local)",
        description="Train a learner on a warehouse layout. Config keys: see "
        "agvmarl/learn/config.py (TrainConfig); presets in agvmarl/presets/.",
    )
    p.add_argument(
        "--algo",
        default=None,
        help="algorithm preset: iql, vdn, vdn-local, qmix, qmix-local (default)",
    )
    p.add_argument("--layout", default=None, help="built-in layout name or layout file")
    p.add_argument("--seed", type=seed_type, default=None)
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--preset", default=None, help="run preset: quick or paper")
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
        "--resume", action="store_true", help="continue the run in --out from its last checkpoint"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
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
    e.add_argument("--json", action="store_true", help="print per-episode metrics as JSON")
    e.set_defaults(func=run_eval)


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


# What a resumed run may change: how long it trains and where, not what it learns.
RESUME_MAY_CHANGE = frozenset({"total_steps", "device", "threads", "log_every", "checkpoint_every"})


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


def run_train(args: argparse.Namespace) -> int:

    from agvmarl.config import load_yaml_mapping
    from agvmarl.errors import ConfigError
    from agvmarl.learn.config import resolve_config

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    if any(parent.exists() and not parent.is_dir() for parent in out.parents):
        raise ConfigError(f"--out {out}: a parent path is a file, not a directory")
    overrides = _overrides(args)
    if args.resume:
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
    else:
        cfg = resolve_config(algo=args.algo, preset=args.preset, overrides=overrides)

    from agvmarl.learn.envs import env_factory
    from agvmarl.learn.trainer import Trainer

    trainer = Trainer(
        cfg,
        env_factory(cfg.layout, cfg.env),
        out,
        resume=args.resume,
        progress=not args.no_progress,
    )
    status = trainer.run()
    last = status.get("last_eval", {})
    print(
        f"{status['state']}: {cfg.algo} on {cfg.layout}, {status['training_step']} training "
        f"steps, {status['env_steps']} env steps, {status['wall_time_s']:.0f} s "
        f"({status['sim_fraction']:.0%} in the simulator)"
    )
    for key, value in last.items():
        print(f"  {key:20s} {value:10.3f}")
    print(f"results: {out}/metrics.csv, {out}/tb, {out}/checkpoints")
    if status["state"] == "interrupted":
        print(f"continue with: agvmarl train --out {out} --resume")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    from agvmarl.learn.api import load_run

    run = load_run(args.run, device=args.device)
    options = {}
    for text in args.overrides:
        key, value = parse_override(text)
        if not key.startswith("env."):
            raise ConfigError(f"--set {text}: eval takes warehouse options only (env.KEY=VALUE)")
        options[key[len("env.") :]] = value
    if args.layout is not None or options:
        run = run.on(args.layout or run.config.layout, options)
    result = run.evaluate(episodes=args.episodes, seed=args.seed)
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
