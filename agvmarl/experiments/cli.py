"""Subcommands of the experiment layer: sweep, reproduce, plot, heatmap, transfer, scale,
watch, collect, report."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agvmarl.cli import add_overrides_argument, add_planner_options_argument, seed_type
from agvmarl.errors import AgvmarlError, ConfigError
from agvmarl.experiments.runs import PAPER_LEARNERS
from agvmarl.rundir import HELD_OUT_SEED, files

DEFAULT_ALGOS = ",".join(PAPER_LEARNERS)


HELD_OUT_HELP = (
    f"episodes use seeds SEED, SEED+1, … (default {HELD_OUT_SEED}: no run trained on them)"
)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the experiment subcommands to the ``agvmarl`` parser."""
    p = sub.add_parser(
        "sweep",
        help="train a grid of (algo, layout, seed) runs",
        description="Train every (algo, layout, seed) of a grid into "
        "OUT/runs/<layout>/<algo>/seed<k>/; finished runs are skipped, "
        "interrupted ones resumed.",
    )
    _grid_args(p)
    p.add_argument(
        "--algos",
        default=DEFAULT_ALGOS,
        help=f"comma-separated; planners as planner:NAME (default {DEFAULT_ALGOS})",
    )
    p.add_argument("--layouts", default="small,large", help="comma-separated layout names/files")
    p.add_argument("--seeds", default="5", help="a count (5: seeds 0-4), a list or a range")
    p.add_argument("--out", required=True, help="results directory")
    p.add_argument("--preset", default=None, help="run preset of the learners (paper, quick)")
    p.add_argument("--dry-run", action="store_true", help="print the plan and run nothing")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser(
        "reproduce",
        help="the paper's experiments: sweep, curves, heat maps, a replay, transfer, report",
    )
    _grid_args(p)
    p.add_argument(
        "--quick",
        action="store_true",
        help="small layout, 2 seeds, preset quick: minutes instead of hours",
    )
    p.add_argument(
        "--out", default=None, help="results directory (default results/paper or results/quick)"
    )
    p.add_argument("--no-planners", action="store_true", help="leave the planner baselines out")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("plot", help="learning curves with 95%% CI and final-performance tables")
    p.add_argument("results", help="results directory (folder with run directories below it)")
    p.add_argument(
        "--out",
        default=None,
        help="figure folder (default RESULTS/figures); the tables go to RESULTS/tables",
    )
    p.add_argument("--smooth", type=int, default=1, help="moving average over N evaluations")
    p.add_argument(
        "--final-window",
        type=int,
        default=5,
        help="evaluations averaged for a run's final performance (default 5)",
    )
    p.add_argument("--format", default="png,svg", help="figure formats (default png,svg)")
    p.add_argument(
        "--x-axis",
        default=None,
        help="x axis of the curves: " + ", ".join(_x_axes()) + " (default env_steps); a last "
        "panel always draws deliveries against wall-clock minutes",
    )
    _reference_arg(p)
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("heatmap", help="cumulative visits of greedy episodes, runs side by side")
    p.add_argument("runs", nargs="*", metavar="RUN", help="run directories")
    _source_args(p, multiple=True)
    p.add_argument("--out", default="heatmap.png", help="figure file (.png, .svg, .pdf)")
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--seed", type=seed_type, default=HELD_OUT_SEED, help=HELD_OUT_HELP)
    p.add_argument("--steps", type=int, default=500, help="steps per episode (default 500)")
    p.add_argument("--scale", choices=("linear", "sqrt", "log"), default="sqrt")
    p.set_defaults(func=cmd_heatmap)

    p = sub.add_parser(
        "transfer",
        help="trained runs played on other layouts (zero-shot transfer), as a table",
        description="Every learner run under SOURCE (run directories or results folders, "
        "with checkpoints) plays the same seeded greedy episodes on every --layouts target, "
        "its own included; planners play them as the reference. Writes a Markdown table "
        "(mean ± 95 % CI over seeds) and a CSV of every cell.",
    )
    p.add_argument("sources", nargs="+", metavar="SOURCE", help="run directories or results")
    p.add_argument(
        "--layouts", required=True, help="target layouts: names or files, comma-separated"
    )
    p.add_argument(
        "--planner", action="append", default=[], metavar="NAME", help="reference planner"
    )
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument(
        "--seed",
        type=seed_type,
        default=None,
        help=HELD_OUT_HELP,
    )
    p.add_argument("--steps", type=int, default=None, help="episode length (default: the run's)")
    p.add_argument("--device", default="cpu", help="torch device for learned policies")
    p.add_argument("--out", default="transfer.md", help="Markdown table (the CSV goes beside it)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the cells an interrupted call logged (transfer.partial.csv beside --out, "
        "named after it); play only the rest",
    )
    p.add_argument(
        "--merge",
        default=None,
        metavar="CSV",
        help="keep the cells of an earlier table (its CSV, e.g. the one --out replaces) and add "
        "this call's runs to it; refused if a run or planner is in it already, or it was "
        "played on other layouts or episodes",
    )
    p.set_defaults(func=cmd_transfer)

    p = sub.add_parser(
        "scale",
        help="the fleet-size study: controllers on generated warehouses of 50-500 AGVs",
        description="Every controller (the planners, trained runs applied as they are, the "
        "throughput bound) plays the same held-out episodes on generated warehouses that "
        "grow with the fleet (agvmarl.experiments.scale.FLEETS). Each (controller, fleet "
        "size, seed) is a run directory OUT/runs/fleet<N>/<controller>/seed<k>/ (finished "
        "ones are skipped); then tables/scale.md|csv (deliveries per 100 steps and decision "
        "time, mean and 95 %% CI over episodes) and figures/scale_throughput and "
        "scale_decision_time.",
    )
    p.add_argument("--out", required=True, help="study folder")
    p.add_argument(
        "--fleets", default="50,100,200,500", help="fleet sizes, comma-separated (FLEETS keys)"
    )
    p.add_argument(
        "--planners", default="greedy,whca,pibt", help="planners, comma-separated ('' for none)"
    )
    p.add_argument(
        "--runs",
        nargs="*",
        default=[],
        metavar="RUN",
        help="trained runs (run directories or results folders with checkpoints)",
    )
    p.add_argument("--episodes", type=int, default=5, help="episodes per cell (default 5)")
    p.add_argument("--seeds", type=int, default=1, help="cells per (controller, fleet size)")
    p.add_argument("--steps", type=int, default=500, help="episode length (default 500)")
    p.add_argument(
        "--cap",
        action="append",
        default=[],
        metavar="CONTROLLER:AGVS=STEPS",
        help="shorter episodes for one controller at one fleet size, e.g. whca:500=200",
    )
    p.add_argument("--workers", type=int, default=1, help="cells at once (default 1)")
    p.add_argument("--backend", choices=("local", "ray"), default="local")
    p.add_argument("--address", default=None, help="Ray cluster address (e.g. auto)")
    p.add_argument("--tables", default=None, help="table folder (default OUT/tables)")
    p.add_argument("--figures", default=None, help="figure folder (default OUT/figures)")
    p.add_argument("--format", default="png,svg", help="figure formats (default png,svg)")
    p.add_argument(
        "--no-play", action="store_true", help="play nothing: tables and figures of what is there"
    )
    p.set_defaults(func=cmd_scale)

    p = sub.add_parser("watch", help="replay one greedy episode as a GIF and/or an HTML page")
    p.add_argument("run", nargs="?", metavar="RUN", help="run directory")
    _source_args(p, multiple=False)
    p.add_argument("--gif", default=None, help="write an animated GIF here")
    p.add_argument("--html", default=None, help="write a self-contained HTML player here")
    p.add_argument("--seed", type=seed_type, default=HELD_OUT_SEED, help=HELD_OUT_HELP)
    p.add_argument("--steps", type=int, default=500, help="episode length (default 500)")
    p.add_argument("--fps", type=float, default=10.0, help="GIF frames per second")
    p.add_argument("--every", type=int, default=1, help="GIF: keep every N-th step")
    p.add_argument("--cell", type=int, default=24, help="GIF: pixels per cell")
    p.set_defaults(func=cmd_watch)

    p = sub.add_parser(
        "collect",
        help="copy the small files of finished runs into a results folder (e.g. docs/results)",
        description="Copy config.yaml, metrics.csv, status.json and episodes.csv (no "
        "checkpoints) of every finished run under SOURCE into DEST/runs/<layout>/<algo>/seed<k>/, "
        "so a grid can be completed over several sittings and its figures rebuilt from DEST "
        "alone.",
    )
    p.add_argument("source", help="results directory with run directories below it")
    p.add_argument("dest", help="results directory to copy into")
    p.add_argument("--unfinished", action="store_true", help="copy unfinished runs too")
    p.add_argument("--force", action="store_true", help="replace runs that differ in DEST")
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser(
        "dagger",
        help="DAgger: clone a planner, let the clone play, the planner label, aggregate",
        description="DAgger rounds for behaviour cloning (agvmarl.experiments.dagger): "
        "round 0 records the planner's episodes as DIR/demos-0.npz; round k clones every "
        "demos file so far (DIR/clone-k, a bc-ppo run of 0 env steps), lets the clone play "
        "while the planner labels its states (DIR/demos-k.npz). DIR/dagger.csv: each round's "
        "deliveries and agreement with the planner. Prints the train command that clones all "
        "rounds' demos and fine-tunes with PPO. Run again, it reuses the rounds already done.",
    )
    p.add_argument("--layout", default="small", help="built-in name or layout file")
    p.add_argument("--algo", default="dagger-ppo", help="a bc-ppo algorithm preset")
    p.add_argument("--rounds", type=int, default=3, help="rounds after the planner's own")
    p.add_argument("--episodes", type=int, default=50, help="episodes recorded per round")
    p.add_argument("--planner", default="whca", help="the teacher (a planner)")
    add_planner_options_argument(p)
    p.add_argument("--seed", type=seed_type, default=0, help="the clones' run seed")
    p.add_argument(
        "--first-seed",
        type=seed_type,
        default=5000,
        help="episode seed of round 0's first episode (round k: + k x episodes)",
    )
    add_overrides_argument(p, "train config key of every clone, e.g. --set bc_steps=6000")
    p.add_argument("--out", required=True, metavar="DIR", help="the rounds' directory")
    p.set_defaults(func=cmd_dagger)

    p = sub.add_parser("report", help="HTML and Markdown report of a results directory")
    p.add_argument("results", help="results directory")
    p.add_argument(
        "--out",
        default=None,
        help="HTML file (default RESULTS/report.html; the Markdown goes beside it)",
    )
    p.add_argument("--smooth", type=int, default=1)
    p.add_argument("--final-window", type=int, default=5)
    _reference_arg(p)
    p.set_defaults(func=cmd_report)


