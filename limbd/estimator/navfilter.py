"""The foot's navigation filter: an error-state Kalman filter in which a zero-velocity update
corrects the tilt and learns the sensor biases (the design of OpenShoe, pyshoe's ``EKF.py`` and
the forward pass of gaitmap's ``RtsKalman``).

Nominal state: position and velocity (nav frame, here), attitude and biases (the foot's
``SegmentOrientation``, which integrates the gyro with its coning term and gates the
magnetometer; the filter corrects it only through ``SegmentOrientation.correct``). Error state,
15: δp, δv, δθ (nav-frame attitude error, q_true = exp(δθ) ⊗ q), δb_g, δb_a (sensor frame).

    δṗ = δv      δv̇ = −[f×] δθ − R δb_a      δθ̇ = −R δb_g      ḃ_g, ḃ_a: random walks

Why it matters (issue 22, measured on real brisk walks): a standstill that is not quite still
gives a wrong gyro bias; with attitude out of the filter nothing could learn it back, the tilt
error grew and every landing speed grew with it (0.25 → 6 m/s over 20 strides). Here a
velocity seen at a zero-velocity instant is explained, through the covariance, partly by the
tilt the swing had (f × δθ: pitch and roll are observable, yaw is not) and through the tilt by
the gyro bias that made it: the bias taken at the standstill is a prior with its own
uncertainty, not a truth.

Cost. The nominal state moves every sample (a few scalar operations); the covariance moves at
``COV_RATE_HZ`` on the sums of the samples since its last step (first order in that interval:
``COV_RATE_HZ`` explains the interval), and a zero-velocity update is made on the same
schedule. One covariance step is a handful of numpy calls on 15×15 (≈ 10 µs), so the filter
costs ≈ 3 µs per 100 Hz sample on average.
"""

from __future__ import annotations

import math
import struct
from typing import TYPE_CHECKING

import numpy as np

from limbd.frozen import Frozen

if TYPE_CHECKING:
    from limbd.estimator.orientation import SegmentOrientation

# Hz: the covariance is propagated (and a zero-velocity update made) at this rate. The
# first-order transition over one step is off by ~(ω·T)²/6: 3 % for a foot turning at 10 rad/s
# in T = 40 ms, on a covariance, not on the state (which moves every sample). Measured against
# 50 Hz (python bench/bench_realdata.py DATASET; bench/bench_accuracy.py --no-sim): real clean
# walks -2.0 % / 3.3 cm both, gaitmap example 3.50 / 3.45 cm, and one 3-sensor update 25.6
# instead of 30.4 µs (bench/bench_estimator_speed.py, consecutive runs)
COV_RATE_HZ = 25.0
# What a clipped sample may have lost: the true value lies between the range and the largest a
# foot reaches. rad/s: a running foot's rate peaks at 17-25 rad/s (1000-1400 °/s, sprinting
# included); m/s²: a running heel strike's specific force at the instep at ≤ 16 g
PEAK_RATE = 25.0
PEAK_ACC = 160.0


def clip_variance(full_scale: float, peak: float, dt: float) -> float:
    """The variance one clipped sample adds to what it integrates into (rad² or m²/s²): the excess
    over ``full_scale`` is anywhere in [0, peak − full_scale] and uncorrected (E[x²] = e²/3)."""
    e = max(0.0, peak - full_scale) * dt
    return e * e / 3.0


# index slices of the error state
_P, _V, _TH, _BG, _BA = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
# flat indices of P's diagonal, then of its position-velocity cross terms (both ways): where the
# process noise goes, in the order ``flush`` lists it (one fancy-indexed add, not two)
_Q_AT = np.concatenate((np.arange(15) * 16, [3, 19, 35, 45, 61, 77]))


def _block(row: int, col: int) -> list[int]:
    """Flat indices (15 x 15, row-major) of the 3 x 3 block at ``row``, ``col``, row by row."""
    return [(row + i) * 15 + col + j for i in range(3) for j in range(3)]


