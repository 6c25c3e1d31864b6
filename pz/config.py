"""Strict construction of config dataclasses from plain mappings (TOML files, CLI overrides).

Every component owns a small dataclass whose defaults are the paper's values; this module
turns nested mappings into them, checks each value against its field's type, and refuses
unknown keys with a message that names the key and lists the valid ones, so a typo never
silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration key, name or value that the system does not accept."""


def from_mapping(cls: type[T], data: Mapping[str, Any] | None, where: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; nested dataclass fields recurse, and a field that is
    not given keeps its default.

    Unknown keys and values of the wrong type raise ConfigError naming the key (as a dotted
    path from ``where``) and what is valid there.
    """
    if data is None:
        return cls()
    if isinstance(data, cls):
        return data
    hints = _checked_keys(cls, data, where)
    return _build(cls, {name: coerce(value, hints.get(name, Any), _at(where, name)) for name, value in data.items()},
                  where)


def merged(cfg: T, data: Mapping[str, Any] | None, where: str = "") -> T:
    """``cfg`` (a dataclass instance) with the keys of ``data`` replaced, recursively: a nested
    table changes only the keys it names."""
    if not data:
        return cfg
    hints = _checked_keys(type(cfg), data, where)
    changes = {}
    for name, value in data.items():
        current = getattr(cfg, name)
        if dataclasses.is_dataclass(current) and isinstance(value, Mapping):
            changes[name] = merged(current, value, _at(where, name))
        else:
            changes[name] = coerce(value, hints.get(name, Any), _at(where, name))
    return _build(lambda **kw: dataclasses.replace(cfg, **kw), changes, where)


def _at(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _checked_keys(cls: type, data: Any, where: str) -> dict:
    """``cls``'s field types, once ``data`` is known to be a mapping of its fields only."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or cls.__name__}: expected a table of keys, got {data!r}")
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - fields)
    if unknown:
        raise ConfigError(f"unknown key {_at(where, unknown[0])!r}; valid keys{' of ' + where if where else ''}: "
                          f"{', '.join(sorted(fields))}")
    return typing.get_type_hints(cls)


def _build(make, kwargs: dict, where: str):
    """``make(**kwargs)``, its own checks' errors as ConfigErrors that name ``where``."""
    try:
        return make(**kwargs)
    except (TypeError, ValueError) as err:
        msg = str(err)
        raise ConfigError(f"{where}: {msg}" if where and not msg.startswith(where) else msg) from err


def coerce(value: Any, hint: Any, path: str) -> Any:
    """``value`` as the field's type ``hint`` wants it (lists become tuples, ints floats where a
    float is wanted), or a ConfigError naming ``path``, the type wanted and the value given."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        for h in args:
            if h is type(None):
                if value is None:
                    return None
                continue
            try:
                return coerce(value, h, path)
            except ConfigError:
                pass
        raise ConfigError(f"{path}: expected {_name(hint)}, got {value!r}")
    if dataclasses.is_dataclass(hint):
        return from_mapping(hint, value, path)
    if hint is bool:
        if isinstance(value, bool):
            return value
    elif hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif hint is str:
        if isinstance(value, str):
            return value
    elif hint is tuple or origin is tuple:
        if isinstance(value, (list, tuple)):
            if args and args[-1] is Ellipsis:
                return tuple(coerce(v, args[0], f"{path}[{i}]") for i, v in enumerate(value))
            if args:
                if len(args) != len(value):
                    raise ConfigError(f"{path}: expected {len(args)} values, got {value!r}")
                return tuple(coerce(v, h, f"{path}[{i}]") for i, (v, h) in enumerate(zip(args, value)))
            return _tuples(value)
    elif hint is dict or origin is dict:
        if isinstance(value, Mapping):
            vh = args[1] if args else Any
            return {str(k): coerce(v, vh, f"{path}.{k}") for k, v in value.items()}
    else:
        return value
    raise ConfigError(f"{path}: expected {_name(hint)}, got {value!r}")


def to_dict(cfg: Any) -> dict:
    """The resolved configuration as plain data (saved beside every result)."""
    return dataclasses.asdict(cfg)


def _tuples(value):
    return tuple(_tuples(v) for v in value) if isinstance(value, (list, tuple)) else value


def _name(hint: Any) -> str:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(_name(h) for h in typing.get_args(hint))
    if hint is type(None):
        return "nothing"
    if typing.get_origin(hint) is tuple or hint is tuple:
        return "a list"
    if typing.get_origin(hint) is dict or hint is dict:
        return "a table"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(
        hint, getattr(hint, "__name__", str(hint)))
