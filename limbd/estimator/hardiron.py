"""The foot magnetometer's hard-iron offset from its stances: a circle fit, a few flops per stance.

Why: a magnetometer offset fixed in the sensor frame (hard iron) turns the measured heading by an
amount that depends on the heading itself (~1-2° for 0.005 a.u. of a 0.5 a.u. horizontal field),
so after every turn the foot's heading — and the whole trajectory — is rotated by a different
error. In every foot-flat the foot has the same tilt, so each stance's mean field, levelled by that
tilt and with the heading removed, lies on a circle of the horizontal earth field around the
offset's horizontal part: |v|² = 2 c·v + k, a 3-parameter linear least-squares problem whose
normal equations are 9 running sums. ``LimbEstimator`` levels the points and applies the result.
"""

from __future__ import annotations

import math

# a stance's levelled field scatters by ~0.3 % of the field (its tilt, ~0.15°, times the vertical
# field): the rows' noise
ROW_NOISE = 0.003
# the offset is applied once its posterior std is below 0.3 % of the field
OFFSET_STD = 0.003
# prior: a hard iron is within ~2 % of the field (regularises the first few points): its variance
PRIOR_VAR = 0.0004  # (2 %)²
# an offset above 10 % of the field is not a hard iron: something else is wrong, do not apply
OFFSET_MAX2 = 0.01  # (10 %)²


class HardIronFit:
    """Accumulates levelled stance fields ``(vx, vy)``; ``solve()`` gives the offset when certain."""

    __slots__ = ("_s", "spread")

    def __init__(self, spread: float) -> None:
        self.spread = spread  # ``mag_calib_spread``: the headings' scatter needed, fraction of field²
        # rows (2vx, 2vy, 1) · (cx, cy, k) = |v|²: S (upper triangle) and Sᵀy
        self._s = [0.0] * 9

    @property
    def points(self) -> int:
        return int(self._s[5])

    def add(self, vx: float, vy: float) -> None:
        s = self._s
        r2 = vx * vx + vy * vy
        s[0] += 4.0 * vx * vx
        s[1] += 4.0 * vx * vy
        s[2] += 2.0 * vx
        s[3] += 4.0 * vy * vy
        s[4] += 2.0 * vy
        s[5] += 1.0
        s[6] += 2.0 * vx * r2
        s[7] += 2.0 * vy * r2
        s[8] += r2

    def solve(self, field_norm: float) -> tuple[float, float] | None:
        """The offset's horizontal part (levelled frame), or None while the headings are too alike,
        the fit too uncertain, or the result not a plausible hard iron."""
        hi = self._s
        npt = hi[5]
        if npt < 4:
            return None
        mvx, mvy = hi[2] / (2.0 * npt), hi[4] / (2.0 * npt)
        cxx = hi[0] / (4.0 * npt) - mvx * mvx
        cyy = hi[3] / (4.0 * npt) - mvy * mvy
        cxy = hi[1] / (4.0 * npt) - mvx * mvy
        rr = (hi[0] + hi[3]) / (4.0 * npt)
        lam_min = 0.5 * (cxx + cyy) - math.sqrt(0.25 * (cxx - cyy) ** 2 + cxy * cxy)
        if lam_min < self.spread * rr:
            return None  # headings too alike: the offset would be a guess (and is harmless then)
        fn2 = field_norm * field_norm
        var_row = 4.0 * rr * ROW_NOISE * ROW_NOISE * fn2
        reg = var_row / (PRIOR_VAR * fn2)
        a00, a01, a02, a11, a12, a22 = hi[0] + reg, hi[1], hi[2], hi[3] + reg, hi[4], hi[5]
        b0, b1, b2 = hi[6], hi[7], hi[8]
        m00 = a11 * a22 - a12 * a12
        m01 = a02 * a12 - a01 * a22
        m02 = a01 * a12 - a02 * a11
        det = a00 * m00 + a01 * m01 + a02 * m02
        if abs(det) < 1e-18:
            return None
        m11 = a00 * a22 - a02 * a02
        m12 = a01 * a02 - a00 * a12
        cx = (m00 * b0 + m01 * b1 + m02 * b2) / det
        cy = (m01 * b0 + m11 * b1 + m12 * b2) / det
        if var_row * max(m00, m11) / det > OFFSET_STD * OFFSET_STD * fn2:
            return None  # not yet certain enough (posterior std of the offset)
        if cx * cx + cy * cy > OFFSET_MAX2 * rr:
            return None
        return cx, cy
