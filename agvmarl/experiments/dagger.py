"""DAgger (dataset aggregation; Ross, Gordon & Bagnell 2011) for the ``bc-ppo`` family:
``agvmarl dagger --layout small --rounds 3 --out DIR`` (docs/learners.md, "DAgger").

Round 0 records the planner's own episodes (``DIR/demos-0.npz``). Round k >= 1 clones every
demos file so far (a ``bc-ppo`` run of 0 env steps, ``DIR/clone-k``: cloning only, its step-0
evaluation is the clone alone), lets that clone play ``episodes`` episodes while the planner
labels each visited state with its own action (:func:`agvmarl.planners.demos.record_demos`
with ``student``), and writes ``DIR/demos-k.npz``. ``DIR/dagger.csv`` has one row per round:
the rollout's deliveries (round 0: the planner's; then the clone's, greedy), how often the
player's action was the label (``agreement``; on-policy accuracy) and the clone's held-out
accuracy. PPO fine-tuning is then an ordinary run that clones all of them
(:func:`finetune_command`). Episode seeds: round k plays ``first_seed + k * episodes`` …,
so no two rounds share an episode. A stopped command run again reuses the rounds whose
demos file is there.

This is the experiment layer's: it joins the planners (the teacher) and a learner run (the
student), which know nothing of each other.
"""

from __future__ import annotations

import csv
import math
import sys
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from agvmarl import rundir
from agvmarl.config import from_mapping
from agvmarl.demos import load_demos, save_demos
from agvmarl.errors import ConfigError
from agvmarl.experiments.sources import load_policy
from agvmarl.learn.api import train
from agvmarl.learn.config import algo_preset, resolve_config
from agvmarl.planners import make_planner
from agvmarl.planners.demos import record_demos
from agvmarl.sim.config import WarehouseConfig

CSV_NAME = "dagger.csv"


@dataclass
class DaggerRound:
    """One round of :func:`dagger` (a row of ``dagger.csv``)."""

    round: int
    demos: str  # the demos file this round wrote
    player: str  # the planner (round 0) or the clone run that played
    episodes: int
    deliveries: float  # the player's mean deliveries over the round's episodes
    agreement: float  # fraction of AGV-steps the player's action was the planner's label
    clone_held_out_accuracy: float  # the clone's, on the held-out demos it was fitted to
    clone_seconds: float  # wall time of that cloning


def demos_file(out: Path, k: int) -> Path:
    return out / f"demos-{k}.npz"


def dagger(
    out: str | Path,
    layout: str = "small",
    algo: str = "dagger-ppo",
    rounds: int = 3,
    episodes: int = 50,
    planner: str = "whca",
    planner_options: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    seed: int = 0,
    first_seed: int = 5000,
    log: bool = True,
) -> list[DaggerRound]:
    """Run ``rounds`` DAgger rounds into ``out`` (module docstring); returns every round.

    ``overrides``: train config keys (dotted, as ``--set``) of every clone, e.g.
    ``bc_steps``; the demos are recorded in the warehouse their ``env`` makes (the
    preset's ``observation`` included). ``seed``: the clones' run seed.
    """
    if rounds < 0 or episodes < 1:
        raise ConfigError(
            f"dagger: rounds must be >= 0 and episodes >= 1, got {rounds} and {episodes}"
        )
    family = algo_preset(algo).get("family", "q")
    if family != "bc-ppo":
        raise ConfigError(f"dagger clones with a bc-ppo algorithm; {algo} is {family}")
    base = {**dict(overrides or {}), "layout": layout, "seed": seed}
    cfg = resolve_config(algo=algo, overrides={**base, "bc_demos": "-", "total_env_steps": 0})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    warehouse = from_mapping(WarehouseConfig, cfg.env)
    options = dict(planner_options or {})
    rows: list[DaggerRound] = []
    for k in range(rounds + 1):
        path = demos_file(out, k)
        files = [str(demos_file(out, j)) for j in range(k)]
        acc, secs, player, student = math.nan, math.nan, planner, None
        if k > 0:
            clone = out / f"clone-{k}"
            status = rundir.read_status(clone) if clone.is_dir() else {}
            if status.get("state") != "finished":
                over = {**base, "bc_demos": ",".join(files), "total_env_steps": 0}
                train(layout, algo=algo, config=over, out=clone)
                status = rundir.read_status(clone)
            acc = float(status.get("bc_held_out_accuracy", math.nan))
            secs = float(status.get("bc_seconds", math.nan))
            player, student = str(clone), load_policy(clone)
        if path.is_file():  # a stopped command run again: this round is done
            meta = load_demos(path).meta
            deliveries, agreement, n = meta["deliveries"], meta["agreement"], meta["episodes"]
        else:
            teacher = make_planner(planner, **options)
            demos, per_episode = record_demos(
                teacher,
                layout,
                episodes,
                first_seed + k * episodes,
                config=warehouse,
                student=student,
            )
            demos.meta.update(planner_options=options, episodes=episodes, round=k)
            save_demos(path, demos)
            deliveries, agreement, n = demos.meta["deliveries"], demos.meta["agreement"], episodes
        rows.append(DaggerRound(k, str(path), player, n, deliveries, agreement, acc, secs))
        write_rounds(out / CSV_NAME, rows)
        if log:
            print(
                f"agvmarl: dagger round {k}: {player} delivered {deliveries:.1f}, agreement "
                f"with {planner} {agreement:.3f}"
                + ("" if k == 0 else f"; clone held-out accuracy {acc:.3f} ({secs:.0f} s)"),
                file=sys.stderr,
            )
    return rows


def write_rounds(path: Path, rows: list[DaggerRound]) -> None:
    """``dagger.csv``: one row per round (the fields of :class:`DaggerRound`)."""
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(DaggerRound.__dataclass_fields__))
        w.writeheader()
        for r in rows:
            row = asdict(r)
            w.writerow({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()})


def finetune_command(out: str | Path, rounds: list[DaggerRound], layout: str, algo: str) -> str:
    """The ``agvmarl train`` command that clones every round's demos, then runs PPO."""
    files = ",".join(r.demos for r in rounds)
    return (
        f"agvmarl train --algo {algo} --layout {layout} --seed 0 --set bc_demos={files} "
        f"--out {Path(out) / 'finetune'}"
    )