def _reference_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--reference",
        default=None,
        help="algorithm the others are compared with in tables/compare.md "
        "(default qmix-local, where present)",
    )


def _reference(args: argparse.Namespace) -> str:
    """The comparison reference; one named on the command line must have runs."""
    if args.reference is None:
        return "qmix-local"
    from agvmarl.experiments.runs import find_runs

    algos = sorted({r.algo for r in find_runs(args.results)})
    if args.reference not in algos:
        raise ConfigError(
            f"--reference {args.reference!r}: no runs of it under {args.results}; "
            f"algorithms there: {', '.join(algos) or 'none'}"
        )
    return args.reference


def _grid_args(p: argparse.ArgumentParser) -> None:
    add_overrides_argument(p, "learner option for every run, e.g. --set total_steps=500")
    p.add_argument("--workers", type=int, default=1, help="runs at once (default 1)")
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local worker processes or a Ray cluster",
    )
    p.add_argument("--address", default=None, help="Ray cluster address (e.g. auto)")
    p.add_argument("--cpus-per-run", type=float, default=1.0, help="Ray CPUs per run")
    p.add_argument(
        "--synthetic",
        action="store_true",
        help="write made-up curves instead of training (to test the pipeline)",
    )


def _source_args(p: argparse.ArgumentParser, multiple: bool) -> None:
    if multiple:
        p.add_argument(
            "--planner",
            action="append",
            default=[],
            metavar="NAME",
            help="also a classical planner (repeatable)",
        )
    else:
        p.add_argument(
            "--planner", default=None, metavar="NAME", help="a classical planner instead of RUN"
        )
    p.add_argument(
        "--random",
        action="store_true",
        help="random valid actions" + (" too" if multiple else " instead of RUN"),
    )
    p.add_argument(
        "--layout",
        default=None,
        help="layout to play on (default: the runs' layout, or small); a RUN played on "
        "another layout than its own is zero-shot transfer",
    )
    p.add_argument("--device", default="cpu", help="torch device for learned policies")


