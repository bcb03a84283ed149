"""Demonstrations: what a teacher (a planner) did, as data for behaviour cloning.

A demos file (``.npz``, written by ``agvmarl baseline --demos FILE``, read by the ``bc-ppo``
learner) holds E full episodes of T steps of N AGVs with A actions, time second::

    obs         (E, T, N, *obs)    float16  each AGV's observation (the run's observation)
    state       (E, T, *state)     float16  the global state (for a central critic)
    mask        (E, T, N)          uint8    the sequential mask the executed action was
                                            valid under (bit a: action a), see below
    state_mask  (E, T, N)          uint8    the state mask (SPEC §4), bits likewise
    action      (E, T, N)          uint8    the teacher's action (overridden: STOP), the label
    executed    (E, T, N)          uint8    the action played (= action without noise)
    reward      (E, T, N)          float32  each AGV's reward
    team        (E, T)             float32  the team reward
    terminated  (E, T)             bool     the episode ended by termination at step t
    truncated   (E, T)             bool     ... by the time limit
    meta        ()                 str      JSON: format, teacher, seeds, ``warehouse``

``warehouse`` (:func:`warehouse_identity`) is the layout's text and every warehouse option;
a learner refuses a file whose ``warehouse`` is not its environment's
(:func:`check_same_warehouse`). Observations are stored as float16: the 0/1 channels
exactly, the distance channel (k / D) to 2.5e-4. This module is top-level (numpy only):
the planners write demos, the learners read them, and neither imports the other.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agvmarl.config import to_mapping
from agvmarl.errors import ConfigError

DEMOS_FORMAT = 1


def pack_masks(mask: np.ndarray) -> np.ndarray:
    """``(..., A)`` bool (A <= 8) -> ``(...)`` uint8, bit a set where action a is valid."""
    if mask.shape[-1] > 8:
        raise ValueError(f"pack_masks packs at most 8 actions, got {mask.shape[-1]}")
    return np.packbits(mask.astype(bool), axis=-1, bitorder="little")[..., 0]


def unpack_masks(bits: np.ndarray, n_actions: int) -> np.ndarray:
    """Inverse of :func:`pack_masks`: ``(...)`` uint8 -> ``(..., n_actions)`` bool."""
    return np.unpackbits(bits[..., None], axis=-1, count=n_actions, bitorder="little").astype(bool)


@dataclass
class Demos:
    """Episodes of a teacher (shapes in the module docstring; masks unpacked, bool
    ``(E, T, N, A)``)."""

    obs: np.ndarray
    state: np.ndarray | None
    mask: np.ndarray
    state_mask: np.ndarray
    action: np.ndarray
    executed: np.ndarray
    reward: np.ndarray
    team: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return int(self.action.shape[0])

    @property
    def steps(self) -> int:
        """Steps per episode, T."""
        return int(self.action.shape[1])

    @property
    def n_actions(self) -> int:
        return int(self.mask.shape[-1])


def warehouse_identity(env: Any) -> dict[str, Any]:
    """What makes ``env``'s warehouse (a ``WarehouseBatch``: its ``layout`` and ``config``):
    ``{"layout": layout text, "options": every warehouse option}``. ConfigError for an
    environment without them (demos are of our warehouse)."""
    layout, config = getattr(env, "layout", None), getattr(env, "config", None)
    if layout is None or config is None or not callable(getattr(layout, "to_text", None)):
        raise ConfigError(
            f"demos need agvmarl's warehouse (a layout and its options); got {type(env).__name__}"
        )
    return {"layout": layout.to_text(), "options": to_mapping(config)}


def check_same_warehouse(demos: Demos, env: Any, path: str | Path) -> None:
    """ConfigError (one line, naming the options that differ) unless ``demos`` were recorded
    in the warehouse ``env`` makes."""
    mine = warehouse_identity(env)
    theirs = demos.meta.get("warehouse") or {}
    if theirs == mine:
        return
    if theirs.get("layout") != mine["layout"]:
        what = "the layout"
    else:
        a, b = theirs.get("options") or {}, mine["options"]
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        what = ", ".join(f"{k}={a.get(k)!r} (run: {b.get(k)!r})" for k in diff)
    raise ConfigError(
        f"demos {path} were recorded in another warehouse ({what}): record them with the run's "
        "layout and env options"
    )


def save_demos(path: str | Path, demos: Demos) -> int:
    """Write ``demos`` to ``path`` (compressed ``.npz``); returns the file's size in bytes."""
    path = Path(path)
    arrays: dict[str, np.ndarray] = {
        "obs": demos.obs.astype(np.float16),
        "mask": pack_masks(demos.mask),
        "state_mask": pack_masks(demos.state_mask),
        "action": demos.action.astype(np.uint8),
        "executed": demos.executed.astype(np.uint8),
        "reward": demos.reward.astype(np.float32),
        "team": demos.team.astype(np.float32),
        "terminated": demos.terminated.astype(bool),
        "truncated": demos.truncated.astype(bool),
        "meta": np.array(
            json.dumps({**demos.meta, "format": DEMOS_FORMAT, "n_actions": demos.n_actions})
        ),
    }
    if demos.state is not None:
        arrays["state"] = demos.state.astype(np.float16)
    with path.open("wb") as f:
        np.savez_compressed(f, allow_pickle=False, **arrays)
    return path.stat().st_size


def load_demos(path: str | Path) -> Demos:
    """Read a demos file (ConfigError for a missing file or another format)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(
            f"demos file {path} does not exist (write one with agvmarl baseline --demos)"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data.pop("meta")))
        if meta.get("format") != DEMOS_FORMAT:
            raise ConfigError(
                f"demos file {path} has format {meta.get('format')!r}; this version reads "
                f"{DEMOS_FORMAT}: record it again"
            )
        A = int(meta["n_actions"])
        return Demos(
            obs=data["obs"],
            state=data.get("state"),
            mask=unpack_masks(data["mask"], A),
            state_mask=unpack_masks(data["state_mask"], A),
            action=data["action"].astype(np.int64),
            executed=data["executed"].astype(np.int64),
            reward=data["reward"],
            team=data["team"],
            terminated=data["terminated"],
            truncated=data["truncated"],
            meta=meta,
        )
    except ConfigError:
        raise
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(f"demos file {path} is not a demos file ({exc!r})") from exc
