"""The learner families: how a run's training step is made (:data:`FAMILIES`).

An algorithm preset names its family with the ``family`` key; :class:`agvmarl.learn.trainer.
Trainer` runs every family through the same lifecycle (run directory, evaluations,
checkpoints, signals). A family is added as a class with the members of
:class:`agvmarl.learn.trainer.Family` plus one line here (and a preset naming it).
"""

from __future__ import annotations

from typing import Any

from agvmarl.learn.bc import BCPPOFamily
from agvmarl.learn.offpolicy import QFamily
from agvmarl.learn.ppo import PPOFamily

# family name (the ``family`` config key) -> its class (the members of
# agvmarl.learn.trainer.Family; Any: a Protocol cannot type a class's static members);
# config validation reads it.
FAMILIES: dict[str, Any] = {"q": QFamily, "ppo": PPOFamily, "bc-ppo": BCPPOFamily}