# ---------------------------------------------------------------------------- sweep
def _check_backend_args(args: argparse.Namespace) -> None:
    """Refuse bad ``--workers``/``--cpus-per-run``/``--address`` before anything is written."""
    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if not (math.isfinite(args.cpus_per_run) and args.cpus_per_run > 0):
        raise ConfigError(f"--cpus-per-run must be a number > 0, got {args.cpus_per_run}")
    if args.address is not None and args.backend != "ray":
        raise ConfigError("--address is for --backend ray (the local backend has no cluster)")


def _threads(workers: int) -> int:
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def _run_grid(
    out: Path,
    algos: list[str],
    layouts: list[str],
    seeds: list[int],
    preset: str | None,
    args: argparse.Namespace,
    dry_run: bool = False,
) -> int:
    from agvmarl.experiments import sweep
    from agvmarl.experiments.signals import sigterm_as_interrupt

    _check_backend_args(args)
    run_fn = sweep.run_one
    if args.synthetic:
        from agvmarl.experiments.synthetic import synthetic_run_fn

        run_fn = synthetic_run_fn
    else:
        sweep.check_algos(algos)
        if any(not a.startswith("planner:") for a in algos):
            sweep.check_preset(preset)
        sweep.check_overrides(algos, layouts, preset, args.overrides)
    specs = sweep.build_grid(
        algos, layouts, seeds, out, preset, args.overrides, threads=_threads(args.workers)
    )
    if dry_run:
        sweep.check_manifest(out, preset, args.overrides, args.synthetic)
        todo, skipped = sweep.plan(specs)
        for spec in skipped:
            print(f"skip   {spec.name} (finished)")
        for spec in todo:
            print(f"{'resume' if spec.resume else 'run   '} {spec.name} -> {spec.run_dir}")
        print(f"{len(todo)} to run, {len(skipped)} finished")
        return 0
    sweep.write_manifest(out, algos, layouts, seeds, preset, args.overrides, args.synthetic)
    with sigterm_as_interrupt():
        report = sweep.run_sweep(
            specs,
            run_fn,
            workers=args.workers,
            backend=args.backend,
            address=args.address,
            cpus_per_run=args.cpus_per_run,
        )
    print(
        f"{len(report.ran)} ran, {len(report.skipped)} skipped (finished), "
        f"{len(report.failed)} failed; results in {out}"
    )
    for spec, message in report.failed:
        print(f"agvmarl: error: {spec.name}: {message}", file=sys.stderr)
    unfinished = [spec.name for spec, state in report.ran if state != "finished"]
    if unfinished:
        print(
            f"agvmarl: warning: not finished: {', '.join(unfinished)} (run again to resume)",
            file=sys.stderr,
        )
    return 0 if report.ok else 1


