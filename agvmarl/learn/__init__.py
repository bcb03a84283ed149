"""Learners (torch): IQL, VDN, QMIX and the paper's QMIX + local loss (SPEC §8); IPPO,
MAPPO and MAPPO + local advantage (the PPO family, ``ppo``).

Modules: ``config`` (TrainConfig, presets), ``networks`` (agent network), ``mixers``
(QMIX, VDN), ``buffer`` (episode replay), ``envs`` (the batched API, PettingZoo adapter),
``rollout`` (ε-greedy collection, the greedy step), ``policy`` (the greedy policy that
evaluation plays, a policy over PettingZoo dicts, loading a run's model), ``learner`` (the
loss), ``trainer`` (the loop and run directory), ``api`` (``train``, ``TrainedRun``),
``export`` (TorchScript / ONNX files), ``cli`` (``agvmarl train|eval|export``).

The names below are loaded on first use so that ``import agvmarl.learn`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "DictPolicy",
    "LearnedPolicy",
    "TrainConfig",
    "TrainedRun",
    "load_learned_policy",
    "load_run",
    "train",
]

_LAZY = {
    "train": "agvmarl.learn.api",
    "TrainedRun": "agvmarl.learn.api",
    "load_run": "agvmarl.learn.api",
    "load_learned_policy": "agvmarl.learn.policy",
    "LearnedPolicy": "agvmarl.learn.policy",
    "DictPolicy": "agvmarl.learn.policy",
    "TrainConfig": "agvmarl.learn.config",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'agvmarl.learn' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