# flat indices of the transition's entries that change per step, in the order ``flush`` lists
# their values: written with one fancy-indexed assignment (7 µs of slice assignments from nested
# tuples before, 2.6 µs now; the covariance step runs at 25 Hz)
_F_AT = np.array(
    _block(3, 12) + _block(6, 9)  # −T·R: velocity ← accelerometer bias, attitude ← gyro bias
    + _block(3, 6)  # −[Δv×]: velocity ← tilt
    + _block(0, 6)  # −½T·[Δv×]: position ← tilt
    + _block(3, 9)  # −½T·([Δv×] R): velocity ← gyro bias, through the tilt it grows
    + [0 * 15 + 3, 1 * 15 + 4, 2 * 15 + 5],  # T: position ← velocity
    dtype=np.intp,
)
# the step's values go into preallocated float64 vectors with one ``pack_into``, then into F and Q
# with an array-to-array fancy assignment: a list or tuple on the right makes numpy discover its
# shape and dtype first (4.8 µs a step for both, 2.4 µs so; callgrind put 30 k instructions of
# the loop's every covariance step there)
_F_PACK = struct.Struct(f"{len(_F_AT)}d")
_Q_PACK = struct.Struct(f"{len(_Q_AT)}d")


class NavNoise(Frozen):
    """The filter's noise model: three user-tunable keys, then the sensor's densities from the MTx
    datasheet, model errors as fractions of the dynamics (scale factor, misalignment, timing),
    bias random walks from the datasheet's in-run stability over a session."""

    # the [estimator] keys of the same names (EstimatorConfig: their defaults and reasons)
    sigma_acc: float  # m/s²/√Hz: the velocity random walk (the model's error, not the sensor's noise)
    sigma_acc_rel: float  # fraction of the gravity-free acceleration: scale factor, misalignment, timing
    sigma_zupt: float  # m/s: the zero-velocity pseudo-measurement
    # rad/s/√Hz: angle random walk. MTx datasheet noise density 0.05 °/s/√Hz = 0.9e-3; the
    # coning and sampling error of a 100 Hz swing adds about as much: 2e-3
    sigma_gyro: float = 2e-3
    # fraction of the rate: gyro scale factor and misalignment (MTx: 0.1 % linearity, 0.1°
    # alignment, ~0.3 % over temperature)
    sigma_gyro_rel: float = 3e-3
    # rad/s/√s: the gyro bias wanders by the MTx's bias stability (1 °/s, 1σ) within the minute
    # or two a foot sensor takes to warm to the skin: 0.0175/√75 s. Real walks (python
    # bench/bench_realdata.py DATASET --set beta_stance=0, 2026-12-24): 7e-4 and 2e-3 alike
    # (clean -1.9 %, 3.2 cm), 7e-3 worse (-2.1 %, 3.3 cm); with a magnetometer (synthetic) the
    # heading's bias is learnt from the field, and 2e-3 lets it follow
    bg_walk: float = 2e-3
    # m/s²/√s: the accelerometer bias's stability (0.02 m/s², 1σ) over ~10 minutes
    ba_walk: float = 8e-4