def cmd_sweep(args: argparse.Namespace) -> int:
    from agvmarl.experiments import sweep

    algos = sweep.parse_list(args.algos, "algos")
    layouts = sweep.parse_list(args.layouts, "layouts")
    seeds = sweep.parse_seeds(args.seeds)
    return _run_grid(Path(args.out), algos, layouts, seeds, args.preset, args, args.dry_run)


def paper_grid(quick: bool, planners: bool = True) -> tuple[list[str], list[str], list[int], str]:
    """``(algos, layouts, seeds, preset)`` of ``agvmarl reproduce`` (``--quick``: minutes)."""
    from agvmarl.experiments.sweep import PAPER_PLANNERS

    algos = list(PAPER_LEARNERS)
    if planners:
        algos += [f"planner:{n}" for n in PAPER_PLANNERS]
    if quick:
        return algos, ["small"], [0, 1], "quick"
    return algos, ["small", "large"], [0, 1, 2, 3, 4], "paper"


def cmd_reproduce(args: argparse.Namespace) -> int:
    from agvmarl.experiments import heatmap, replay, sources
    from agvmarl.experiments.report import write_report
    from agvmarl.experiments.sweep import algo_dirname

    algos, layouts, seeds, grid = paper_grid(args.quick, not args.no_planners)
    preset = grid
    out = Path(args.out or ("results/quick" if args.quick else "results/paper"))
    print(
        f"reproduce: {', '.join(algos)} on {', '.join(layouts)}, seeds "
        f"{seeds[0]}-{seeds[-1]}, preset {preset} -> {out}"
    )
    status = _run_grid(out, algos, layouts, seeds, preset, args)
    # The paper's Fig. 5: its algorithm against IQL on the large layout (small when quick).
    layout = layouts[-1]
    pick = [
        out / "runs" / layout / algo_dirname(a) / f"seed{seeds[0]}" for a in ("qmix-local", "iql")
    ]
    try:
        chosen = [sources.from_run(p) for p in pick if files(p).config.is_file()]
        if chosen:
            fig, _ = heatmap.heatmaps(chosen, out / "figures" / f"heatmap_{layout}.png")
            print(f"wrote {fig}")
            rec = replay.record(chosen[0], seed=HELD_OUT_SEED)
            first = chosen[0].run_dir
            assert first is not None
            stem = out / "replays" / f"{layout}_{first.parent.name}_{first.name}"
            print(f"wrote {replay.write_gif(rec, stem.with_suffix('.gif'), every=2, fps=15)}")
            print(f"wrote {replay.write_html(rec, stem.with_suffix('.html'))}")
    except AgvmarlError as exc:
        print(f"agvmarl: warning: no heat map / replay: {exc}", file=sys.stderr)
        status = status or 1
    if len(layouts) > 1:  # beyond the paper: every trained run on every layout of the grid
        try:
            table = out / "tables" / "transfer.md"
            _write_transfer(
                [out / "runs"],
                layouts,
                [a.split(":", 1)[1] for a in algos if a.startswith("planner:")],
                table,
                resume=table.with_suffix(".partial.csv").is_file(),  # as the sweep resumes
                rerun="reproduce again",
            )
        except AgvmarlError as exc:
            print(f"agvmarl: warning: no transfer table: {exc}", file=sys.stderr)
            status = status or 1
    html_path, md_path = write_report(out)  # also draws the curves and tables
    print(f"wrote {out / 'figures'}/curves_*, {out / 'tables'}/final.*")
    print(f"wrote {html_path}\nwrote {md_path}")
    _write_marl_eval(out, 5)  # the report's final window
    return status


