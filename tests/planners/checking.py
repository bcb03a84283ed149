"""An independent collision checker for planner runs, written from SPEC §1-§4.

It looks only at cell positions before and after each step (and where shelves rested
before it), with the layout's characters for passability: no two AGVs on one cell, no swap,
no jump, no AGV on a wall or picking station, no loaded AGV driving onto a resting shelf.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.core import WarehouseBatch
from agvmarl.sim.episodes import Policy
from agvmarl.sim.layout import Layout, load_layout


@dataclass
class CheckedRun:
    """What a checked run saw. Arrays are per environment ``(B,)``."""

    deliveries: np.ndarray
    second_half: np.ndarray  # deliveries in the second half of the episode
    violations: dict[str, int]
    overridden: int
    env_steps: int


def checked_run(
    policy: Policy,
    layout: str | Layout,
    num_envs: int,
    seed: int | list[int] = 0,
    config: WarehouseConfig | None = None,
) -> CheckedRun:
    """Run one episode in each of ``num_envs`` warehouses, checking every step."""
    lay = load_layout(layout)
    cfg = config or WarehouseConfig()
    if cfg.state_size is not None and max(lay.rows, lay.cols) > cfg.state_size:
        cfg = dataclasses.replace(cfg, state_size=max(lay.rows, lay.cols))
    env = WarehouseBatch(lay, num_envs=num_envs, config=cfg)
    env.reset(seed=seed)
    policy.reset(env)
    text = lay.to_text().splitlines()
    rows, cols = lay.rows, lay.cols
    blocked = np.array([[ch in "#P" for ch in line] for line in text]).ravel()
    violations = {"shared": 0, "swap": 0, "jump": 0, "impassable": 0, "under_shelf": 0}
    overridden = 0
    half = cfg.max_steps // 2
    at_half = np.zeros(num_envs)
    steps = 0
    while True:
        old = env.pos.copy()
        loaded = env.loaded.copy()
        shelf_before = env.shelf[:, : rows * cols].copy()  # where shelves rest now
        actions, order = policy.act(env)
        result = env.step(actions, order=order)
        steps += 1
        new = env.pos
        overridden += int(result.overridden.sum())
        r0, c0 = np.divmod(old, cols)
        r1, c1 = np.divmod(new, cols)
        violations["jump"] += int((np.abs(r1 - r0) + np.abs(c1 - c0) > 1).sum())
        srt = np.sort(new, axis=1)
        violations["shared"] += int((srt[:, 1:] == srt[:, :-1]).sum())
        moved = new != old
        swap = (new[:, :, None] == old[:, None, :]) & (old[:, :, None] == new[:, None, :])
        violations["swap"] += int((swap & moved[:, :, None]).sum())
        violations["impassable"] += int(blocked[new].sum())
        onto = np.take_along_axis(shelf_before, new, axis=1)
        violations["under_shelf"] += int((loaded & moved & onto).sum())
        if steps == half:
            at_half = env.episode_metrics()["deliveries"].copy()
        if result.truncated.all():
            break
    deliveries = env.episode_metrics()["deliveries"]
    return CheckedRun(deliveries, deliveries - at_half, violations, overridden, steps * num_envs)
