"""Several runs' actors as one decentralised policy: each AGV averages the networks'
log-softmax scores for its own observation; played on held-out episodes next to each
network alone (with ``--unstick-after``, as ``agvmarl eval``).

    python benchmarks/ensemble_eval.py --episodes 50 --unstick-after 2 RUN_DIR ...

Every run must share the warehouse (layout and options) of the first.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch

from agvmarl.learn.api import load_run
from agvmarl.learn.policy import LearnedPolicy
from agvmarl.learn.rollout import greedy_q
from agvmarl.sim.episodes import evaluate


class EnsemblePolicy(LearnedPolicy):
    """Every network scores every environment; the scores are their mean log-softmax."""

    def reset(self, env: Any) -> None:
        networks = self.agents
        self.agents = networks[:1]  # the base class would split the batch between them
        super().reset(env)
        self.agents = networks
        self.hidden = [a.init_hidden(env.num_envs, self.device, env.n_agents) for a in networks]

    def q_values(self, env: Any) -> np.ndarray:
        if self.hidden is None or self._batch != (env.num_envs, env.n_agents):
            self.reset(env)
        assert self.hidden is not None
        obs = env.observations()
        total = np.zeros((env.num_envs, env.n_agents, env.n_actions), dtype=np.float32)
        for k, agent in enumerate(self.agents):
            q, self.hidden[k] = greedy_q(agent, obs, self.hidden[k], self.device)
            total += torch.log_softmax(torch.from_numpy(q), -1).numpy()
        return total / len(self.agents)


def deliveries(policy: LearnedPolicy, make: Any, episodes: int, seed: int) -> np.ndarray:
    result = evaluate(policy, make, episodes, list(range(seed, seed + episodes)))
    return np.array([e["deliveries"] for e in result.episodes])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("runs", nargs="+", help="learner run directories")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=10_000)
    p.add_argument("--unstick-after", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(1)
    runs = [load_run(r) for r in args.runs]
    make = runs[0].env.make
    rows = [(str(r.path), LearnedPolicy(r.agent, unstick_after=args.unstick_after)) for r in runs]
    ensemble = EnsemblePolicy([r.agent for r in runs], unstick_after=args.unstick_after)
    rows.append((f"ensemble of {len(runs)}", ensemble))
    for label, policy in rows:
        d = deliveries(policy, make, args.episodes, args.seed)
        half = 1.96 * d.std(ddof=1) / np.sqrt(d.size)
        print(f"{label}: {d.mean():.2f} ± {half:.2f} (min {d.min():.0f})", flush=True)


if __name__ == "__main__":
    main()