# ---------------------------------------------------------------------------- figures
def _x_axes() -> list[str]:
    from agvmarl.experiments.plots import X_AXES

    return list(X_AXES)


def cmd_plot(args: argparse.Namespace) -> int:
    from agvmarl.experiments.plots import DEFAULT_X_AXIS, plot_results

    formats = [f.strip().lower() for f in args.format.split(",") if f.strip()]
    bad = [f for f in formats if f not in ("png", "svg", "pdf")]
    if bad or not formats:
        raise ConfigError(f"--format: {args.format!r}; choose from png, svg, pdf")
    _check_windows(args)
    if args.out and Path(args.out).suffix.lower() in (".png", ".svg", ".pdf"):
        raise ConfigError(f"--out {args.out}: a folder for the figures, not a file name")
    for path in plot_results(
        args.results,
        args.out,
        formats=formats,
        smooth=args.smooth,
        final_window=args.final_window,
        reference=_reference(args),
        x_axis=args.x_axis or DEFAULT_X_AXIS,
    ):
        print(f"wrote {path}")
    _write_marl_eval(Path(args.results), args.final_window)
    return 0


def _write_marl_eval(results: Path, final_window: int) -> None:
    """``RESULTS/tables/marl_eval.json`` (:mod:`agvmarl.experiments.marl_eval`), saying which
    runs gave only per-evaluation means."""
    from agvmarl.experiments.marl_eval import write_marl_eval
    from agvmarl.experiments.runs import find_runs

    path, episodes, means = write_marl_eval(find_runs(results), results / "tables", final_window)
    print(
        f"wrote {path} (marl-eval raw data of {len(episodes) + len(means)} learner runs: "
        f"{len(episodes)} per episode, {len(means)} from the means of metrics.csv, having no "
        "episodes.csv)"
    )


