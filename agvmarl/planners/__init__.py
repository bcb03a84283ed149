"""Classical route planners as :class:`~agvmarl.sim.episodes.Policy` objects, and the
throughput bound. NumPy only: nothing here imports torch.

    >>> from agvmarl.planners import make_planner
    >>> from agvmarl.sim.episodes import evaluate
    >>> results = evaluate(make_planner("pibt"), "small", episodes=2)

Planners:
    ``greedy``  shortest-path descent, ties at random, gives way after ``patience`` steps;
    ``whca``    windowed cooperative A* (window ``window``), replanned every step;
    ``pibt``    priority inheritance with backtracking.

Every planner's random draws are counter-based per environment
(:func:`agvmarl.sim.episodes.policy_uniform`), so an episode depends on its own seed only,
not on the batch it is played in. Every planner notices gridlocks (no AGV moved for
``gridlock_steps`` steps, default 20, while one has a task) and reports them in the episode
metrics ``gridlocks`` and ``frozen_steps``; greedy and WHCA* then let PIBT plan that warehouse
for ``gridlock_steps`` steps (``recover``, default true).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from agvmarl.config import check_seed
from agvmarl.errors import ConfigError
from agvmarl.planners.greedy import GreedyPlanner
from agvmarl.planners.pibt import PIBTPlanner
from agvmarl.planners.whca import WHCAPlanner
from agvmarl.sim.episodes import Policy

PLANNERS: dict[str, Callable[..., Policy]] = {
    "greedy": GreedyPlanner,
    "whca": WHCAPlanner,
    "pibt": PIBTPlanner,
}


def planner_names() -> tuple[str, ...]:
    """Names :func:`make_planner` accepts."""
    return tuple(PLANNERS)


def make_planner(name: str, **options: Any) -> Policy:
    """A planner by name with its options (e.g. ``make_planner("whca", window=12)``).

    Raises:
        ConfigError: unknown planner, unknown option or a bad option value.
    """
    factory = PLANNERS.get(str(name))
    if factory is None:
        raise ConfigError(f"unknown planner {name!r}; known planners: {', '.join(PLANNERS)}")
    params = inspect.signature(factory).parameters
    unknown = sorted(set(options) - set(params))
    if unknown:
        raise ConfigError(
            f"planner {name!r} has no option {unknown[0]!r}; its options: "
            f"{', '.join(params) or 'none'}"
        )
    for key, value in options.items():
        _check_option(name, key, value, params[key])
    try:
        return factory(**options)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"planner {name!r}: {exc}") from exc


def _check_option(planner: str, key: str, value: Any, param: inspect.Parameter) -> None:
    """Integer options get integers (not ``true`` or ``1.5``), switches ``true`` or
    ``false``; seeds are in 0 … 2**63-1."""
    what = f"planner {planner!r} option {key}"
    if key == "seed":
        check_seed(value, what)
        return
    default = param.default
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{what} must be true or false, got {value!r}")
        return
    if isinstance(default, int):
        if value is None and "None" in str(param.annotation):
            return
        if isinstance(value, bool) or not isinstance(value, int):
            allowed = "an integer or null" if "None" in str(param.annotation) else "an integer"
            raise ConfigError(f"{what} must be {allowed}, got {value!r}")


__all__ = [
    "PLANNERS",
    "GreedyPlanner",
    "PIBTPlanner",
    "WHCAPlanner",
    "make_planner",
    "planner_names",
]
