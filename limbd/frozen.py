"""``Frozen``: the base of limbd's immutable value types (the config tables, the estimator's
component settings, its strides, the message attachment). Not the protocol package's:
``limbd/xbus`` needs only the standard library (``limbd decode`` imports no msgspec).

Why ``msgspec.Struct`` and not a frozen dataclass: a dataclass's methods (``__init__``,
``__repr__``, ``__eq__``, ``__hash__``, the frozen ``__setattr__``) are generated as source and
compiled with ``exec`` when its class is made, about 1 ms a class, paid by every verb that
imports it (issue 25: ``limbd process`` must start in ≤ 0.15 s of CPU). A Struct's class is made
in C in tens of µs; its instances compare, hash, print and pickle as the dataclasses did, and
``msgspec.structs.replace`` runs ``__post_init__`` (so the config checks) as
``dataclasses.replace`` did.

Why one shared base, and the stand-in under ``TYPE_CHECKING``: the compiled build type-checks
with msgspec unseen (``setup.py``: mypyc with ``--no-site-packages``), where a Struct's class
keywords are errors and a class on an unknown base cannot be compiled. So subclasses name no
class keyword (``frozen=True`` is inherited), and the type checker sees a dataclass-like base
whose metaclass makes mypyc build each subclass as a normal Python class, as it must build a
Struct. In a compiled module a field is then read by attribute lookup, not from a native slot:
the components copy what they use per sample into their own attributes (``docs/compiled.md``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import msgspec

if TYPE_CHECKING:
    # What the type checker sees, with or without msgspec's own types: a frozen dataclass-like
    # base. Its metaclass also tells mypyc to build a subclass in a compiled module as a normal
    # Python class (a Struct's layout is msgspec's, which a native class cannot extend).
    from typing import ClassVar

    from typing_extensions import dataclass_transform

    class _StructMeta(type):
        pass

    @dataclass_transform(frozen_default=True)
    class Frozen(metaclass=_StructMeta):
        """An immutable, hashable record: assigning a field raises ``AttributeError``."""

        __struct_fields__: ClassVar[tuple[str, ...]]
else:

    class Frozen(msgspec.Struct, frozen=True):
        """An immutable, hashable record: assigning a field raises ``AttributeError``."""
