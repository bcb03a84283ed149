"""``agvmarl baseline`` (run a classical planner) and ``agvmarl bound`` (the throughput bound).

    agvmarl baseline --planner pibt --layout large --episodes 20 [--seed S] [--json]
                     [--out RUN_DIR] [--set KEY=VALUE] [--option KEY=VALUE] [--demos FILE]
    agvmarl bound --layout small [--set KEY=VALUE] [--json]

``--out`` writes a run directory like a learner's (``config.yaml`` with ``planner``,
``planner_options``, ``layout``, ``seed`` and the warehouse options under ``env``;
``metrics.csv`` with one evaluation row at training step 0; ``status.json``; and
``episodes.csv`` with the metrics of every episode), so sweeps, plots, heat maps and replays
treat planners like learners. Besides the SPEC §7 metrics a planner reports its gridlocks
(``gridlocks``, ``frozen_steps``: :data:`agvmarl.rundir.PLANNER_METRICS`), and the command
warns on stderr, one line per episode that had one. The directory is locked while the episodes run
(:func:`agvmarl.rundir.lock_run`); a run already there is replaced only if it is an unfinished
planner run of the same config (a sweep's rerun) or with ``--force``, and a learner run never.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agvmarl import rundir
from agvmarl.cli import add_overrides_argument, add_planner_options_argument, seed_type
from agvmarl.config import MAX_SEED, parse_override, to_mapping
from agvmarl.demos import save_demos
from agvmarl.errors import AgvmarlError, ConfigError
from agvmarl.limits import MAX_EPISODES, check_at_most
from agvmarl.planners import make_planner, planner_names
from agvmarl.planners.bound import throughput_bound
from agvmarl.planners.demos import record_demos
from agvmarl.provenance import software_versions
from agvmarl.sim.config import WarehouseConfig, warehouse_config_from_overrides
from agvmarl.sim.episodes import EvalResult, evaluate
from agvmarl.sim.layout import load_layout


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "baseline",
        help="run a classical planner (greedy, whca, pibt) and print SPEC §7 metrics",
        description="Run a classical route planner in the warehouse for full episodes "
        "and print the mean SPEC §7 metrics. --seed K is the run's seed: its E episodes use "
        "the environment seeds K*E .. K*E+E-1, so runs with different seeds share no episode "
        "(E = --episodes). An episode in which no AGV moved for the planner's gridlock_steps "
        "steps (default 20) while tasks waited is a gridlock: counted in the metrics and "
        "named on stderr; greedy and whca then let PIBT plan for as many steps "
        "(--option recover=false: not).",
    )
    p.add_argument("--planner", required=True, help=f"one of {', '.join(planner_names())}")
    p.add_argument("--layout", default="small", help="built-in name or layout file")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument(
        "--seed", type=seed_type, default=0, help="run seed K: episode seeds K*E .. K*E+E-1 (>= 0)"
    )
    add_overrides_argument(p, "warehouse option, e.g. --set pick_steps=5")
    add_planner_options_argument(p)
    p.add_argument("--json", action="store_true", help="print per-episode metrics as JSON")
    p.add_argument("--out", metavar="RUN_DIR", help="write a run directory here")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace the planner run already in --out (never a learner run)",
    )
    p.add_argument(
        "--demos",
        metavar="FILE.npz",
        help="record the episodes as demonstrations for behaviour cloning (agvmarl.demos; "
        "the bc-ppo learner's bc_demos); --set the run's env options, e.g. observation",
    )
    p.add_argument(
        "--demos-noise",
        type=float,
        default=0.0,
        metavar="P",
        help="with --demos: each AGV plays a random valid action with probability P, the "
        "label stays the planner's (noise injection; the metrics are then not the planner's)",
    )
    p.set_defaults(func=run_baseline)

    b = sub.add_parser(
        "bound",
        help="upper bound on the expected deliveries per episode of any controller",
        description="Upper bound on the expected deliveries per episode that no controller "
        "can beat (docs/throughput_bound.md).",
    )
    b.add_argument("--layout", default="small", help="built-in name or layout file")
    add_overrides_argument(b, "warehouse option, e.g. --set n_agents=4")
    b.add_argument("--json", action="store_true", help="print all parts of the bound as JSON")
    b.set_defaults(func=run_bound)


def baseline_argv(
    planner: str,
    layout: str,
    seed: int,
    out: str | Path | None = None,
    episodes: int | None = None,
    overrides: Sequence[str] = (),
    options: Sequence[str] = (),
) -> list[str]:
    """The arguments of ``agvmarl baseline`` (from ``baseline`` on) that :func:`register`'s
    parser reads back as these values; what a sweep runs for one planner run.

    ``overrides`` are warehouse ``KEY=VALUE`` texts (one ``--set`` each), ``options`` the
    planner's (one ``--option`` each); ``episodes`` None leaves the command's default.
    """
    argv = ["baseline", "--planner", planner, "--layout", layout, "--seed", str(seed)]
    if episodes is not None:
        argv += ["--episodes", str(episodes)]
    for text in overrides:
        argv += ["--set", text]
    for text in options:
        argv += ["--option", text]
    if out is not None:
        argv += ["--out", str(out)]
    return argv


def _warehouse_config(overrides: list[str]) -> WarehouseConfig:
    return warehouse_config_from_overrides(overrides)


def _planner_options(options: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for text in options:
        key, value = parse_override(text)
        if "." in key:
            raise ConfigError(f"planner option {key!r}: options are not nested")
        out[key] = value
    return out


def run_baseline(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {args.episodes}")
    first = rundir.first_episode_seed(args.seed, args.episodes)
    if first + args.episodes - 1 > MAX_SEED:
        raise ConfigError(
            f"--seed {args.seed}: its episodes would play seeds {args.seed}*{args.episodes} … "
            "past 2**63-1; use a smaller run seed"
        )
    config = _warehouse_config(args.overrides)
    options = _planner_options(args.options)
    planner = make_planner(args.planner, **options)
    layout = load_layout(args.layout)
    bound = throughput_bound(layout, config)
    out = Path(args.out) if args.out else None
    lock = _claim_out(out, _run_config(args, config, options), args.force)
    try:
        start = time.perf_counter()
        if args.demos:  # the same episodes, recorded as they are played
            check_at_most(args.episodes, MAX_EPISODES, "--episodes", "the episodes played at once")
            demos, episodes = record_demos(
                planner, layout, args.episodes, first, config, noise=args.demos_noise
            )
            demos.meta["planner_options"] = options
            size = save_demos(args.demos, demos)
            results = EvalResult(episodes)
            print(
                f"demos: {args.demos}, {args.episodes} episodes of {demos.steps} steps, "
                f"{size / 1e6:.1f} MB",
                file=sys.stderr,
            )
        else:
            # The planner's gridlock counts join each episode's metrics (JSON, run directory).
            results = evaluate(planner, layout, args.episodes, first, config)
            results = results.with_policy_metrics()
        wall = time.perf_counter() - start
        mean = results.mean
        _warn_gridlocks(planner, results.episodes, first)
        if out is not None:
            _write_run_dir(out, args, config, options, results.episodes, mean, wall)
    finally:
        if lock is not None:
            lock.release()
    if args.json:
        print(
            json.dumps(
                {
                    "planner": args.planner,
                    "layout": args.layout,
                    "seed": args.seed,
                    "episode_seeds": [first, first + args.episodes - 1],
                    "episodes": results.episodes,
                    "mean": mean,
                    "bound": bound.deliveries,
                    "wall_time_s": wall,
                },
                indent=2,
            )
        )
    else:
        print(
            f"{args.planner} on {args.layout}, {args.episodes} episodes "
            f"(seeds {first}..{first + args.episodes - 1}), {wall:.1f} s:"
        )
        for key, value in mean.items():
            print(f"  {key:20s} {value:10.3f}")
        print(
            f"  {'bound (deliveries)':20s} {bound.deliveries:10.3f}  (no controller can "
            f"beat it in expectation; `agvmarl bound`)"
        )
        if args.out:
            print(f"run directory: {args.out}")
    return 0


def _warn_gridlocks(planner: Any, episodes: list[dict[str, float]], first_seed: int) -> None:
    """One line on stderr for every episode in which the planner noticed a gridlock."""
    steps = getattr(planner, "gridlock_steps", None)
    recover = getattr(planner, "recover", False)
    for i, ep in enumerate(episodes):
        count = int(ep.get("gridlocks", 0))
        if count <= 0:
            continue
        then = f"; PIBT planned for {steps} steps each time" if recover else ""
        print(
            f"agvmarl: warning: {planner.name}, episode seed {first_seed + i}: gridlock, no AGV "
            f"moved for {steps} steps while tasks waited ({count} time{'s' * (count > 1)}, "
            f"{int(ep.get('frozen_steps', 0))} steps still in all){then}",
            file=sys.stderr,
        )


def _run_config(
    args: argparse.Namespace, config: WarehouseConfig, options: dict[str, Any]
) -> dict[str, Any]:
    """The ``config.yaml`` of the run ``args`` describe."""
    first = rundir.first_episode_seed(args.seed, args.episodes)
    return {
        "planner": args.planner,
        "planner_options": options,
        "layout": str(args.layout),
        "seed": int(args.seed),
        "episodes": int(args.episodes),
        "episode_seeds": [first, first + int(args.episodes) - 1],
        "env": to_mapping(config),
    }


def _claim_out(out: Path | None, config: dict[str, Any], force: bool) -> rundir.RunLock | None:
    """Lock ``--out`` (None: no run directory) and check, before any episode, what it holds.

    Refused: a file; a learner run (never overwritten); a finished planner run or one of
    another config, unless ``force``. An unfinished planner run of this config is run again
    (what a sweep does after a stop); so is one that ``force`` replaces, whose old
    ``status.json`` goes at once, so that it never passes for the new run's.
    """
    if out is None:
        return None
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: a file is there, not a run directory")
    lock = rundir.lock_run(out, "agvmarl baseline")
    try:
        paths = rundir.files(out)
        if paths.checkpoints.exists() or (
            paths.config.is_file() and "algo" in rundir.read_config(out)
        ):
            raise ConfigError(
                f"--out {out} holds a learner run; a planner run would overwrite it "
                "(use another --out)"
            )
        if any(p.exists() for p in (paths.config, paths.metrics, paths.status, paths.episodes)):
            old = rundir.read_config(out) if paths.config.is_file() else {}
            finished = rundir.read_status(out).get("state") == "finished"
            if not force and (finished or old != config):
                what = "a finished planner run" if finished else "a planner run of another config"
                if "planner" not in old:
                    what = "files of a run"
                raise ConfigError(
                    f"--out {out} already holds {what}; use another --out, or --force to replace it"
                )
            paths.status.unlink(missing_ok=True)
    except BaseException:
        lock.release()
        raise
    return lock


def _write_run_dir(
    out: Path,
    args: argparse.Namespace,
    config: WarehouseConfig,
    options: dict[str, Any],
    episodes: list[dict[str, float]],
    mean: dict[str, float],
    wall: float,
) -> None:
    first = rundir.first_episode_seed(args.seed, args.episodes)
    try:
        rundir.write_config(out, _run_config(args, config, options))
        row = {"training_step": 0, "env_steps": 0, "wall_time_s": round(wall, 3), **mean}
        rundir.write_metrics(out, rundir.PLANNER_METRIC_COLUMNS, [row])  # one evaluation, at 0
        rundir.write_episodes(out, first, episodes)
        status = {
            "state": "finished",
            "planner": args.planner,
            "episodes": int(args.episodes),
            "wall_time_s": round(wall, 3),
            "software": software_versions(),
        }
        rundir.write_status(out, status)
    except OSError as exc:
        raise AgvmarlError(f"{out}: cannot write the run directory ({exc.strerror})") from exc


def run_bound(args: argparse.Namespace) -> int:
    config = _warehouse_config(args.overrides)
    result = throughput_bound(args.layout, config)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
        return 0
    r = result
    print(
        f"throughput bound on {r.layout}: {r.deliveries:.1f} deliveries per episode "
        f"({r.binding} bind)"
    )
    print(
        f"  {r.n_agents} AGVs, {r.n_stations} stations ({r.n_pses} PSEs, capacity "
        f"{r.station_capacity}), pick_steps {r.pick_steps}, max_steps {r.max_steps}"
    )
    print(
        f"  AGVs:     {r.agent_bound:8.1f}  = {r.n_agents} x {r.per_agent:.2f} "
        f"(cycle >= {r.cycle_lower:.2f} steps in expectation, >= {r.min_cycle} always; "
        f"first delivery after >= {r.first_cycle_lower:.2f})"
    )
    print(
        f"  stations: {r.station_bound:8.1f}  (PSE service {r.service_bound:.1f}, "
        f"open-task capacity {r.capacity_bound:.1f})"
    )
    if not r.exact_distances:
        print("  (large layout: Manhattan distances and 1-step TO_SHELF legs, a looser bound)")
    return 0
