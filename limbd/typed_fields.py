"""Typed, ranged dataclass fields for the config tables: the type and the range of every key are
declared beside it, and checked however the object is made (TOML, a recording's embedded config,
``dataclasses.replace``, a test's ``DeviceConfig(output="fancy")``).

Why not only in the TOML loader: a frozen dataclass built in Python skipped the loader's checks
(``EstimatorConfig(swing_tilt_correction="no")`` was accepted and silently truthy). Here the
dataclass's own ``__post_init__`` calls :func:`check`, so no path can build an ill-typed config.
The messages are ``ValueError("<key> must be ..., not <value>")``; ``limbd.config`` prefixes
them with the file and the table.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Literal, Union

_RANGE = "limbd.range"


def ranged(default: Any, lo: float, hi: float, unit: str = "") -> Any:
    """A dataclass field with its allowed closed range ``lo..hi`` (``unit`` for the message)."""
    return dataclasses.field(default=default, metadata={_RANGE: (lo, hi, unit)})


def field_range(f: dataclasses.Field[Any]) -> tuple[float, float, str] | None:
    """The declared ``(lo, hi, unit)`` of a field, or ``None``."""
    return f.metadata.get(_RANGE)


def type_name(hint: Any) -> str:
    """How an error names a type: ``a number``, ``true or false``, ``one of a, b``, ..."""
    origin = typing.get_origin(hint)
    if origin is Literal:
        return "one of " + ", ".join(str(a) for a in typing.get_args(hint))
    if origin in (Union, types.UnionType):
        return " or ".join(type_name(a) for a in typing.get_args(hint))
    if origin is tuple:
        return "a list"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(hint, str(hint))


def matches(value: Any, hint: Any) -> bool:
    """Whether ``value`` is of type ``hint`` as a config value (an int is a float; a bool is neither)."""
    origin = typing.get_origin(hint)
    if origin is Literal:
        return any(value == a and type(value) is type(a) for a in typing.get_args(hint))
    if origin in (Union, types.UnionType):
        return any(matches(value, a) for a in typing.get_args(hint))
    if origin is tuple:
        args = typing.get_args(hint)
        item = args[0] if args else Any
        return isinstance(value, tuple) and all(matches(v, item) for v in value)
    if hint is Any:
        return True
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint in (bool, str):
        return isinstance(value, hint)
    if isinstance(hint, type):
        return isinstance(value, hint)
    return True  # a type this checker does not know (dict of tables): the table's own code checks it


def check(obj: Any) -> None:
    """Raise ``ValueError`` naming the first field of the dataclass ``obj`` whose value has the
    wrong type or is outside its declared range."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        value = getattr(obj, f.name)
        hint = hints.get(f.name, Any)
        if not matches(value, hint):
            raise ValueError(f"{f.name} must be {type_name(hint)}, not {value!r}")
        r = field_range(f)
        if r is not None:
            lo, hi, unit = r
            if not lo <= value <= hi:
                raise ValueError(f"{f.name} must be within {lo:g}..{hi:g}{unit}, not {value!r}")