def _sources(args: argparse.Namespace, run_specs: list[str]) -> list:
    from agvmarl.experiments import sources

    found = [sources.resolve(r, device=args.device) for r in run_specs]
    if args.layout:  # trained runs on another layout: zero-shot transfer
        found = [s.on(args.layout) for s in found]
    layout = args.layout or (found[0].layout_ref if found else "small")
    planners = (
        args.planner if isinstance(args.planner, list) else ([args.planner] if args.planner else [])
    )
    ref_config = found[0].config if found else None
    found += [sources.from_planner(n, layout, ref_config) for n in planners]
    if args.random:
        found.append(sources.from_random(layout, ref_config, seed=getattr(args, "seed", 0)))
    return found


def cmd_heatmap(args: argparse.Namespace) -> int:
    from agvmarl.experiments.heatmap import heatmaps

    if args.episodes < 1 or args.steps < 1:
        raise ConfigError("--episodes and --steps must be >= 1")
    _check_suffix(args.out, (".png", ".svg", ".pdf"), "--out")
    chosen = _sources(args, args.runs)
    if not chosen:
        raise AgvmarlError("heatmap needs at least one RUN, --planner NAME or --random")
    path, maps = heatmaps(chosen, args.out, args.episodes, args.seed, args.steps, args.scale)
    for m in maps:
        print(
            f"{m.label}: {m.visits.sum():.0f} visits, "
            f"{m.metrics.get('deliveries', float('nan')):.1f} deliveries per episode"
        )
    print(f"wrote {path}")
    return 0


def cmd_scale(args: argparse.Namespace) -> int:
    from agvmarl.experiments import scale
    from agvmarl.experiments.signals import sigterm_as_interrupt
    from agvmarl.experiments.tables import write_section

    if args.workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    if args.address is not None and args.backend != "ray":
        raise ConfigError("--address is for --backend ray (the local backend has no cluster)")
    out = Path(args.out)
    ok = True
    if not args.no_play:
        planners = [p.strip() for p in args.planners.split(",") if p.strip()]
        runs = scale.learner_sources(args.runs)
        cells = scale.build_cells(
            scale.parse_fleets(args.fleets),
            planners,
            runs,
            out,
            episodes=args.episodes,
            seeds=args.seeds,
            steps=args.steps,
            caps=scale.parse_caps(args.cap),
        )
        with sigterm_as_interrupt():
            report = scale.run_study(cells, args.workers, args.backend, args.address)
        print(f"{len(report.ran)} cells played, {len(report.skipped)} skipped (finished)")
        for spec, message in report.failed:
            print(f"agvmarl: error: {spec.name}: {message}", file=sys.stderr)
        ok = report.ok
    groups = scale.read_cells(out)
    written = write_section(
        scale.scale_section(groups), Path(args.tables or out / "tables") / "scale.md"
    )
    formats = [f.strip() for f in args.format.split(",") if f.strip()]
    written += scale.draw_scale(groups, args.figures or out / "figures", formats)
    for path in written:
        print(f"wrote {path}")
    return 0 if ok else 1


