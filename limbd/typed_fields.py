"""Typed, ranged config tables: every key's type is its annotation, and a number's allowed range is
declared beside it (``Annotated[float, Range(0.0, 5.0)]``); :func:`check`, called by each table's
``__post_init__``, enforces both however the object is made (TOML, a recording's embedded config,
``msgspec.structs.replace``, a test's ``DeviceConfig(output="fancy")``).

Why not only in the TOML loader: a frozen table built in Python skipped the loader's checks
(``EstimatorConfig(swing_tilt_correction="no")`` was accepted and silently truthy). Here the
table's own ``__post_init__`` calls :func:`check`, so no path can build an ill-typed config.
The messages are ``ValueError("<key> must be ..., not <value>")``; ``limbd.config`` prefixes
them with the file and the table.

The tables are ``limbd.frozen.Frozen`` Structs (that module says why not dataclasses): their
annotations stay strings until :func:`table_keys` first reads them, once per class.
"""

from __future__ import annotations

import types
import typing
from typing import Annotated, Any, Literal, NamedTuple, Union


class Range(NamedTuple):
    """A number's allowed closed range ``lo..hi`` (``unit`` for the message), declared with its
    type: ``timeout_s: Annotated[float, Range(0.01, 60.0, " s")] = 0.5``."""

    lo: float
    hi: float
    unit: str = ""


class Key(NamedTuple):
    """One key of a table as :func:`check` and ``limbd.config`` read it."""

    name: str
    hint: Any  # its type, without the ``Annotated`` extras
    range: Range | None


_KEYS: dict[type, tuple[Key, ...]] = {}


def table_keys(cls: type) -> tuple[Key, ...]:
    """The keys of the table class ``cls`` in declaration order, worked out once per class (the
    annotations are strings, ``from __future__ import annotations``: evaluated on first use, so
    that importing a table costs nothing, and not again for every object built)."""
    known = _KEYS.get(cls)
    if known is None:
        hints = typing.get_type_hints(cls, include_extras=True)
        out = []
        for name in cls.__struct_fields__:  # type: ignore[attr-defined]
            hint, found = hints.get(name, Any), None
            if typing.get_origin(hint) is Annotated:
                found = next((m for m in hint.__metadata__ if isinstance(m, Range)), None)
                hint = hint.__origin__
            out.append(Key(name, hint, found))
        known = _KEYS[cls] = tuple(out)
    return known


def hints(cls: type) -> dict[str, Any]:
    """``{key: its type}`` of the table class ``cls``."""
    return {k.name: k.hint for k in table_keys(cls)}


def field_range(cls: type, name: str) -> Range | None:
    """The declared range of key ``name`` of ``cls``, or ``None``."""
    return next(k.range for k in table_keys(cls) if k.name == name)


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
    """Raise ``ValueError`` naming the first key of the table ``obj`` whose value has the wrong
    type or is outside its declared range."""
    for key in table_keys(type(obj)):
        value = getattr(obj, key.name)
        if not matches(value, key.hint):
            raise ValueError(f"{key.name} must be {type_name(key.hint)}, not {value!r}")
        if key.range is not None:
            lo, hi, unit = key.range
            if not lo <= value <= hi:
                raise ValueError(f"{key.name} must be within {lo:g}..{hi:g}{unit}, not {value!r}")
