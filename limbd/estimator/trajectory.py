"""Foot trajectory: strapdown integration (eqs. 14-15, trapezoidal) with a ZUPT Kalman filter.

State per world axis: position and velocity. The axes share one 2×2 covariance (the process
noise is isotropic and the zero-velocity pseudo-measurement observes all three velocities), so
the whole filter is three floats of covariance and a handful of scalar operations per sample.

Why this beats the paper's bare velocity reset: the cross-covariance P_pv carries how much of
the velocity error seen at the next zero-velocity instant has already been integrated into the
position. For a velocity error that grew during the swing (tilt error leaking gravity, bias),
the first ZUPT of the next stance moves the position by K_p·(−v) ≈ −v·T/2 — the per-stride
linear velocity de-drift, applied causally at the stance onset, so every completed stride is
corrected. Attitude is *not* a filter state here: the foot's tilt is re-estimated from gravity by
the stance-gated Madgwick filter at every foot-flat (``orientation.py``); this keeps the filter
O(1) and tiny. What an attitude state would add — the tilt error's lever on the stride, ε × Δp,
which leaves no velocity at landing — ``strapdown.FootTrajectory`` removes once per stride from the
velocity the swing left (``swing_tilt_correction``).
No level-walking assumption: z is treated exactly like x and y (stairs are 3-D).
"""

from __future__ import annotations


class ZuptKalman:
    __slots__ = ("p11", "p12", "p22", "px", "py", "pz", "q_acc", "r", "vx", "vy", "vz")

    def __init__(self, sigma_acc: float, sigma_zupt: float) -> None:
        self.q_acc = sigma_acc * sigma_acc
        self.r = sigma_zupt * sigma_zupt
        self.reset()

    def reset(self) -> None:
        self.px = self.py = self.pz = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.p11 = self.p12 = self.p22 = 0.0

    def propagate(
        self,
        a_prev: tuple[float, float, float],
        a: tuple[float, float, float],
        dt: float,
        inflate: bool = False,
    ) -> None:
        """v += (a_prev + a)/2·dt ; p += (v_prev + v)/2·dt ; P = F P Fᵀ + Q (white-noise accel)."""
        h = 0.5 * dt
        vx0, vy0, vz0 = self.vx, self.vy, self.vz
        vx = vx0 + (a_prev[0] + a[0]) * h
        vy = vy0 + (a_prev[1] + a[1]) * h
        vz = vz0 + (a_prev[2] + a[2]) * h
        self.px += (vx0 + vx) * h
        self.py += (vy0 + vy) * h
        self.pz += (vz0 + vz) * h
        self.vx, self.vy, self.vz = vx, vy, vz
        q = self.q_acc * (100.0 if inflate else 1.0)  # a gap: the motion in it is unknown
        p22 = self.p22
        p12 = self.p12
        self.p11 += dt * (2.0 * p12 + dt * p22) + q * dt * dt * dt / 3.0
        self.p12 = p12 + dt * p22 + q * dt * dt * 0.5
        self.p22 = p22 + q * dt

    def bridge(self, dt: float) -> None:
        """A gap too long to integrate across: keep the position, forget the velocity."""
        q = self.q_acc * 100.0
        self.vx = self.vy = self.vz = 0.0
        self.p11 += q * dt * dt * dt / 3.0
        self.p12 = 0.0
        self.p22 = q * dt

    def zupt(self, r_extra: float = 0.0) -> None:
        """Zero-velocity pseudo-measurement on all three axes (variance r + ``r_extra``)."""
        s = self.p22 + self.r + r_extra
        k1 = self.p12 / s
        k2 = self.p22 / s
        vx, vy, vz = self.vx, self.vy, self.vz
        self.px -= k1 * vx
        self.py -= k1 * vy
        self.pz -= k1 * vz
        self.vx = vx - k2 * vx
        self.vy = vy - k2 * vy
        self.vz = vz - k2 * vz
        p12 = self.p12
        self.p11 -= k1 * p12
        self.p12 = p12 - k1 * self.p22
        self.p22 -= k2 * self.p22