def cmd_transfer(args: argparse.Namespace) -> int:
    from agvmarl.experiments.sweep import parse_list

    if args.episodes < 1 or (args.steps is not None and args.steps < 1):
        raise ConfigError("--episodes and --steps must be >= 1")
    layouts = parse_list(args.layouts, "layouts")
    _check_suffix(args.out, (".md",), "--out")  # the CSV goes beside it, as OUT.csv
    _check_planners(args.planner)
    _write_transfer(
        args.sources,
        layouts,
        args.planner,
        Path(args.out),
        args.episodes,
        args.seed,
        args.steps,
        args.device,
        args.resume,
        merge=None if args.merge is None else Path(args.merge),
    )
    return 0


def _write_transfer(
    sources: Sequence[str | Path],
    layouts: Sequence[str],
    planners: Sequence[str],
    out: Path,
    episodes: int = 10,
    seed: int | None = None,
    steps: int | None = None,
    device: str = "cpu",
    resume: bool = False,
    rerun: str = "the same command with --resume",
    merge: Path | None = None,
) -> None:
    """Play every finished learner run under ``sources`` on ``layouts``; write the table.

    Each cell goes to ``<OUT stem>.partial.csv`` as soon as it is played, so an interrupted call
    loses at most the cell in progress and ``resume`` plays only the rest; the finished
    table replaces ``OUT`` and ``OUT.csv`` (an earlier table stays until then). ``merge``:
    an earlier table's CSV whose cells the new table keeps beside this call's (read before
    anything is played, so it may be ``OUT.csv`` itself).
    """
    from agvmarl.experiments.tables import write_section
    from agvmarl.experiments.transfer import (
        append_transfer_csv,
        evaluate_transfer,
        learner_runs,
        read_transfer_csv,
        transfer_section,
    )

    runs = learner_runs(sources)
    if not runs:
        raise AgvmarlError(f"no finished learner runs in {', '.join(map(str, sources))}")
    partial = out.with_suffix(".partial.csv")
    earlier = []
    if merge is not None:
        if not merge.is_file():
            raise AgvmarlError(f"--merge: {merge} is not there (no table to merge into)")
        earlier = read_transfer_csv(merge)
        print(f"merging: {len(earlier)} cells kept from {merge}")
    done = []
    if resume:
        if not partial.is_file():
            raise AgvmarlError(f"--resume: {partial} is not there (nothing to resume)")
        done = read_transfer_csv(partial)
        print(f"resuming: {len(done)} cells kept from {partial}")
    out.parent.mkdir(parents=True, exist_ok=True)
    if not resume:
        partial.unlink(missing_ok=True)
    played = 0

    def show(cell: Any) -> None:
        nonlocal played
        append_transfer_csv(cell, partial)
        played += 1
        print(
            f"{cell.algo} ({cell.trained_on or 'planner'}) on {cell.evaluated_on}: "
            f"{cell.metrics.get('deliveries', float('nan')):.1f} deliveries  [{cell.source}]"
        )

    first = HELD_OUT_SEED if seed is None else seed
    try:
        cells = evaluate_transfer(
            runs, layouts, planners, episodes, first, steps, device, show, done, earlier
        )
    except KeyboardInterrupt:
        print(
            f"agvmarl: {len(done) + played} cells kept in {partial}; {rerun} plays the rest",
            file=sys.stderr,
        )
        raise
    md_path, csv_path = write_section(transfer_section(cells), out)
    partial.unlink(missing_ok=True)
    print(f"wrote {md_path}\nwrote {csv_path}")


