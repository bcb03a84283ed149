"""Real learning: ~15 s of CPU training of qmix-local beat random valid actions clearly."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from agvmarl.learn.api import train
from agvmarl.sim.config import WarehouseConfig
from agvmarl.sim.episodes import RandomPolicy, evaluate
from agvmarl.sim.layout import generate_layout

EPISODES = 10
MAX_STEPS = 100


def test_qmix_local_beats_random_on_a_small_generated_warehouse(tmp_path: Path) -> None:
    layout = generate_layout(block_rows=2, block_cols=3, stations=2, chargers=4, seed=3)
    path = tmp_path / "tiny.txt"
    path.write_text(layout.to_text())
    env = {"max_steps": MAX_STEPS}
    random = evaluate(
        RandomPolicy(0), str(path), episodes=EPISODES, seed=10_000, config=WarehouseConfig(**env)
    )
    random_deliveries = random.mean["deliveries"]

    start = time.perf_counter()
    run = train(
        str(path),
        algo="qmix-local",
        config={
            "env": env,
            "total_steps": 300,
            "num_envs": 8,
            "rollout_steps": 4,
            "learning_starts": 8,
            "batch_size": 8,
            "chunk_len": 20,
            "burn_in": 5,
            "epsilon_anneal_steps": 3000,
            "eval_every": 50,
            "eval_batch": 4,
            "target_update_interval": 50,
            "lr": 1e-3,
            "threads": 1,
        },
        out=tmp_path / "run",
    )
    elapsed = time.perf_counter() - start
    result = run.evaluate(episodes=EPISODES, seed=10_000)
    learned = np.array([e["deliveries"] for e in result.episodes])
    print(
        f"random {random_deliveries:.1f}, learned {learned.mean():.1f} deliveries per "
        f"episode ({elapsed:.0f} s of training)"
    )
    assert result.mean["collisions"] == 0
    # A clear margin on the mean, and better than random in most episodes.
    assert learned.mean() >= 4 * random_deliveries + 4
    assert (learned > random_deliveries).mean() >= 0.8
