"""Configurations shared by the test packages: a learner run that trains in seconds."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

# A few training steps on `small` with 20-step episodes and tiny networks.
TINY: dict[str, Any] = {
    "env": {"max_steps": 20},
    "num_envs": 2,
    "rollout_steps": 2,
    "learning_starts": 2,
    "batch_size": 4,
    "chunk_len": 5,
    "burn_in": 2,
    "obs_channels": [4],
    "obs_hidden": 16,
    "rnn_hidden": 16,
    "head_hidden": 16,
    "state_channels": [4],
    "state_embed": 16,
    "mixing_embed": 8,
    "hypernet_hidden": 16,
    "total_steps": 8,
    "eval_every": 2,
    "eval_episodes": 2,
    "eval_batch": 2,
    "log_every": 2,
    "checkpoint_every": 4,
    "target_update_interval": 3,
    "epsilon_anneal_steps": 200,
    "buffer_size": 50,
    "threads": 1,
}


def tiny_train_command(out: Path, *extra: str) -> list[str]:
    """``python -m agvmarl.cli train`` of a :data:`TINY` run into ``out`` (a real process)."""
    sets = [f"--set={k}={json.dumps(v)}" for k, v in TINY.items() if k != "env"]
    argv = ["train", "--out", str(out), "--no-progress", "--set", "env.max_steps=20", *sets]
    return [sys.executable, "-m", "agvmarl.cli", *argv, *extra]
