"""Strict construction of config dataclasses from plain mappings (TOML files, CLI overrides).

Every component owns a small dataclass whose defaults are the paper's values where the paper gives
them and this project's choices elsewhere (docs/configuration.md); this module
turns nested mappings into them, checks each value against its field's type, and refuses
unknown keys with a message that names the key and lists the valid ones, so a typo never
silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from typing import Annotated, Any, TypeVar

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration key, name or value that the system does not accept."""


class DomainError(ConfigError):
    """A value outside its field's domain; ``field`` names the field, so that a loader that knows
    where the field sits can name the whole key."""

    def __init__(self, field: str, domain: Domain, value: Any, owner: str = ""):
        self.field, self.domain, self.value = field, domain, value
        super().__init__(f"{owner + '.' if owner else ''}{field} must be {domain}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class Domain:
    """The values a numeric configuration field accepts: an interval (each end open or closed),
    and finite unless ``finite`` is False. NaN is never in a domain. Declared once beside the
    field, as ``typing.Annotated[float, Domain(...)]`` (the aliases below), and checked by
    ``check_domains`` whenever a configuration is built: from a file, ``--set`` or the API."""

    low: float = -math.inf
    high: float = math.inf
    low_open: bool = False
    high_open: bool = False
    finite: bool = True

    def __contains__(self, value) -> bool:
        v = float(value)
        if math.isnan(v) or (self.finite and math.isinf(v)):
            return False
        return ((v > self.low if self.low_open else v >= self.low)
                and (v < self.high if self.high_open else v <= self.high))

    def __str__(self) -> str:
        lo, hi = math.isfinite(self.low), math.isfinite(self.high)
        if lo and hi:
            text = f"in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"
        elif lo:
            text = f"{'>' if self.low_open else '>='} {self.low:g}"
        elif hi:
            text = f"{'<' if self.high_open else '<='} {self.high:g}"
        else:
            text = "a number"
        return text + ("" if self.finite else " (inf allowed)") if not self.finite or lo or hi else "finite"


# the domains fields use most (a bare float is any finite number; a bare int any integer)
Positive = Annotated[float, Domain(0.0, low_open=True)]
NonNegative = Annotated[float, Domain(0.0)]
Share = Annotated[float, Domain(0.0, 1.0)]  # a share or a probability
PositiveShare = Annotated[float, Domain(0.0, 1.0, low_open=True)]
Count = Annotated[int, Domain(1)]  # an integer >= 1
NonNegativeInt = Annotated[int, Domain(0)]
Degrees = Annotated[float, Domain(0.0, 180.0)]  # an angle's size
Angle = Annotated[float, Domain(0.0, 180.0, low_open=True)]  # an angle's size, not 0
SignedDegrees = Annotated[float, Domain(-180.0, 180.0)]
OpenShare = Annotated[float, Domain(0.0, 1.0, low_open=True, high_open=True)]


def domain_of(hint: Any) -> Domain | None:
    """The ``Domain`` a field's (annotated) type declares, None if it declares none."""
    if typing.get_origin(hint) is Annotated:
        return next((m for m in hint.__metadata__ if isinstance(m, Domain)), None)
    return None


@functools.cache
def _hints(cls: type) -> dict:
    return typing.get_type_hints(cls, include_extras=True)


def check_domains(cfg: Any) -> None:
    """Raise DomainError for the first field of dataclass ``cfg`` (not its nested dataclasses,
    which checked themselves) outside its domain: a field's declared ``Domain``, else any finite
    number for a float; tuples element by element."""
    for f in dataclasses.fields(cfg):
        _check_value(getattr(cfg, f.name), _hints(type(cfg))[f.name], f.name, type(cfg).__name__)


def _check_value(value: Any, hint: Any, path: str, owner: str) -> None:
    if value is None or isinstance(value, (bool, str)) or dataclasses.is_dataclass(value):
        return
    domain, base = domain_of(hint), hint
    if typing.get_origin(hint) is Annotated:
        base = typing.get_args(hint)[0]
    if typing.get_origin(base) in (typing.Union, types.UnionType):
        base = next((h for h in typing.get_args(base) if h is not type(None)), Any)
    if isinstance(value, tuple):
        args = typing.get_args(base)
        for i, v in enumerate(value):
            h = args[0] if args and args[-1] is Ellipsis else (args[i] if i < len(args) else Any)
            _check_value(v, h, f"{path}[{i}]", owner)
        return
    if isinstance(value, (int, float)):
        if domain is None:
            domain = _FINITE
        if value not in domain:
            raise DomainError(path, domain, value, owner)


_FINITE = Domain()


def checked(cls: type[T]) -> type[T]:
    """Class decorator (outside ``@dataclass``): every instance's fields are checked against their
    domains once it is built, however it is built (``check_domains``), before the class's own
    ``__post_init__`` checks what spans several fields."""
    post = getattr(cls, "__post_init__", None)
    if post is not None:  # the generated __init__ calls it
        @functools.wraps(post)
        def __post_init__(self):
            check_domains(self)
            post(self)

        cls.__post_init__ = __post_init__
        return cls
    init = cls.__init__

    @functools.wraps(init)
    def __init__(self, *args, **kwargs):
        init(self, *args, **kwargs)
        check_domains(self)

    cls.__init__ = __init__
    return cls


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
    except DomainError as err:
        if where and err.field.startswith(where + "."):
            raise
        raise DomainError(_at(where, err.field), err.domain, err.value) from None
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
                return tuple(coerce(v, h, f"{path}[{i}]") for i, (v, h) in enumerate(zip(value, args)))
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
