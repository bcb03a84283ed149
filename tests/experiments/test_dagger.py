"""DAgger rounds (agvmarl dagger): what each round adds to the demos, the aggregated set."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from agvmarl.demos import load_demos
from agvmarl.errors import ConfigError
from agvmarl.experiments.dagger import dagger, finetune_command
from agvmarl.learn.bc import DemoSet, demo_paths
from agvmarl.learn.config import resolve_config

# Tiny clones: a 20-step warehouse, a few cloning steps, narrow networks.
TINY_CLONE = {
    "env.max_steps": 20,
    "bc_steps": 3,
    "bc_batch": 4,
    "obs_hidden": 16,
    "rnn_hidden": 16,
    "head_hidden": 16,
    "critic_hidden": 16,
    "num_envs": 2,
    "minibatches": 1,
    "eval_episodes": 1,
    "threads": 1,
}


def test_a_dagger_round_adds_the_clones_states_labelled_by_the_planner(tmp_path: Path) -> None:
    out = tmp_path / "dagger"
    rows = dagger(out, rounds=1, episodes=2, overrides=TINY_CLONE, first_seed=10, log=False)
    first, second = load_demos(out / "demos-0.npz"), load_demos(out / "demos-1.npz")
    # Round 0: the planner's own episodes; round 1: the clone's, on the next seeds.
    assert first.meta["student"] is None and first.meta["agreement"] == 1.0
    assert second.meta["student"] == "dagger-ppo" and second.meta["teacher"] == "whca"
    assert (first.meta["episode_seeds"], second.meta["episode_seeds"]) == ([10, 11], [12, 13])
    assert first.obs.shape[:2] == second.obs.shape[:2] == (2, 20)
    assert first.meta["warehouse"]["options"]["observation"] == "relative"  # the preset's
    assert not np.array_equal(second.executed, second.action)  # a 3-step clone is no WHCA*
    # The clone of round 1 was fitted to round 0's demos only, without any PPO step.
    clone = resolve_config(overrides={"algo": "dagger-ppo", "bc_demos": "x"})
    assert clone.family == "bc-ppo"
    with (out / "clone-1" / "metrics.csv").open() as f:
        assert [r["env_steps"] for r in csv.DictReader(f)] == ["0"]
    assert "demos-0.npz" in (out / "clone-1" / "config.yaml").read_text()
    assert "demos-1.npz" not in (out / "clone-1" / "config.yaml").read_text()
    with (out / "dagger.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [r["round"] for r in table] == ["0", "1"] and table[0]["player"] == "whca"
    assert float(table[1]["agreement"]) == pytest.approx(second.meta["agreement"], abs=1e-4)
    # Run again: the rounds done are reused, not redone.
    mtime = (out / "demos-1.npz").stat().st_mtime_ns
    again = dagger(out, rounds=1, episodes=2, overrides=TINY_CLONE, first_seed=10, log=False)
    assert (out / "demos-1.npz").stat().st_mtime_ns == mtime
    assert [r.deliveries for r in again] == [r.deliveries for r in rows]
    # Fine-tuning clones all of them: the aggregated set holds both rounds' steps.
    command = finetune_command(out, rows, "small", "dagger-ppo")
    spec = command.split("bc_demos=")[1].split()[0]
    assert demo_paths(spec) == [str(out / "demos-0.npz"), str(out / "demos-1.npz")]
    both = DemoSet([first, second], 0.99)
    assert len(both.action) == 80 and both.state is not None
    # One held-out episode of each part (the last), the rest to train on.
    assert list(both.held_out) == [*range(20, 40), *range(60, 80)]
    assert np.array_equal(both.action[40:], second.action.reshape(40, -1))


def test_only_bc_ppo_runs_clone_without_env_steps() -> None:
    assert resolve_config("dagger-ppo", overrides={"bc_demos": "a", "total_env_steps": 0})
    with pytest.raises(ConfigError, match="total_env_steps must be >= 1"):
        resolve_config("mappo", overrides={"total_env_steps": 0})
    with pytest.raises(ConfigError, match="bc-ppo algorithm"):
        dagger("unused", algo="mappo")