def cmd_watch(args: argparse.Namespace) -> int:
    from agvmarl.experiments import replay

    given = sum([args.run is not None, args.planner is not None, bool(args.random)])
    if given != 1:
        raise AgvmarlError("watch needs exactly one of RUN, --planner NAME, --random")
    if not args.gif and not args.html:
        raise AgvmarlError("watch needs --gif FILE and/or --html FILE")
    for flag, ok, rule in (
        ("--steps", args.steps >= 1, ">= 1"),
        ("--every", args.every >= 1, ">= 1"),
        ("--fps", math.isfinite(args.fps) and args.fps > 0, "a number > 0"),
        ("--cell", 4 <= args.cell <= 64, "in 4 … 64 pixels"),
    ):
        if not ok:
            value = getattr(args, flag[2:])
            raise ConfigError(f"{flag} must be {rule}, got {value}")
    _check_suffix(args.gif, (".gif",), "--gif")
    _check_suffix(args.html, (".html", ".htm"), "--html")
    (source,) = _sources(args, [args.run] if args.run else [])
    rec = replay.record(source, seed=args.seed, steps=args.steps)
    last = rec.frames[-1]["metrics"]
    print(
        f"{source.label}: {len(rec.frames) - 1} steps, {last.get('deliveries', 0):.0f} deliveries"
    )
    if args.gif:
        print(f"wrote {replay.write_gif(rec, args.gif, args.fps, args.cell, args.every)}")
    if args.html:
        print(f"wrote {replay.write_html(rec, args.html)}")
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from agvmarl.experiments.runs import collect_runs

    results = collect_runs(args.source, args.dest, args.unfinished, args.force)
    counts: dict[str, int] = {}
    for run, action in results:
        counts[action] = counts.get(action, 0) + 1
        if action in ("copied", "differs"):
            name = f"{run.layout}/{run.algo}/seed{run.seed}"
            print(f"{action:8s} {name}" + (" (kept; --force replaces it)" * (action == "differs")))
        elif action == "unreadable":
            print(f"skipped  {run.status['problem']}; the run was not copied", file=sys.stderr)
    print(", ".join(f"{n} {a}" for a, n in sorted(counts.items())) + f" -> {args.dest}")
    if counts.get("unfinished"):
        print("(unfinished runs are not copied; --unfinished copies them as they are)")
    return 1 if counts.get("differs") or counts.get("unreadable") else 0


def _check_planners(names: Sequence[str]) -> None:
    """Refuse an unknown planner name before any episode is played."""
    from agvmarl.planners import planner_names

    unknown = [n for n in names if n not in planner_names()]
    if unknown:
        raise ConfigError(f"unknown planner {unknown[0]!r}; known: {', '.join(planner_names())}")


def _check_windows(args: argparse.Namespace) -> None:
    if args.smooth < 1 or args.final_window < 1:
        raise ConfigError("--smooth and --final-window must be >= 1")


def _check_suffix(path: str | None, allowed: tuple[str, ...], flag: str) -> None:
    """Refuse an output file type before any episode is played."""
    if path is not None and Path(path).suffix.lower() not in allowed:
        raise ConfigError(f"{flag} {path}: the file must end in {' or '.join(allowed)}")


def cmd_dagger(args: argparse.Namespace) -> int:
    from agvmarl.config import parse_override
    from agvmarl.experiments.dagger import dagger, finetune_command

    _check_planners([args.planner])
    options = dict(parse_override(o) for o in args.options)
    overrides = dict(parse_override(o) for o in args.overrides)
    rows = dagger(
        args.out,
        layout=args.layout,
        algo=args.algo,
        rounds=args.rounds,
        episodes=args.episodes,
        planner=args.planner,
        planner_options=options,
        overrides=overrides,
        seed=args.seed,
        first_seed=args.first_seed,
    )
    print(f"rounds in {Path(args.out) / 'dagger.csv'}; fine-tune with:")
    print(finetune_command(args.out, rows, args.layout, args.algo))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from agvmarl.experiments.report import write_report

    _check_windows(args)
    _check_suffix(args.out, (".html", ".htm"), "--out")
    out_html = Path(args.out) if args.out else None
    out_md = out_html.with_suffix(".md") if out_html else None
    html_path, md_path = write_report(
        args.results, out_html, out_md, args.smooth, args.final_window, _reference(args)
    )
    print(f"wrote {html_path}\nwrote {md_path}")
    return 0
