"""The wire's precision: every float limbd publishes or records goes out rounded to 6 decimals.

Kept apart from the message model (``model.py``, which re-exports these) because it runs for
every field of every pose: it is part of the compiled hot path (``limbd/hot_path.py``), which
the model's msgspec classes cannot be.
"""

from __future__ import annotations

from collections.abc import Iterable
from math import floor as _floor

DECIMALS = 6


def r6(x: float) -> float:
    """A float as it goes on the wire: 6 decimals (1 µm, 1e-6 rad; far below sensor noise).

    ``floor(x·1e6 + 0.5) / 1e6`` is the nearest double to a 6-decimal number, so the encoder
    prints at most 6 decimals; ~5x cheaper than ``round(x, 6)`` (no decimal conversion). Raises
    ``ValueError``/``OverflowError`` on NaN/inf: callers omit such a value. Why round at all:
    zstd compresses the 17 significant digits of an unrounded float badly (a pose stream
    compresses to 1/3 when rounded; bench/bench_recording_size.py).
    """
    return _floor(x * 1e6 + 0.5) / 1e6


def r6v(v: Iterable[float]) -> list[float]:
    """A vector of floats, each through :func:`r6` (raises on NaN/inf like it)."""
    return [_floor(c * 1e6 + 0.5) / 1e6 for c in v]
