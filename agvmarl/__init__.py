"""agvmarl: multi-agent reinforcement learning route control of AGVs in warehouses.

``import agvmarl`` stays cheap (no torch, no PettingZoo): the PettingZoo factories
:func:`parallel_env` and :func:`env` are loaded on first use.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"
__all__ = ["__version__", "env", "parallel_env", "train"]

_LAZY = {
    "env": "agvmarl.pettingzoo_env",
    "parallel_env": "agvmarl.pettingzoo_env",
    "train": "agvmarl.learn.api",  # torch is imported on first use only
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'agvmarl' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
