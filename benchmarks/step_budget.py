"""Where the AGV-steps of a controller go: per status, the share of AGV-steps that bring the
AGV closer to its target (or reach it), that stop with a target, and that move away from it
(shortest-path distance, the one the ``relative`` observation shows).

    python benchmarks/step_budget.py --layout small --episodes 20 planner:whca RUN_DIR ...

A step away costs a step back, so a controller's *waste* is ``stop + 2 * away`` of its
AGV-steps; every delivery needs the same closer steps whoever drives (the tasks are drawn by
the warehouse), so a controller with waste w_c delivers at most about ``(1 - w_c)`` / ``(1 -
w)`` times one with waste w. Learned runs play under their own warehouse options with
``--order`` as the commit order (default: the run's). ``--cells FILE`` also writes, per
controller, status and kind, the AGV-steps per episode that start on each cell (where the
waste is: e.g. beside the picking stations).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
from rows import write_rows  # benchmarks/rows.py

from agvmarl.experiments.sources import resolve
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.tasks import STATUS_NAMES

KINDS = ("closer", "stop", "away")


def budget(spec: str, layout: str, episodes: int, seed: int, order: str | None) -> dict:
    """``{status: {kind: share of all AGV-steps}}``, the mean deliveries, and ``cells``:
    ``(statuses, kinds, H, W)`` AGV-steps per episode by the cell they start on."""
    src = resolve(spec, layout)
    cfg = src.config if order is None else dataclasses.replace(src.config, agent_order=order)
    if spec.startswith("planner:"):  # a planner reads no observation: one with the distances
        cfg = dataclasses.replace(cfg, observation="relative")
    env = WarehouseBatch(src.layout, num_envs=episodes, config=cfg)
    env.reset(seed=list(range(seed, seed + episodes)))
    src.policy.reset(env)
    counts = np.zeros((len(STATUS_NAMES), len(KINDS)))
    cells = np.zeros((len(STATUS_NAMES), len(KINDS), env.n_cells))
    shortest = env.distances["shortest"]
    while not (env.t >= cfg.max_steps).all():
        status, target, pos = env.status.copy(), env.target.copy(), env.pos.copy()
        before = shortest.now(env.pos).copy()
        actions, commit = src.policy.act(env)
        env.step(actions, commit)
        delta = np.round((shortest.now(env.pos) - before) * env.grid.norm)
        same = env.target == target  # a reached target is replaced: that step counts closer
        kind = np.where(~same | (delta < 0), 0, np.where(delta == 0, 1, 2))
        np.add.at(counts, (status.ravel(), kind.ravel()), 1)
        np.add.at(cells, (status.ravel(), kind.ravel(), pos.ravel()), 1)
    counts /= counts.sum()
    deliveries = float(env.episode_metrics()["deliveries"].mean())
    table = {STATUS_NAMES[s]: dict(zip(KINDS, counts[s], strict=True)) for s in range(len(counts))}
    per_cell = cells.reshape(*cells.shape[:2], env.layout.rows, env.layout.cols) / episodes
    return {"deliveries": deliveries, "shares": table, "cells": per_cell}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("controllers", nargs="+", help="planner:NAME or learner run directories")
    p.add_argument("--layout", default="small")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=10_000)
    p.add_argument("--order", default=None, help="commit order for learned runs")
    p.add_argument("--out", type=Path, default=None, help="CSV to write")
    p.add_argument("--cells", type=Path, default=None, help="CSV of the per-cell counts")
    args = p.parse_args()
    rows, cell_rows = [], []
    for spec in args.controllers:
        order = None if spec.startswith("planner:") else args.order
        result = budget(spec, args.layout, args.episodes, args.seed, order)
        shares = result["shares"]
        stop = sum(v["stop"] for k, v in shares.items() if k not in ("PICKING", "WAITING"))
        away = sum(v["away"] for v in shares.values())
        row = {
            "controller": spec,
            "agent_order": order or "own",
            "deliveries": round(result["deliveries"], 2),
            "stop_with_target": round(float(stop), 4),
            "away": round(float(away), 4),
            "waste": round(float(stop + 2 * away), 4),
        }
        for status, kinds in shares.items():
            if status == "WAITING":
                continue
            for kind, share in kinds.items():
                row[f"{status}_{kind}"] = round(float(share), 4)
        rows.append(row)
        print({k: row[k] for k in list(row)[:6]}, flush=True)
        for (s, k, r, c), n in np.ndenumerate(result["cells"]):
            if n and KINDS[k] != "closer" and STATUS_NAMES[s] not in ("PICKING", "WAITING"):
                cell_rows.append({"controller": spec, "status": STATUS_NAMES[s],
                                  "kind": KINDS[k], "row": r, "col": c,
                                  "per_episode": round(float(n), 2)})  # fmt: skip
    if args.out:
        write_rows(args.out, rows)
    if args.cells:
        write_rows(args.cells, cell_rows)


if __name__ == "__main__":
    main()
