"""Strict construction of config dataclasses from plain mappings (YAML/JSON/CLI).

Every component owns a small dataclass whose defaults are the paper's values; this
module turns nested dicts into them and refuses unknown keys with a message that
lists the valid ones, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any, Mapping, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration key, name or value that the system does not accept."""


def from_mapping(cls: type[T], data: Mapping[str, Any] | None, where: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; nested dataclass fields recurse.

    Unknown keys raise ConfigError naming the valid keys of that level.
    """
    if data is None:
        return cls()
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or cls.__name__}: expected a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{where or cls.__name__}: unknown key(s) {unknown}; valid keys: {sorted(fields)}"
        )
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, value in data.items():
        sub = hints.get(name)
        path = f"{where}.{name}" if where else name
        if dataclasses.is_dataclass(sub) and isinstance(value, Mapping):
            kwargs[name] = from_mapping(sub, value, path)
        elif isinstance(value, list) and _is_tuple_hint(sub):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{where or cls.__name__}: {err}") from err


def to_dict(cfg: Any) -> dict:
    """The resolved configuration as plain data (saved beside every result)."""
    return dataclasses.asdict(cfg)


def _is_tuple_hint(hint: Any) -> bool:
    return hint is tuple or typing.get_origin(hint) is tuple
