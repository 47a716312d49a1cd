"""Typed, validated configuration objects built from plain mappings (TOML).

Every config-like object in the project is a frozen dataclass whose fields may
carry `meta(...)` bounds/choices.  `from_mapping` turns a dict into one, and any
problem — unknown key, wrong type, out-of-range value — becomes one
`ConfigError` line that names the dotted key and what is allowed.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from typing import Any, Mapping

from .errors import ConfigError

_MISSING = dataclasses.MISSING


def meta(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
         hi_open: bool = False, choices: tuple | None = None, doc: str = "") -> dict:
    """Field metadata: numeric bounds (closed unless *_open) and/or choices."""
    return {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open,
            "choices": choices, "doc": doc}


def describe_range(m: Mapping) -> str:
    if m.get("choices") is not None:
        return "one of " + ", ".join(repr(c) for c in m["choices"])
    lo, hi = m.get("lo"), m.get("hi")
    parts = []
    if lo is not None:
        parts.append(("> " if m.get("lo_open") else ">= ") + f"{lo:g}")
    if hi is not None:
        parts.append(("< " if m.get("hi_open") else "<= ") + f"{hi:g}")
    return " and ".join(parts) if parts else "any value"


def check_value(key: str, value: Any, m: Mapping) -> None:
    """Raise ConfigError if `value` violates the bounds/choices in `m`."""
    if m.get("choices") is not None:
        if value not in m["choices"]:
            raise ConfigError(f"{key} = {value!r} is not allowed; use {describe_range(m)}")
        return
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{key} = {value!r} must be a finite number ({describe_range(m)})")
        lo, hi = m.get("lo"), m.get("hi")
        bad = (lo is not None and (value <= lo if m.get("lo_open") else value < lo)) or \
              (hi is not None and (value >= hi if m.get("hi_open") else value > hi))
        if bad:
            raise ConfigError(f"{key} = {value!r} is out of range; allowed: {describe_range(m)}")


def check_range(name: str, value: float, lo: float | None = None, hi: float | None = None,
                *, lo_open: bool = False, hi_open: bool = False) -> None:
    """Shorthand for validating one numeric parameter outside a dataclass."""
    check_value(name, value, meta(lo, hi, lo_open=lo_open, hi_open=hi_open))


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _coerce(key: str, value: Any, tp: Any) -> Any:
    """Check/convert `value` against annotation `tp` (int->float allowed)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(key, value, a)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(f"{key} = {value!r} has the wrong type; expected "
                          + " or ".join(_type_name(a) for a in args))
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{key} = {value!r} is not allowed; use one of "
                              + ", ".join(repr(a) for a in allowed))
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list, got {type(value).__name__}")
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis and len(args) != len(value):
            raise ConfigError(f"{key} must have {len(args)} elements, got {len(value)}")
        item_t = args[0] if args else Any
        items = [_coerce(f"{key}[{i}]", v, args[i] if (origin is tuple and args and args[-1] is not Ellipsis) else item_t)
                 for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key} must be a table, got {type(value).__name__}")
        return from_mapping(tp, value, where=key)
    if tp is Any:
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} = {value!r} has the wrong type; expected a number")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} = {value!r} has the wrong type; expected an integer")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {value!r} has the wrong type; expected true or false")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {value!r} has the wrong type; expected a string")
        return value
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key} must be a table, got {type(value).__name__}")
        return dict(value)
    return value


@functools.lru_cache(maxsize=None)
def _fields_of(cls: type) -> tuple[dict, dict]:
    """(type hints, init fields) of a dataclass; resolving string annotations
    costs ~0.5 ms a class, and configs are built hundreds of times by a study."""
    return typing.get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls) if f.init}


def from_mapping(cls: type, data: Mapping[str, Any] | None, where: str = "") -> Any:
    """Build dataclass `cls` from `data`, rejecting unknown keys and bad values.

    `where` is the dotted prefix used in messages (e.g. "controller.gains").
    Missing keys take the dataclass defaults.  After construction the class's
    optional `validate()` method runs (cross-field checks).
    """
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or cls.__name__} must be a table, got {type(data).__name__}")
    hints, fields = _fields_of(cls)
    prefix = f"{where}." if where else ""
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(f"unknown key {prefix}{unknown[0]}; allowed keys: {', '.join(sorted(fields))}")
    kwargs = {}
    for name, f in fields.items():
        key = prefix + name
        if name in data:
            value = _coerce(key, data[name], hints[name])
            check_value(key, value, f.metadata or {})
            kwargs[name] = value
        elif f.default is _MISSING and f.default_factory is _MISSING:
            raise ConfigError(f"missing key {key} ({describe_range(f.metadata or {})})")
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj


def to_mapping(obj: Any) -> Any:
    """Inverse of from_mapping, for summaries and reproducible records."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_mapping(v) for k, v in obj.items()}
    return obj


def validate_defaults(cls: type) -> None:
    """Check a dataclass's own defaults against its metadata (used in tests)."""
    from_mapping(cls, {})
