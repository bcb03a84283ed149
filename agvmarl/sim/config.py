"""Options of the warehouse simulator, with the defaults of SPEC §1–§7."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Literal

from agvmarl.config import from_mapping, nest, opt, parse_override, to_mapping, warehouse_key
from agvmarl.errors import ConfigError, LayoutError
from agvmarl.limits import MAX_STEPS, check_at_most
from agvmarl.sim.observe import OBSERVATIONS, STATES
from agvmarl.sim.order import ORDERS
from agvmarl.sim.rewards import REWARDS

if TYPE_CHECKING:
    from agvmarl.sim.layout import Layout

# The paper's global state is a 20x20 grid (SPEC §5): layouts that fit keep exactly it, so
# networks trained on them and their results stay valid; larger layouts get their own size.
PAPER_STATE_SIDE = 20


@dataclass(frozen=True)
class WarehouseConfig:
    """Everything that changes what the warehouse does (the layout is passed separately).

    ``n_agents`` and ``station_capacity`` default to ``None``: the number of ``C`` cells and
    ⌈AGVs / stations⌉ of the layout. With that capacity every AGV that lays a shelf down gets
    a new task at once (slots ≥ AGVs), so nobody waits and ``idle`` only matters with a smaller
    ``station_capacity`` (docs/simulator.md, "When AGVs wait at all").

    ``observation``, ``reward`` and ``state`` name entries of the registries
    :data:`~agvmarl.sim.observe.OBSERVATIONS`, :data:`~agvmarl.sim.rewards.REWARDS` and
    :data:`~agvmarl.sim.observe.STATES`; the defaults are the paper's (SPEC §5, §6).
    """

    # Options that no longer exist, with what replaced them (from_mapping names them).
    REPLACED_KEYS: ClassVar[dict[str, str]] = {
        "distance": "distance=shortest is now observation=shortest + reward=shortest "
        "(distance=manhattan: the defaults, observation=paper + reward=paper)",
    }

    n_agents: int | None = opt(None, "AGVs; null: one per charging cell 'C' of the layout")
    station_capacity: int | None = opt(
        None, "open tasks per picking station; null: ceil(AGVs / stations)"
    )
    pick_steps: int = opt(3, "steps an AGV stays PICKING at the entrance")
    max_steps: int = opt(500, "steps of an episode (then it is truncated)")
    agent_order: str = opt(
        "random",
        f"commit order of a step (sim.order.ORDERS): {', '.join(ORDERS)}; random: drawn every "
        "step (SPEC), leaders*: an AGV that enters another's cell commits after it",
    )
    idle: Literal["stay", "return"] = opt(
        "stay", "AGVs without a task: stay, or return to a free charging cell"
    )
    observation: str = opt(
        "paper", f"local observation (sim.observe.OBSERVATIONS): {', '.join(OBSERVATIONS)}"
    )
    reward: str = opt("paper", f"reward (sim.rewards.REWARDS): {', '.join(REWARDS)}")
    state: str = opt("visits", f"global state (sim.observe.STATES): {', '.join(STATES)}")
    state_size: int | None = opt(
        None,
        "side of the global state's square grid (>= the layout's rows, cols); null: "
        f"{PAPER_STATE_SIDE}x{PAPER_STATE_SIDE} if the layout fits, else its rows x cols",
    )
    view_size: int = opt(9, "side of an AGV's local view (odd)")

    def validate(self) -> None:
        for key in (
            "n_agents",
            "station_capacity",
            "pick_steps",
            "max_steps",
            "state_size",
            "view_size",
        ):
            value = getattr(self, key)
            if value is None and key in ("n_agents", "station_capacity", "state_size"):
                continue
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f"{key} must be an integer, got {value!r}")
        if self.n_agents is not None and self.n_agents < 1:
            raise ConfigError(f"n_agents must be >= 1, got {self.n_agents}")
        if self.station_capacity is not None and self.station_capacity < 1:
            raise ConfigError(f"station_capacity must be >= 1, got {self.station_capacity}")
        if self.pick_steps < 0:
            raise ConfigError(f"pick_steps must be >= 0, got {self.pick_steps}")
        if self.max_steps < 1:
            raise ConfigError(f"max_steps must be >= 1, got {self.max_steps}")
        check_at_most(self.max_steps, MAX_STEPS, "max_steps", "agvmarl.limits.MAX_STEPS")
        if self.state_size is not None and self.state_size < 1:
            raise ConfigError(f"state_size must be >= 1, got {self.state_size}")
        if self.view_size < 1 or self.view_size % 2 == 0:
            raise ConfigError(f"view_size must be a positive odd number, got {self.view_size}")
        choices = {"idle": ("stay", "return")}
        for key, allowed in {**choices, **registry_options()}.items():
            value = getattr(self, key)
            if not isinstance(value, str) or value not in allowed:
                raise ConfigError(f"{key} must be one of {', '.join(allowed)}; got {value!r}")

    def __post_init__(self) -> None:
        self.validate()

    def state_grid(self, layout: Layout) -> tuple[int, int]:
        """``(rows, cols)`` of the global state's grid for ``layout``, which sits at its
        top-left corner (SPEC §5): ``state_size`` squared; with ``state_size=None`` the
        paper's 20x20 for a layout that fits in it (zero-padded), else the layout's own
        ``rows x cols`` (e.g. 14x22). LayoutError when an explicit ``state_size`` is
        smaller than the layout."""
        if self.state_size is None:
            if layout.rows <= PAPER_STATE_SIDE and layout.cols <= PAPER_STATE_SIDE:
                return PAPER_STATE_SIDE, PAPER_STATE_SIDE
            return layout.rows, layout.cols
        side = self.state_size
        if layout.rows > side or layout.cols > side:
            raise LayoutError(
                layout.name,
                f"layout is {layout.rows}x{layout.cols}, larger than the {side}x{side} state "
                f"grid of state_size={side} (set state_size >= {max(layout.rows, layout.cols)},"
                " or null: the grid follows the layout)",
            )
        return side, side


def same_warehouse(saved: Any, config: WarehouseConfig, layout: Layout) -> bool:
    """Whether the options ``saved`` (a mapping, e.g. from a checkpoint) make the warehouse
    ``config`` makes on ``layout``: equal, except that ``state_size`` counts by the grid it
    gives there, since earlier versions record ``state_size: 20`` where the default is now
    None (the same 20x20 grid on every layout that fits in it)."""
    mine = to_mapping(config)
    if not isinstance(saved, Mapping) or set(saved) != set(mine):
        return False
    others = [k for k in mine if k != "state_size"]
    if any(saved[k] != mine[k] for k in others):
        return False
    try:
        grid = as_warehouse_config(saved).state_grid(layout)
    except (ConfigError, LayoutError):
        return False
    return grid == config.state_grid(layout)


def registry_options() -> dict[str, tuple[str, ...]]:
    """The options that name an entry of a registry, with the names registered now."""
    return {
        "agent_order": tuple(ORDERS),
        "observation": tuple(OBSERVATIONS),
        "reward": tuple(REWARDS),
        "state": tuple(STATES),
    }


def registry_help() -> str:
    """``"observation: paper, shortest; reward: …"`` for command-line help."""
    return "; ".join(f"{key}: {', '.join(names)}" for key, names in registry_options().items())


def as_warehouse_config(
    config: WarehouseConfig | Mapping[str, Any] | None = None, **options: Any
) -> WarehouseConfig:
    """``config`` (a :class:`WarehouseConfig`, a mapping of its fields, or None for the
    defaults) with keyword ``options`` on top; ConfigError naming a bad key or value."""
    if isinstance(config, WarehouseConfig):
        if not options:
            return config
        base: dict[str, Any] = {k: getattr(config, k) for k in config.__dataclass_fields__}
    elif isinstance(config, Mapping):
        base = dict(config)
    elif config is None:
        base = {}
    else:
        raise ConfigError(
            f"config must be a WarehouseConfig or a mapping of its options, got "
            f"{type(config).__name__}"
        )
    return from_mapping(WarehouseConfig, {**base, **options})


def warehouse_config_from_overrides(texts: Iterable[str]) -> WarehouseConfig:
    """A :class:`WarehouseConfig` from ``--set KEY=VALUE`` texts.

    Keys may be written bare (``pick_steps=5``) or as the learners spell them
    (``env.pick_steps=5``), so one ``--set`` works for ``simulate``, ``baseline`` and
    ``train`` alike. Unknown keys and bad values raise :class:`ConfigError`.
    """
    pairs = []
    for text in texts:
        key, value = parse_override(text)
        pairs.append((warehouse_key(key) or key, value))
    return from_mapping(WarehouseConfig, nest(pairs))
