"""Pure per-sample computation: orientation, stance and gait phases, ZUPT trajectory, strides, chain.

Public API: ``LimbEstimator`` (``limb.py``), ``EstimatorConfig`` (``config.py``), ``ImuReading``,
``LimbPose``, ``Stride``, ``Update`` (``types.py``). No I/O, no clocks, deterministic.

The names are loaded at first use (PEP 562 ``__getattr__``), not at the package's import: every
``import limbd.estimator.config`` (what ``limbd.config`` needs for the ``[estimator]`` table) runs
this file first, and importing ``limb.py`` here would load numpy and every component (75 ms) for
``limbd info``, which never estimates.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from limbd.estimator.config import EstimatorConfig
    from limbd.estimator.limb import LimbEstimator
    from limbd.estimator.types import PHASES, SEGMENTS, ImuReading, LimbPose, Stride, Update

#: each public name -> the module that defines it
_WHERE = {
    "EstimatorConfig": "config",
    "LimbEstimator": "limb",
    **dict.fromkeys(("PHASES", "SEGMENTS", "ImuReading", "LimbPose", "Stride", "Update"), "types"),
}

__all__ = ["PHASES", "SEGMENTS", "EstimatorConfig", "ImuReading", "LimbEstimator", "LimbPose", "Stride", "Update"]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    globals()[name] = value  # once: later lookups are plain attribute reads
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
