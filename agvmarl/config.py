"""Typed configuration objects: building them from mappings and ``key=value`` overrides.

Every config in the project is a (possibly nested) dataclass with defaults. ``from_mapping``
builds one from a plain dict (a preset file, a YAML config, ``--set`` overrides) and rejects
unknown keys and values of the wrong type with a :class:`ConfigError` naming the key. A field
may carry its one-line documentation as ``doc`` metadata (:func:`opt`); :func:`field_docs`
reads it back, so ``--help`` texts are built from the dataclass itself.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

import numpy as np
import yaml

from agvmarl.errors import ConfigError

T = TypeVar("T")


# numpy seeds any integer >= 0; int64 keeps seeds storable everywhere (arrays, CSV, YAML).
# (How runs map their seeds to episode seeds: agvmarl.rundir.)
MAX_SEED = 2**63 - 1


def is_integer(value: Any) -> bool:
    """True for a Python or NumPy integer; False for a bool (``True`` is an int to Python)."""
    return isinstance(value, int | np.integer) and not isinstance(value, bool)


def check_seed(value: int, what: str = "seed") -> int:
    """``value`` if it is an integer in 0 … 2**63 − 1, else a ConfigError naming ``what``."""
    if not is_integer(value):
        raise ConfigError(f"{what} must be an integer, got {value!r}")
    if not 0 <= int(value) <= MAX_SEED:
        raise ConfigError(f"{what} must be in 0 … 2**63-1, got {int(value)}")
    return int(value)


def check_count(value: Any, what: str) -> int:
    """``value`` as an int if it is a whole number >= 1 (not a bool), else a ConfigError."""
    if not is_integer(value) or value < 1:
        raise ConfigError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


def opt(default: Any, doc: str) -> Any:
    """A dataclass field with ``default`` and its one-line ``doc`` (kept as field metadata).

    A list or dict default is copied for every instance (a ``default_factory``), so
    ``x: list[int] = opt([16], "…")`` is safe.
    """
    metadata = {"doc": doc}
    if isinstance(default, list | dict | set):
        return dataclasses.field(default_factory=lambda: copy.deepcopy(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


class FieldDoc(NamedTuple):
    """One configuration key as ``--help`` shows it."""

    key: str  # the field's name, after ``prefix`` (e.g. ``env.max_steps``)
    default: str  # the default as it would be written in ``--set key=value``
    doc: str  # the field's ``doc`` metadata; "" where it has none


def field_docs(cls: type, prefix: str = "") -> list[FieldDoc]:
    """Every init field of dataclass ``cls`` with its default and doc, in declaration order."""
    out = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            default = format_value(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            default = format_value(f.default_factory())
        else:
            default = "(required)"
        out.append(FieldDoc(prefix + f.name, default, str(f.metadata.get("doc", ""))))
    return out


def format_value(value: Any) -> str:
    """``value`` as it is written in ``--set key=value`` (and read back by parse_override)."""
    if isinstance(value, str):
        return value
    if isinstance(value, tuple):
        value = list(value)
    try:
        return json.dumps(value)  # true, null, [8, 16], {}, 0.0005
    except TypeError:
        return repr(value)


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    """Check ``value`` against a field annotation, converting the harmless cases (int → float)."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if annotation is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{key}: {value!r} is not one of {_type_name(annotation)}")
    if origin is typing.Literal:
        if value not in args:
            allowed = ", ".join(repr(a) for a in args)
            raise ConfigError(f"{key}: {value!r} is not one of {allowed}")
        return value
    if origin in (list, tuple) or annotation in (list, tuple):
        if isinstance(value, str):
            value = [v for v in value.split(",") if v]
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        item_type = args[0] if args else Any
        items = [_coerce(v, item_type, key) for v in value]
        return tuple(items) if (origin is tuple or annotation is tuple) else items
    if isinstance(annotation, type) and dataclasses.is_dataclass(annotation):
        if isinstance(value, annotation):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a mapping, got {value!r}")
        return from_mapping(annotation, value, prefix=f"{key}.")
    if annotation is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: expected true or false, got {value!r}")
    if annotation is int:
        if is_integer(value):
            return int(value)
        if isinstance(value, float | np.floating) and float(value).is_integer():
            return int(value)
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    if annotation is float:
        if isinstance(value, int | float | np.integer | np.floating) and not isinstance(
            value, bool
        ):
            if not math.isfinite(float(value)):  # inf and nan poison a run without an error
                raise ConfigError(f"{key}: expected a finite number, got {value!r}")
            return float(value)
        raise ConfigError(f"{key}: expected a number, got {value!r}")
    if annotation is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{key}: expected a string, got {value!r}")
    return value


def _type_name(annotation: Any) -> str:
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")


def load_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """A YAML file that must hold a mapping (a config); ConfigError naming the file if not."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from exc
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text file") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config keys at the top level")
    return data


def from_mapping(cls: type[T], data: Mapping[str, Any], prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and wrong types raise ConfigError."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    replaced = getattr(cls, "REPLACED_KEYS", {})  # old key -> what replaced it
    for key in data:
        if key in replaced:
            raise ConfigError(f"config key {prefix}{key} was replaced: {replaced[key]}")
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"unknown config key {prefix}{unknown[0]!s}; known keys: {', '.join(sorted(names))}"
        )
    kwargs = {name: _coerce(value, hints[name], prefix + name) for name, value in data.items()}
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj


def to_mapping(obj: Any) -> dict[str, Any]:
    """A dataclass as plain, YAML-safe data (tuples become lists)."""

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, list | tuple):
            return [plain(v) for v in value]
        if isinstance(value, dict):
            return {k: plain(v) for k, v in value.items()}
        return value

    return plain(obj)


# How a learner run's config spells warehouse options: ``env.KEY`` (its ``env`` section).
ENV_PREFIX = "env."


def warehouse_key(key: str) -> str | None:
    """The warehouse option ``key`` names in a learner's spelling (``env.pick_steps`` ->
    ``pick_steps``), or None for a learner key (``lr``)."""
    return key[len(ENV_PREFIX) :] if key.startswith(ENV_PREFIX) else None


def parse_override(text: str) -> tuple[str, Any]:
    """``"a.b=3"`` → ``("a.b", 3)``; the value is parsed as YAML so numbers, booleans work."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} is not of the form key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(f"override {text!r} has an empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    if isinstance(value, str) and _FLOAT_TEXT.fullmatch(value.strip()):
        value = float(value)  # YAML 1.1 reads 1e-3 (no dot) as a string
    return key, value


# Scientific notation without a dot, e.g. 1e-3 or 5E4: a number to any user.
_FLOAT_TEXT = re.compile(r"[-+]?\d+[eE][-+]?\d+")


def nest(pairs: Iterable[tuple[str, Any]]) -> dict[str, Any]:
    """``[("a.b", 1), ("c", 2)]`` → ``{"a": {"b": 1}, "c": 2}``."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"config key {key!r} conflicts with {part!r}")
            node = child
        node[parts[-1]] = value
    return out


def merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """Deep merge of two nested mappings; ``update`` wins."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def replace(obj: T, overrides: Mapping[str, Any]) -> T:
    """A copy of dataclass ``obj`` with nested ``overrides`` applied and validated."""
    return from_mapping(type(obj), merge(to_mapping(obj), overrides))
