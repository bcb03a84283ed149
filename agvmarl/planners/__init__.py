"""Classical route planners as :class:`~agvmarl.policy.Policy` objects, and the throughput
bound. NumPy only: nothing here imports torch.

    >>> from agvmarl.planners import make_planner
    >>> from agvmarl.policy import run_episodes
    >>> results = run_episodes(make_planner("pibt"), "small", episodes=2)

Planners:
    ``greedy``  shortest-path descent, ties at random, gives way after ``patience`` steps;
    ``whca``    windowed cooperative A* (window ``window``), replanned every step;
    ``pibt``    priority inheritance with backtracking.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from agvmarl.errors import ConfigError
from agvmarl.planners.greedy import GreedyPlanner
from agvmarl.planners.pibt import PIBTPlanner
from agvmarl.planners.whca import WHCAPlanner
from agvmarl.policy import Policy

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
    try:
        return factory(**options)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"planner {name!r}: {exc}") from exc


__all__ = [
    "PLANNERS",
    "GreedyPlanner",
    "PIBTPlanner",
    "WHCAPlanner",
    "make_planner",
    "planner_names",
]