class FootNavFilter:
    """Error-state Kalman filter of the foot (see the module docstring)."""

    __slots__ = (
        "P",
        "_F",
        "_FP",
        "_F_T",
        "_F_buf",
        "_F_flat",
        "_F_vals",
        "_Q",
        "_Q_buf",
        "_Q_flat",
        "_Q_vals",
        "_a2",
        "_every",
        "_k",
        "_q_acc",
        "_q_rel",
        "_sf",
        "_t",
        "_w2",
        "foot",
        "g",
        "noise",
        "px",
        "py",
        "pz",
        "r",
        "vx",
        "vy",
        "vz",
    )

    def __init__(self, noise: NavNoise, rate_hz: float, foot: SegmentOrientation | None) -> None:
        self.noise = noise
        self.foot = foot
        self.g = 9.81
        self._q_acc = noise.sigma_acc * noise.sigma_acc
        self._q_rel = noise.sigma_acc_rel * noise.sigma_acc_rel
        self.r = noise.sigma_zupt * noise.sigma_zupt
        self._every = max(1, round(rate_hz / COV_RATE_HZ))
        self.P = np.zeros((15, 15))
        self._F = np.eye(15)  # the transition: its changing blocks are written per step
        self._F_flat = self._F.reshape(225)
        self._F_T = self._F.T  # a view: follows what is written into F
        self._FP = np.zeros((15, 15))  # F·P, scratch
        self._F_vals = np.zeros(len(_F_AT))
        self._F_buf = self._F_vals.data  # its memory, which pack_into writes
        # the process noise of a step, zero but where _Q_AT says: written through a flat view and
        # added whole (P.flat[idx] += q, a flatiter's fancy get and set, cost 5.9 µs; this 1.3)
        self._Q = np.zeros((15, 15))
        self._Q_flat = self._Q.reshape(225)
        self._Q_vals = np.zeros(len(_Q_AT))
        self._Q_buf = self._Q_vals.data
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, tilt_sigma: float = 0.0, bg_sigma: tuple[float, float, float] = (0.0, 0.0, 0.0),
              ba_sigma: float = 0.0) -> None:
        """At rest at the origin, with the alignment's uncertainties: tilt (rad, roll and pitch;
        the heading is defined by the alignment), gyro bias per sensor axis (rad/s), accelerometer
        bias (m/s²)."""
        self.px = self.py = self.pz = 0.0
        self.vx = self.vy = self.vz = 0.0
        P = self.P
        P[:] = 0.0
        P[6, 6] = P[7, 7] = tilt_sigma * tilt_sigma
        for i in range(3):
            P[9 + i, 9 + i] = bg_sigma[i] * bg_sigma[i]
            P[12 + i, 12 + i] = ba_sigma * ba_sigma
        self._clear_sums()

    def relevel(self, tilt_sigma: float) -> None:
        """The attitude was just re-levelled from gravity (a walk's foot-flat after a gap): at
        rest, the tilt known to ``tilt_sigma``, its correlations with the rest forgotten; the
        heading keeps its variance, the biases keep what was learnt."""
        self.flush()
        self._forget_velocity_and_tilt(tilt_sigma)

    def _forget_velocity_and_tilt(self, tilt_sigma: float) -> None:
        """At rest, the velocity and the tilt uncorrelated with anything, the tilt known to
        ``tilt_sigma`` (after a re-levelling, or across a hole)."""
        self.vx = self.vy = self.vz = 0.0
        P = self.P
        P[_V, :] = 0.0
        P[:, _V] = 0.0
        P[6:8, :] = 0.0
        P[:, 6:8] = 0.0
        P[6, 6] = P[7, 7] = tilt_sigma * tilt_sigma

    def _clear_sums(self) -> None:
        self._k = 0
        self._t = 0.0
        self._sf = [0.0, 0.0, 0.0]  # Σ f_nav·dt since the last covariance step
        self._a2 = 0.0  # Σ ‖a‖²·dt² (the acceleration-relative velocity noise)
        self._w2 = 0.0  # Σ ‖ω‖²·dt (the rate-relative attitude noise)

    def velocity_nis(self) -> float:
        """The velocity's normalised innovation squared against zero, vᵀ (P_vv + R)⁻¹ v: how
        unlikely the filter finds the velocity it has at a zero-velocity instant (χ², 3 dof)."""
        self.flush()
        S = self.P[_V, _V].copy()
        S[0, 0] += self.r
        S[1, 1] += self.r
        S[2, 2] += self.r
        v = np.array((self.vx, self.vy, self.vz))
        return float(v @ np.linalg.solve(S, v))

    def inflate_attitude(self, var: float) -> None:
        """The attitude's variance grows by ``var`` (rad²) on every axis: a clipped gyro sample,
        whose rotation beyond the range is unknown."""
        P = self.P
        P[6, 6] += var
        P[7, 7] += var
        P[8, 8] += var

    def propagate(self, a_prev: tuple[float, float, float], a: tuple[float, float, float], dt: float,
                  w2: float, inflate: bool = False) -> None:
        """One sample: the nominal p, v by the trapezoid (eq. 15) of the gravity-free specific
        force ``a`` (nav), the covariance's inputs summed (``w2`` = ‖ω‖², the bias-corrected
        rate); ``inflate``: samples were lost just before (the motion in the hole is unknown)."""
        h = 0.5 * dt
        vx0, vy0, vz0 = self.vx, self.vy, self.vz
        ax, ay, az = a
        vx = vx0 + (a_prev[0] + ax) * h
        vy = vy0 + (a_prev[1] + ay) * h
        vz = vz0 + (a_prev[2] + az) * h
        self.px += (vx0 + vx) * h
        self.py += (vy0 + vy) * h
        self.pz += (vz0 + vz) * h
        self.vx, self.vy, self.vz = vx, vy, vz
        sf = self._sf
        sf[0] += ax * dt
        sf[1] += ay * dt
        sf[2] += (az + self.g) * dt
        self._t += dt
        self._a2 += (ax * ax + ay * ay + az * az) * dt * dt
        self._w2 += w2 * dt
        if inflate:
            self.inflate_velocity(100.0 * self._q_acc * dt)
        self._k += 1
        if self._k >= self._every:
            self.flush()

    def flush(self) -> None:
        """Move the covariance over the samples summed since its last step (first order)."""
        T = self._t
        if T <= 0.0:
            return
        foot = self.foot
        w, x, y, z = foot.q if foot is not None else (1.0, 0.0, 0.0, 0.0)
        sx, sy, sz = self._sf
        # R (body → nav) and −[Δv×], the velocity error a tilt error makes over the interval
        # (Δv = ∫ f dt), written into the preallocated transition's blocks
        r00, r01, r02 = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)
        r10, r11, r12 = 2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)
        r20, r21, r22 = 2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)
        mt = -T
        h = 0.5 * T
        mtr = [mt * r00, mt * r01, mt * r02, mt * r10, mt * r11, mt * r12, mt * r20, mt * r21, mt * r22]
        _F_PACK.pack_into(
            self._F_buf, 0, *mtr, *mtr,
            0.0, sz, -sy, -sz, 0.0, sx, sy, -sx, 0.0,
            0.0, h * sz, -h * sy, -h * sz, 0.0, h * sx, h * sy, -h * sx, 0.0,
            h * (sy * r20 - sz * r10), h * (sy * r21 - sz * r11), h * (sy * r22 - sz * r12),
            h * (sz * r00 - sx * r20), h * (sz * r01 - sx * r21), h * (sz * r02 - sx * r22),
            h * (sx * r10 - sy * r00), h * (sx * r11 - sy * r01), h * (sx * r12 - sy * r02),
            T, T, T,
        )  # the blocks of _F_AT, in its order
        self._F_flat[_F_AT] = self._F_vals
        # np.dot into scratch, not ``F @ P @ F.T``: the same BLAS products, bit for bit, without the
        # matmul ufunc's dispatch and one allocation (4.6 → 2.1 µs)
        FP = self._FP
        np.dot(self._F, self.P, out=FP)
        P = np.dot(FP, self._F_T)
        n = self.noise
        qa = self._q_acc * T + self._q_rel * self._a2
        qp, qpv = qa * T * T / 3.0, qa * h
        qt = n.sigma_gyro * n.sigma_gyro * T + n.sigma_gyro_rel * n.sigma_gyro_rel * self._w2 * T
        qg, qb = n.bg_walk * n.bg_walk * T, n.ba_walk * n.ba_walk * T
        _Q_PACK.pack_into(self._Q_buf, 0, qp, qp, qp, qa, qa, qa, qt, qt, qt, qg, qg, qg, qb, qb, qb,
                          qpv, qpv, qpv, qpv, qpv, qpv)
        self._Q_flat[_Q_AT] = self._Q_vals
        P += self._Q
        self.P = P
        self._clear_sums()

    def due(self) -> bool:
        """A zero-velocity update is due on this sample (the covariance schedule's)."""
        return self._k == 0

    def inflate_velocity(self, var: float) -> None:
        """The velocity's variance grows by ``var`` (m²/s²) on every axis: an over-range sample or
        a hole whose Δv is unknown, so that the next zero-velocity update moves the position."""
        P = self.P
        P[3, 3] += var
        P[4, 4] += var
        P[5, 5] += var

    def bridge(self, dt: float, tilt_sigma: float) -> None:
        """A gap too long to integrate across: keep the position, forget the velocity and the
        attitude's tilt (``tilt_sigma``: until the next foot-flat re-levels it)."""
        self.flush()
        self._forget_velocity_and_tilt(tilt_sigma)
        q = self._q_acc * 100.0  # the motion in the hole is unknown
        P = self.P
        i3 = np.arange(3)
        P[i3, i3] += q * dt * dt * dt / 3.0
        P[i3 + 3, i3 + 3] = q * dt

    def zupt(self, r_extra: float = 0.0) -> None:
        """Zero-velocity pseudo-measurement of all three velocities (variance r + ``r_extra``):
        the innovation corrects position, velocity, tilt and both biases through the covariance."""
        self._update3(_V, (-self.vx, -self.vy, -self.vz), self.r + r_extra)

    def heading(self, yaw_err: float, var: float) -> None:
        """A heading measurement: the nav-frame yaw error ``yaw_err`` (rad) that the magnetometer
        saw (``SegmentOrientation.yaw_err``), with variance ``var``. Against the covariance of the
        last step (≤ 40 ms old, ``COV_RATE_HZ``: the heading's variance moves by far less than ``var``
        in it)."""
        P = self.P
        k = P[:, 8] / (P[8, 8] + var)
        self.P = P - np.outer(k, P[8])
        self._inject(k * yaw_err)

    def bias_measurement(self, residual: tuple[float, float, float], var: float) -> None:
        """A zero-rate measurement: a still block's mean rate minus the current gyro bias
        (``residual``, sensor frame) observes the bias error, with variance ``var`` per axis."""
        self._update3(_BG, residual, var)

    def _update3(self, block: slice, residual: tuple[float, float, float], var: float) -> None:
        """A measurement of one 3-state block of the error (H selects it), with variance ``var``
        on each axis: the Kalman update, in the form P − K H P, symmetrised."""
        self.flush()
        P = self.P
        S = P[block, block].copy()
        S[0, 0] += var
        S[1, 1] += var
        S[2, 2] += var
        PHt = P[:, block]
        K = np.linalg.solve(S, PHt.T).T  # S is symmetric
        P = P - K @ PHt.T
        self.P = 0.5 * (P + P.T)
        self._inject(K @ np.array(residual))

    def _inject(self, dx_array: np.ndarray) -> None:
        """Move the nominal state by the estimated error (the error state is zero again).

        The error as Python floats first (``tolist``): numpy scalars would make the nominal state
        numpy scalars too, and every later sample's arithmetic on it several times slower."""
        dx: list[float] = dx_array.tolist()
        self.px += dx[0]
        self.py += dx[1]
        self.pz += dx[2]
        self.vx += dx[3]
        self.vy += dx[4]
        self.vz += dx[5]
        foot = self.foot
        if foot is not None:
            foot.correct((dx[6], dx[7], dx[8]), (dx[9], dx[10], dx[11]), (dx[12], dx[13], dx[14]))

    def rotate_nav(self, d: float) -> None:
        """The nav frame turned (nav' = Rz(−d) nav, the hard-iron fit): rotate the state and the
        covariance of its nav-frame parts."""
        self.flush()
        cd, sd = math.cos(d), math.sin(d)
        self.px, self.py = cd * self.px + sd * self.py, -sd * self.px + cd * self.py
        self.vx, self.vy = cd * self.vx + sd * self.vy, -sd * self.vx + cd * self.vy
        rz = np.array(((cd, sd, 0.0), (-sd, cd, 0.0), (0.0, 0.0, 1.0)))
        T = np.eye(15)
        T[_P, _P] = T[_V, _V] = T[_TH, _TH] = rz
        self.P = T @ self.P @ T.T
