"""Why a policy trained on ``small`` fails in big warehouses: a diagnostic for the
fleet-size study (docs/results/README.md, "Fleet size").

The distance channel of the ``paper`` observation is ``steps to target / (rows + cols - 2)``,
so one step towards the target changes it by 1/26 on ``small`` but by 1/198 on the 100x100
warehouse: the gradient the network learnt to follow is 7.6 times flatter there. This plays
a trained run (of ``small`` or ``large``) on the study's warehouses with its own observation
and with one whose distance channel is put back on its training layout's scale:
``(d - shift) / R`` (R = 26 for ``small``, 38 for ``large``), clipped to [0, 1], where
``shift = max(0, d_centre - 20)`` keeps the AGV's own cell within the range training
showed it (off-grid cells stay 1, no target stays 0). The observation is registered here,
for this script only; the simulator is not changed.

    python benchmarks/scale_observation_check.py RUN [--fleets 50,100] [--episodes 3]

Prints deliveries per 100 steps, mean over the episodes, for both observations.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import torch

from agvmarl.experiments.scale import fleet_layout
from agvmarl.experiments.sources import from_run
from agvmarl.rundir import HELD_OUT_SEED
from agvmarl.sim.episodes import evaluate
from agvmarl.sim.observe import OBSERVATIONS, LocalView
from agvmarl.sim.state import WarehouseState

REFERENCE_NORM = {"small": 12 + 16 - 2, "large": 20 + 20 - 2}  # rows + cols - 2


class RescaledView(LocalView):
    """The ``paper`` view with its distance channel on the training layout's scale (see
    above; ``reference`` is that layout's rows + cols - 2)."""

    reference = REFERENCE_NORM["small"]

    def __call__(self, env: WarehouseState, out: np.ndarray | None = None) -> np.ndarray:
        obs = super().__call__(env, out)
        norm = self.grid.norm  # rows + cols - 2 of this warehouse
        dist = obs[:, :, 1]  # (B, N, v, v)
        off_grid = dist >= 1.0
        steps = dist * norm
        c = self.view_size // 2
        shift = np.maximum(0.0, steps[:, :, c, c] - 20.0)[:, :, None, None]
        scaled = np.clip((steps - shift) / self.reference, 0.0, 1.0)
        scaled[off_grid] = 1.0
        no_target = (self.distances.rows == 0)[:, :, None, None]
        obs[:, :, 1] = np.where(no_target, 0.0, scaled)
        return obs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("--fleets", default="50,100")
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=500)
    args = parser.parse_args()
    torch.set_num_threads(1)
    OBSERVATIONS["paper-rescaled"] = RescaledView
    source = from_run(args.run)
    RescaledView.reference = REFERENCE_NORM[source.layout_ref]  # the layout it trained on
    for agvs in (int(x) for x in args.fleets.split(",")):
        layout = fleet_layout(agvs)
        for name in ("paper", "paper-rescaled"):
            config = replace(source.config, n_agents=None, max_steps=args.steps, observation=name)
            result = evaluate(source.policy, layout, args.episodes, HELD_OUT_SEED, config)
            rate = 100 * np.mean([e["deliveries"] for e in result.episodes]) / args.steps
            print(f"{agvs:4d} AGVs, observation {name:15s}: {rate:6.1f} deliveries per 100 steps")


if __name__ == "__main__":
    main()
