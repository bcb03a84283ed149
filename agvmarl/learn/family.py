"""What a learner family is to the trainer: the :class:`Family` protocol, its
:class:`Budget` and the run's :class:`Timers` (a module of its own: the families and the
trainer both import it)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import torch

from agvmarl.learn.config import TrainConfig
from agvmarl.learn.envs import BatchedEnv, EnvSpec


@dataclass(frozen=True)
class Budget:
    """A family's budget and cadences, in its own ``unit`` (its :meth:`Family.clock`)."""

    total: int
    eval_every: int
    checkpoint_every: int
    unit: str  # "training steps" or "env steps"


class Family(Protocol):
    """What :class:`Trainer` needs of a learner family (``agvmarl.learn.families``)."""

    memory_advice: str
    collector: Any  # env_steps, sim_time, sim_cpu, act_time; state_dict for last.pt

    @property
    def agent(self) -> torch.nn.Module: ...
    @property
    def optimizer(self) -> torch.optim.Optimizer: ...
    @staticmethod
    def memory_estimate(cfg: TrainConfig, spec: EnvSpec, env: BatchedEnv) -> dict[str, int]: ...
    def budget(self) -> Budget: ...
    def clock(self, step: int) -> int: ...
    def train_step(self) -> dict[str, float] | None: ...
    def waiting_text(self) -> str: ...
    def bar_text(self) -> str: ...
    def close(self) -> None: ...
    def status(self) -> dict[str, Any]: ...
    def log(self, writer: Any, step: int) -> None: ...
    def modules(self) -> dict[str, torch.nn.Module | None]: ...
    def model_state(self) -> dict[str, Any]: ...
    def before_checkpoint(self) -> None: ...
    def state_dict(self) -> dict[str, Any]: ...
    def load_state_dict(self, d: dict[str, Any]) -> bool: ...


@dataclass
class Timers:
    """Seconds spent per part of the run (sim = inside the environment)."""

    sim: float = 0.0
    act: float = 0.0
    sample: float = 0.0
    update: float = 0.0
    eval: float = 0.0
    eval_sim: float = 0.0
    eval_sim_cpu: float = 0.0
    eval_cpu: float = 0.0
    update_cpu: float = 0.0  # CPU seconds of the main thread (= wall on an idle machine)
    main_cpu: float = 0.0
    store: float = 0.0
    checkpoint: float = 0.0
