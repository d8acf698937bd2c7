"""A tiny exact synthetic walker for the estimator tests (independent of ``limbd.sim``).

The sensor is a rigid body whose trajectory we define directly: stand, then strides of
``length`` over ``swing`` seconds (smooth-step x, a sin⁴ bump in z, optional ``rise`` per stride for
stairs) with the foot pitching about y; ``acc = Rᵀ(p̈ + g ẑ)``, ``gyr = θ̇ ŷ``, ``mag = Rᵀ m``.
"""

from __future__ import annotations

import numpy as np
from _walks import FIELD, G, run, walk  # noqa: F401


def test_walker_is_consistent() -> None:
    """The helper's acceleration integrates to its position (guards the tests built on it)."""
    t, acc, _gyr, _mag, pos, _ = walk(rate=200.0, n_strides=2, pitch=0.0)
    dt = t[1] - t[0]
    a = acc.copy()
    a[:, 2] -= G
    v = np.cumsum((a[1:] + a[:-1]) / 2, axis=0) * dt
    p = np.concatenate([[0, 0, 0]], 0) + np.concatenate([[[0, 0, 0]], np.cumsum((v[1:] + v[:-1]) / 2, axis=0) * dt])
    assert np.abs(p[-1] - pos[-2]).max() < 0.01
