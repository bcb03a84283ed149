"""Learner throughput and replay memory on the built-in layouts.

For each layout, a short qmix-local training run with the default config (plus ``--set``
overrides) is timed as a whole: env-steps/s, seconds per training step (the gradient update
alone and the whole loop per step), the share of wall time spent inside the simulator and
where the rest goes. Then the replay memory per episode is measured on episodes collected
with ε-greedy actions (``--epsilon``) by the run's network and extrapolated to 5 000 episodes.

    OMP_NUM_THREADS=2 python benchmarks/bench_learners.py [--layouts small,large]
        [--steps 200] [--set key=value ...] [--json out.json]

CPU seconds (``time.process_time``) are reported next to wall seconds: on a shared machine
the wall clock also counts other people's processes.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from agvmarl.config import parse_override
from agvmarl.learn.buffer import EpisodeBuffer
from agvmarl.learn.config import resolve_config
from agvmarl.learn.envs import env_factory
from agvmarl.learn.rollout import Collector
from agvmarl.learn.trainer import Trainer


def bench_training(layout: str, steps: int, overrides: dict) -> dict:
    cfg = resolve_config(
        "qmix-local",
        overrides={
            "layout": layout,
            "total_steps": steps,
            "checkpoint_every": 10**9,
            **overrides,
        },
    )
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, env_factory(layout, cfg.env), Path(tmp) / "run", progress=False)
        cpu0, wall0 = time.process_time(), time.perf_counter()
        status = trainer.run()
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
        buffer = trainer.buffer
        t = status["timings_s"]
        prefill_env_steps = cfg.learning_starts * 500
        return {
            "layout": layout,
            "training_steps": status["training_step"],
            "env_steps": status["env_steps"],
            "wall_s": round(wall, 1),
            "cpu_s": round(cpu, 1),
            "env_steps_per_s": round(status["env_steps"] / wall, 1),
            "update_s_per_step": round(t["update"] / steps, 4),
            "sample_s_per_step": round(t["sample"] / steps, 4),
            "loop_s_per_step": round(wall / steps, 4),
            "sim_fraction": status["sim_fraction"],
            "cpu_update_s_per_step": status["main_thread_cpu_s"]["update_per_training_step"],
            "cpu_sim_fraction": status["main_thread_cpu_s"]["sim_fraction"],
            "cpu_main_thread_s": status["main_thread_cpu_s"]["total"],
            "timings_s": t,
            "prefill_env_steps": prefill_env_steps,
            "replay_bytes_per_episode": round(buffer.nbytes / max(len(buffer), 1)),
            "agent": trainer.learner.agent,
            "cfg": cfg,
        }


def bench_memory(layout: str, agent: torch.nn.Module, cfg, epsilon: float, episodes: int) -> dict:
    env = env_factory(layout, cfg.env).make(episodes)
    col = Collector(env, agent, torch.device("cpu"), 123, np.random.default_rng(0))
    done: list = []
    while not done:  # one batch of complete episodes
        done = col.collect(1, epsilon)
    batch = done[0]
    buf = EpisodeBuffer(
        5000,
        env.n_agents,
        env.n_actions,
        env.obs_shape,
        env.state_shape,
        block=cfg.replay_block,
        compression=cfg.replay_compression,
        float_bits=cfg.replay_float_bits,
    )
    t0 = time.process_time()
    buf.add(batch)
    add_s = (time.process_time() - t0) / episodes
    per = buf.nbytes / len(buf)
    raw = (batch.obs[0].nbytes + batch.state[0].nbytes) * 0.5  # as float16
    return {
        "layout": layout,
        "epsilon": epsilon,
        "bytes_per_episode": round(per),
        "gib_for_5000": round(per * 5000 / 2**30, 3),
        "float16_obs_state_bytes_per_episode": round(raw),
        "compress_cpu_s_per_episode": round(add_s, 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--layouts", default="small,large")
    ap.add_argument("--steps", type=int, default=200, help="training steps per layout")
    ap.add_argument("--epsilon", type=float, nargs="+", default=[1.0, 0.05])
    ap.add_argument("--episodes", type=int, default=8, help="episodes for the memory figure")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="LAYOUT=RUN",
        help="measure replay memory on episodes of this trained run's network instead",
    )
    args = ap.parse_args()
    overrides = dict(parse_override(o) for o in args.overrides)
    models = dict(m.split("=", 1) for m in args.model)
    load = os.getloadavg()
    results = {"threads": torch.get_num_threads(), "load_before": load, "runs": [], "memory": []}
    for layout in args.layouts.split(","):
        run = bench_training(layout, args.steps, overrides)
        agent, cfg = run.pop("agent"), run.pop("cfg")
        if layout in models:
            from agvmarl.learn.policy import load_model

            _, agent, _ = load_model(models[layout])
        results["runs"].append(run)
        print(json.dumps(run))
        for eps in args.epsilon:
            mem = bench_memory(layout, agent, cfg, eps, args.episodes)
            mem["network"] = models.get(layout, "this benchmark's run")
            results["memory"].append(mem)
            print(json.dumps(mem))
    results["load_after"] = os.getloadavg()
    print(
        "\n| layout | training steps | env-steps/s | update s/step (wall / CPU) | "
        "sample wait s/step | loop s/step | sim share (wall / CPU) | wall s | CPU s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results["runs"]:
        print(
            f"| {r['layout']} | {r['training_steps']} | {r['env_steps_per_s']} | "
            f"{r['update_s_per_step']} / {r['cpu_update_s_per_step']} | "
            f"{r['sample_s_per_step']} | {r['loop_s_per_step']} | "
            f"{r['sim_fraction']:.1%} / {r['cpu_sim_fraction']:.1%} | {r['wall_s']} | "
            f"{r['cpu_s']} |"
        )
    print(
        "\n| layout | network | ε | bytes/episode | GiB for 5000 | "
        "float16 obs+state bytes/episode |"
    )
    print("|---|---|---|---|---|---|")
    for m in results["memory"]:
        print(
            f"| {m['layout']} | {m['network']} | {m['epsilon']} | {m['bytes_per_episode']} | "
            f"{m['gib_for_5000']} | {m['float16_obs_state_bytes_per_episode']} |"
        )
    print(f"\nload average before/after: {load} / {results['load_after']}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
