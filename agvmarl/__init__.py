"""agvmarl: multi-agent reinforcement learning route control of AGVs in warehouses.

``import agvmarl`` stays cheap (no torch, no PettingZoo, no Gymnasium): the PettingZoo
factories :func:`parallel_env` and :func:`env` are loaded on first use, and the Gymnasium ids
``agvmarl/small-v0``, ``agvmarl/large-v0`` and ``agvmarl/warehouse-v0``
(:mod:`agvmarl.gym_env`) are registered as soon as Gymnasium is imported too, before or after
agvmarl.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from types import ModuleType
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
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'agvmarl' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _CallAfterExec:
    """A loader that runs the real one, puts it back on the module, then calls ``callback``."""

    def __init__(self, loader: Any, callback: Callable[[], None]) -> None:
        self._loader = loader
        self._callback = callback

    def create_module(self, spec: Any) -> ModuleType | None:
        return self._loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        self._loader.exec_module(module)
        module.__loader__ = self._loader  # from here on the module looks untouched
        if module.__spec__ is not None:
            module.__spec__.loader = self._loader
        try:
            self._callback()
        except Exception as exc:  # never break the user's import because of agvmarl
            import warnings

            warnings.warn(f"agvmarl: after importing {module.__name__}: {exc!r}", stacklevel=2)

    def __getattr__(self, name: str) -> Any:  # is_package, get_resource_reader, …
        return getattr(self._loader, name)


class _AfterImport:
    """A one-shot ``sys.meta_path`` finder: when module ``name`` is first imported, it lets
    the other finders find it and wraps the loader so that ``callback`` runs once the module
    has been executed."""

    def __init__(self, name: str, callback: Callable[[], None]) -> None:
        self.name = name
        self.callback = callback

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> Any:
        if fullname != self.name:
            return None
        sys.meta_path.remove(self)
        for finder in sys.meta_path:
            find = getattr(finder, "find_spec", None)
            spec = find(fullname, path, target) if find is not None else None
            if spec is not None:
                if spec.loader is not None and hasattr(spec.loader, "exec_module"):
                    spec.loader = _CallAfterExec(spec.loader, self.callback)
                return spec
        return None


def _when_imported(name: str, callback: Callable[[], None]) -> None:
    """Call ``callback`` now if module ``name`` is imported, else right after its import."""
    if name in sys.modules:
        callback()
    else:
        sys.meta_path.insert(0, _AfterImport(name, callback))


def _register_gym_envs() -> None:
    importlib.import_module("agvmarl.gym_env").register_envs()


# Registering with Gymnasium needs Gymnasium (180 ms to import), which `import agvmarl` must
# not pay; Gymnasium ≥ 1.0 has no plugin entry points, so the ids are added when it loads.
_when_imported("gymnasium", _register_gym_envs)
