"""Golden trajectories: a digest of every step of random-valid and planner episodes.

Recorded before the simulator was split into its modules (issue 13) and kept as the proof
that refactors leave behaviour bit-identical. The ``random_*`` cases draw from this file's
own generator and still hold the digests of then. The planner cases (``pibt_*``,
``whca_small``, ``greedy_large``) and the CLI JSON files beside this one were recorded anew
for issue 17, on purpose: the planners' and ``simulate``'s random policy's draws became
per environment (an episode depends on its own seed only), and planners report gridlocks.
``python tests/golden/trajectories.py`` prints the digests; ``--write`` stores them in
``tests/golden/trajectories.json``. The test in ``tests/sim/test_golden.py`` recomputes them
and compares.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

from agvmarl.sim.core import WarehouseBatch

GOLDEN = Path(__file__).with_name("trajectories.json")

# (name, layout, warehouse options, controller, episodes, seed, steps)
CASES = (
    ("random_small", "small", {}, "random", 3, 7, 500),
    ("random_large", "large", {}, "random", 3, 7, 500),
    ("random_small_rich", "small", {"state": "rich", "idle": "return"}, "random", 2, 11, 200),
    ("pibt_small", "small", {}, "pibt", 2, 3, 500),
    ("pibt_large", "large", {}, "pibt", 2, 3, 300),
    ("whca_small", "small", {}, "whca", 2, 5, 150),
    ("greedy_large", "large", {}, "greedy", 2, 5, 200),
)


def digest(layout: str, options: dict, controller: str, episodes: int, seed: int, steps: int):
    """sha256 over every step's observations, state, masks, rewards and ground truth."""
    env = WarehouseBatch(layout, num_envs=episodes, **options)
    env.reset(seed=seed)
    h = hashlib.sha256()
    rng = np.random.default_rng(seed)
    policy = None
    if controller != "random":
        from agvmarl.planners import make_planner

        policy = make_planner(controller, seed=seed)
        policy.reset(env)

    def feed(*arrays: np.ndarray) -> None:
        for a in arrays:
            h.update(np.ascontiguousarray(a).tobytes())

    for _ in range(steps):
        feed(env.observations(), env.state(), env.state_mask())
        feed(env.pos, env.heading, env.status, env.target, env.loaded, env.shelf)
        if policy is None:
            actions, masks = env.choose(rng.random((env.num_envs, env.n_agents, 5)))
            feed(masks)
            order = None
        else:
            actions, order = policy.act(env)
        feed(actions)
        result = env.step(actions, order=order)
        feed(result.rewards, result.global_reward, result.overridden, result.truncated)
        if result.truncated.all():
            break
    metrics = env.episode_metrics()
    feed(*(metrics[k] for k in sorted(metrics)))
    return h.hexdigest()


def compute() -> dict[str, str]:
    return {case[0]: digest(*case[1:]) for case in CASES}


if __name__ == "__main__":
    values = compute()
    print(json.dumps(values, indent=2))
    if "--write" in sys.argv:
        GOLDEN.write_text(json.dumps(values, indent=2) + "\n")
