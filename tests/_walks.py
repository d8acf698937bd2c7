"""A tiny exact synthetic walker for the estimator tests (independent of ``limbd.sim``).

The sensor is a rigid body whose trajectory we define directly: stand, then strides of
``length`` over ``swing`` seconds (smooth-step x, a sin⁴ bump in z, optional ``rise`` per stride for
stairs) with the foot pitching about y; ``acc = Rᵀ(p̈ + g ẑ)``, ``gyr = θ̇ ŷ``, ``mag = Rᵀ m``.
"""

from __future__ import annotations

import math

import numpy as np

from limbd.estimator import EstimatorConfig, ImuReading, LimbEstimator

G = 9.81
FIELD = np.array([math.cos(math.radians(60)), 0.0, -math.sin(math.radians(60))])


def walk(
    rate: float = 100.0,
    n_strides: int = 8,
    length: float = 1.2,
    stance: float = 0.6,
    swing: float = 0.6,
    stand: float = 2.0,
    pitch: float = 0.6,
    height: float = 0.1,
    rise: float = 0.0,
):
    """Returns (t, acc (N,3), gyr (N,3), mag (N,3), pos (N,3), stride_ends [s])."""
    total = 2 * stand + n_strides * (stance + swing)
    t = np.arange(0.0, total, 1.0 / rate)
    n = len(t)
    acc, gyr, mag, pos = (np.zeros((n, 3)) for _ in range(4))
    ends = []
    for k in range(n_strides):
        ends.append(stand + k * (stance + swing) + stance + swing)
    for i, ti in enumerate(t):
        x0 = z0 = 0.0
        ax = az = th = thd = 0.0
        x = z = 0.0
        k = int((ti - stand) // (stance + swing)) if ti >= stand else -1
        if 0 <= k < n_strides:
            x0, z0 = k * length, k * rise
            tau = (ti - stand - k * (stance + swing) - stance) / swing
            if tau > 0:
                s = tau - math.sin(2 * math.pi * tau) / (2 * math.pi)
                sdd = 2 * math.pi * math.sin(2 * math.pi * tau) / swing**2
                x = x0 + length * s
                sp, cp = math.sin(math.pi * tau), math.cos(math.pi * tau)
                z = z0 + height * sp**4 + rise * s
                ax = length * sdd
                az = 4 * height * math.pi**2 / swing**2 * (3 * sp**2 * cp**2 - sp**4) + rise * sdd
                th = pitch * math.sin(2 * math.pi * tau) * math.sin(math.pi * tau)  # toes down, up, down
                thd = (
                    pitch
                    * math.pi
                    / swing
                    * (
                        2 * math.cos(2 * math.pi * tau) * math.sin(math.pi * tau)
                        + math.sin(2 * math.pi * tau) * math.cos(math.pi * tau)
                    )
                )
            else:
                x, z = x0, z0
        elif k >= n_strides:
            x, z = n_strides * length, n_strides * rise
        c, s_ = math.cos(th), math.sin(th)
        r = np.array([[c, 0, s_], [0, 1, 0], [-s_, 0, c]])  # R_y(θ), sensor -> world
        acc[i] = r.T @ np.array([ax, 0.0, az + G])
        gyr[i] = (0.0, thd, 0.0)
        mag[i] = r.T @ FIELD
        pos[i] = (x, 0.0, z)
    return t, acc, gyr, mag, pos, ends


def run(t, acc, gyr, mag=None, config: EstimatorConfig | None = None, missing_every: int = 0, missing_n: int = 0):
    """Feed a foot-only estimator; returns (poses, strides)."""
    rate = 1.0 / (t[1] - t[0])
    est = LimbEstimator(config or EstimatorConfig(), ["foot"], rate)
    poses, strides = [], []
    A, W = acc.tolist(), gyr.tolist()
    M = mag.tolist() if mag is not None else None
    i = 0
    while i < len(t):
        miss = 0
        if missing_every and i > 0 and i % missing_every == 0:
            miss = missing_n
            i += miss
            if i >= len(t):
                break
        r = ImuReading(tuple(A[i]), tuple(W[i]), tuple(M[i]) if M is not None else None)
        u = est.update(float(t[i]), {"foot": r}, missing=miss)
        if u.pose is not None:
            poses.append(u.pose)
        if u.stride is not None:
            strides.append(u.stride)
        i += 1
    return poses, strides
