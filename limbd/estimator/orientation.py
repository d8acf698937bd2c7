"""Segment orientation: one sensor's attitude with its gyro bias and its magnetometer gates.

One ``SegmentOrientation`` per worn sensor (thigh, shank, foot), like Fusion's ``FusionAhrs`` with
its ``FusionBias`` beside it. Per sample (``step``), O(1), scalar:

* the gyro bias (and the accelerometer's bias along gravity) is re-estimated while the sensor is
  perfectly still, merged by weight with what earlier standstills found (fading with
  ``bias_memory_s``), so a short still run cannot overwrite a long one;
* the rotation over the sample interval is the trapezoidal mean of two rates plus the coning term;
* the magnetometer is used only when its norm, its dip and its heading agree with the reference
  field seen at alignment (a rejection timeout trusts a steady field again, as Fusion does), and
  on every ``mag_every``-th sample;
* one Madgwick step (``madgwick.py``: THE step) with the gain the caller gives: the foot's
  stance gate, the chain-compensated gain of a shank/thigh while the foot is flat, or the
  shank/thigh schedule.

The segment knows nothing of the other segments; ``LimbEstimator`` wires them (the foot's
hard-iron fit, ``hardiron.FootHardIron``, switches this segment's pre-fit heading gate).
"""

from __future__ import annotations

import math

from limbd.estimator.alignment import initial_orientation
from limbd.estimator.config import EstimatorConfig
from limbd.estimator.madgwick import madgwick_step
from limbd.estimator.quat import IDENTITY, Quat, Vec3, qexp, qmul, qnormalize, qrow_z, qz, yaw_of
from limbd.estimator.types import ImuReading
from limbd.frozen import Frozen

# |‖a‖/g − 1| below this (with ‖ω‖ < bias_gyro_max) is "perfectly still" for the bias estimate:
# 0.02 g = 0.2 m/s², 10× the accelerometer's per-sample noise (0.02 m/s² rms, the paper's Table I,
# as limbd.sim.imu models the MTx), while a foot or leg that moves at all changes ‖a‖ by ≥ 1 m/s²
STILL_ACC_DEV = 0.02
# tan(a/2)/(a/2) by its series below this a² (a = 0.4 rad per sample): the series' error < 1e-7 there
TAN_SERIES_MAX2 = 0.16
# beyond 3 rad per sample (tan(a/2) diverges at π) the first-order step is left unscaled
TAN_SCALE_MAX = 3.0
# floor of the dip gate (rad of sin(dip)): near a vertical field cos(dip) → 0 would close the gate
DIP_TOL_MIN = 1e-3


def to_prior_frame(rx: float, ry: float, rz: float, vx: float, vy: float, vz: float) -> Vec3:
    """A world-fixed vector read in the sensor frame at sample k, expressed in the frame of
    sample k−1: R(θ) v, θ = (rx, ry, rz) the sensor's rotation vector over the interval.

    Why: the Madgwick step (``madgwick.py``, as ``ahrs``) takes its gradient at the prior
    attitude q(k−1) against the reading of sample k, so while the segment turns at ω the
    correction pulls the attitude one sample's rotation (ω·dt) behind the truth; its normalised
    gradient corrects at the full gain for any mismatch, so the attitude settles there: a
    shank pitching forward over the flat foot at 1-2.5 rad/s stood 0.6-1.4° behind (knee and
    ankle angles +0.6° on a noise-free straight walk). Rodrigues' formula with the series of
    sin a / a and (1 − cos a) / a² (a = |θ| ≤ 0.1 rad at 10 rad/s, 100 Hz: error < 1e-7)."""
    a2 = rx * rx + ry * ry + rz * rz
    s1 = 1.0 - a2 * (1.0 / 6.0 - a2 / 120.0)
    s2 = 0.5 - a2 * (1.0 / 24.0 - a2 / 720.0)
    cx, cy, cz = ry * vz - rz * vy, rz * vx - rx * vz, rx * vy - ry * vx  # θ × v
    dx, dy, dz = ry * cz - rz * cy, rz * cx - rx * cz, rx * cy - ry * cx  # θ × (θ × v)
    return (vx + s1 * cx + s2 * dx, vy + s1 * cy + s2 * dy, vz + s1 * cz + s2 * dz)


def acc_bias_along_gravity(acc: tuple[float, ...], g: float) -> Vec3:
    """Accelerometer bias along gravity from a still mean reading: ‖a‖ − g along a/‖a‖.

    Why: with g taken from the same reading (``gravity = 0``) this bias vanishes from the
    vertical channel at rest, but not when the foot pitches in swing: there it turns into the
    horizontal (b·sin θ forward at push-off, backward at heel strike, zero net velocity so the
    ZUPT cannot see it) and shortens or lengthens every stride by ~2 mm per 0.03 m/s² (the
    −0.1…−0.3 % distance bias of the synthetic walks). Only a known g (``g`` > 0) separates it;
    the horizontal bias components stay unobservable (absorbed in the levelling).
    """
    an = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
    if g <= 0.0 or an <= 0.0:
        return (0.0, 0.0, 0.0)
    k = (an - g) / an
    return (k * acc[0], k * acc[1], k * acc[2])


class OrientationConfig(Frozen):
    """A segment's orientation settings (the ``[estimator]`` keys of the same names).

    ``beta_marg`` / ``beta_imu`` are the gains of the shank/thigh schedule (``step`` with a
    negative gate): with a foot worn the estimator passes ``beta_chain_swing`` for both.
    """

    beta_marg: float
    beta_imu: float
    acc_reject: float
    use_magnetometer: bool
    mag_every: int
    mag_norm_tol: float
    mag_dip_tol_deg: float
    mag_heading_tol_deg: float
    mag_recover_s: float
    bias_still_s: float
    bias_memory_s: float
    bias_gyro_max: float
    gravity: float  # the known local g (0: unknown, no accelerometer bias is estimated)

    @classmethod
    def of(cls, config: EstimatorConfig, with_foot: bool) -> OrientationConfig:
        """The orientation slice of an ``EstimatorConfig`` (shank/thigh gains per ``with_foot``)."""
        c = config
        bm, bi = (c.beta_chain_swing, c.beta_chain_swing) if with_foot else (c.beta_marg, c.beta_imu)
        return cls(
            bm,
            bi,
            c.acc_reject,
            c.use_magnetometer,
            c.mag_every,
            c.mag_norm_tol,
            c.mag_dip_tol_deg,
            c.mag_heading_tol_deg,
            c.mag_recover_s,
            c.bias_still_s,
            c.bias_memory_s,
            c.bias_gyro_max,
            c.gravity,
        )


class SegmentOrientation:
    """Orientation state of one sensor (sensor → nav) with its biases and magnetometer gates.

    Nav frame: z up; x = magnetic north when every sensor used its magnetometer at alignment
    (``mag_nav``), else this sensor's own x heading at alignment. The settings are copied into
    slots (the per-sample path reads them as plain attributes).
    """

    __slots__ = (
        "ab",
        "acc_reject",
        "b_base",
        "beta_imu",
        "beta_marg",
        "bias_fade",
        "bias_n",
        "bias_t",
        "bias_w",
        "bias_w2",
        "bx",
        "by",
        "bz",
        "dip_tol_deg",
        "g_known",
        "hi_ok",
        "inv_g",
        "learn_bias",
        "m0",
        "mag_dip_sin",
        "mag_dip_tol",
        "mag_every",
        "mag_head_tan",
        "mag_k",
        "mag_nav",
        "mag_norm",
        "mag_recover_n",
        "mag_rej",
        "mag_tol",
        "mag_used",
        "mag_yaw_only",
        "mb",
        "name",
        "prefit_turn",
        "q",
        "q0",
        "rate_prev",
        "rate_prev2",
        "rot_inc",
        "still_a",
        "still_e",
        "still_n",
        "still_rate",
        "still_s",
        "use_mag",
        "yaw_err",
    )

    def __init__(self, name: str, config: OrientationConfig, rate_hz: float) -> None:
        c = config
        self.name = name
        self.q: Quat = IDENTITY  # sensor -> nav
        self.q0: Quat = IDENTITY  # sensor -> nav at alignment
        self.bx = self.by = self.bz = 0.0
        # accelerometer bias along gravity (sensor frame): ‖a‖ at rest minus the known local g
        self.ab = (0.0, 0.0, 0.0)
        # the biases' weight (samples of still data behind them, fading with bias_memory_s) and
        # when they were last estimated; b_base: (bias, ab, weight) when this still run began
        self.bias_w = 0.0
        self.bias_t = 0.0
        self.b_base: tuple[float, ...] = (0.0,) * 7
        self.mag_norm = 0.0  # 0: no usable reference field
        self.mag_dip_sin = 0.0
        self.mag_dip_tol = 0.0
        self.mag_used = False
        self.mag_nav = False  # all sensors share a magnetic nav frame (set at alignment)
        self.mb = (0.0, 0.0, 0.0)  # magnetometer hard-iron offset (sensor frame), subtracted
        self.m0: tuple[float, ...] | None = None  # raw mean field at alignment (sensor frame)
        self.mag_k = 0
        self.mag_rej = 0
        # > 0: before the hard-iron fit, use the field only this close (rad) to the alignment
        # heading (``FootHardIron`` sets it on the foot); hi_ok: this sample's field passed the gates
        self.prefit_turn = 0.0
        self.hi_ok = False
        self.still_n = 0
        self.still_s = [0.0, 0.0, 0.0]
        self.still_a = [0.0, 0.0, 0.0]
        self.still_e = (0.0, 0.0, 0.0)  # the still sums at the last block's end
        # the mean raw rate of the last block of bias_still_s perfectly still samples, when the
        # biases are not learnt here (``learn_bias`` False); taken by ``take_still_rate``
        self.still_rate: Vec3 | None = None
        self.rate_prev: Vec3 | None = None  # bias-corrected rate, last sample
        self.rate_prev2: Vec3 | None = None  # ... and the one before (ω̇, chain compensation)
        self.rot_inc = (0.0, 0.0, 0.0)  # rotation vector of the last sample interval (sensor frame)
        # settings, as slots
        self.beta_marg, self.beta_imu = c.beta_marg, c.beta_imu
        self.acc_reject, self.mag_tol = c.acc_reject, c.mag_norm_tol
        self.use_mag = c.use_magnetometer
        self.mag_every = c.mag_every
        self.mag_head_tan = math.tan(math.radians(c.mag_heading_tol_deg))
        self.mag_recover_n = max(1, round(c.mag_recover_s * rate_hz / c.mag_every))
        self.dip_tol_deg = c.mag_dip_tol_deg
        self.bias_n = max(2, round(c.bias_still_s * rate_hz))
        self.bias_w2 = c.bias_gyro_max * c.bias_gyro_max
        self.bias_fade = 1.0 / c.bias_memory_s if c.bias_memory_s > 0 else 1e12
        self.g_known = c.gravity
        self.inv_g = 1.0 / 9.81  # the estimator's g, set at alignment
        # re-estimate the biases from this sensor's own still runs; off for the foot, whose
        # biases the navigation filter learns from the zero-velocity updates (navfilter.py)
        self.learn_bias = True
        # the field corrects no attitude here, it is measured: ``yaw_err`` is the heading error it
        # saw (the foot: the navigation filter weighs it, navfilter.FootNavFilter.heading)
        self.mag_yaw_only = False
        self.yaw_err = 0.0

    def align(
        self, acc: tuple[float, ...], gyr: tuple[float, ...], mag: tuple[float, ...] | None, n: int, t: float
    ) -> bool:
        """Initial orientation from a mean reading (``n`` still samples, ending at ``t``); the
        gyro bias is the mean rate, the accelerometer's bias along gravity ‖a‖ − g. ``n`` = 0: a
        foot-flat's mean on the walk, not a standstill's: its ‖a‖ carries the foot's sway, so no
        accelerometer bias is taken from it. Returns whether the magnetometer gave the heading."""
        q, used = initial_orientation(acc, mag, self.use_mag)
        self.q = self.q0 = q
        self.bx, self.by, self.bz = gyr
        self.bias_w, self.bias_t = float(n), t
        self.ab = acc_bias_along_gravity(acc, self.g_known) if n > 0 else (0.0, 0.0, 0.0)
        self.mag_norm = 0.0
        self.mb = (0.0, 0.0, 0.0)
        self.m0 = mag
        if mag is not None and self.use_mag:
            mn = math.sqrt(sum(v * v for v in mag))
            if mn > 0.0:
                self.mag_norm = mn
                rz = qrow_z(q)
                sin_dip = (rz[0] * mag[0] + rz[1] * mag[1] + rz[2] * mag[2]) / mn
                self.mag_dip_sin = sin_dip
                dip = math.asin(max(-1.0, min(1.0, sin_dip)))
                self.mag_dip_tol = max(DIP_TOL_MIN, math.cos(dip) * math.radians(self.dip_tol_deg))
        return used

    def correct(self, d_theta: Vec3, d_bg: Vec3, d_ba: Vec3) -> None:
        """The navigation filter's correction (``navfilter.FootNavFilter.zupt``): the attitude by
        the nav-frame rotation ``d_theta`` (q ← exp(δθ) ⊗ q), the gyro and accelerometer biases
        by their errors (sensor frame)."""
        self.q = qnormalize(qmul(qexp(*d_theta), self.q))
        self.bx += d_bg[0]
        self.by += d_bg[1]
        self.bz += d_bg[2]
        ab = self.ab
        self.ab = (ab[0] + d_ba[0], ab[1] + d_ba[1], ab[2] + d_ba[2])

    def take_still_rate(self) -> Vec3 | None:
        """The mean raw rate of a block of ``bias_still_s`` perfectly still samples, once (None
        until the next block): a zero-rate measurement of the gyro bias."""
        r, self.still_rate = self.still_rate, None
        return r

    @property
    def gyro_bias(self) -> Vec3:
        return (self.bx, self.by, self.bz)

    def set_attitude(self, q: Quat) -> None:
        """The attitude re-integrated by the caller (the push-off look-back, ``strapdown.py``)."""
        self.q = q

    def turn_nav(self, d: float) -> None:
        """The nav frame turned by ``d`` about z (nav' = Rz(−d) nav: the foot's hard-iron fit
        re-defined north): the attitude and the alignment attitude turn with it."""
        rz = qz(-d)
        self.q = qmul(rz, self.q)
        self.q0 = qmul(rz, self.q0)

    def relevel_tilt(self, acc: tuple[float, ...]) -> None:
        """Re-level from one foot-flat's mean specific force, keeping the heading (after a gap
        the attitude is stale: the foot turned meanwhile, by an unknown amount)."""
        yaw = yaw_of(self.q)
        q, _ = initial_orientation(acc, None, False)
        self.q = qmul(qz(yaw - yaw_of(q)), q)

    def level(self, acc: tuple[float, ...]) -> None:
        """Orientation from gravity alone, heading = the sensor's x (no common magnetic nav frame)."""
        q, _ = initial_orientation(acc, None, False)
        self.q = self.q0 = q

    def relevel(self, acc: tuple[float, ...], gyr: tuple[float, ...], n: int, t: float) -> None:
        """Re-level at a later standstill, keeping the heading; the biases are re-estimated."""
        self.relevel_tilt(acc)
        self.bx, self.by, self.bz = gyr
        self.bias_w, self.bias_t = float(n), t
        self.ab = acc_bias_along_gravity(acc, self.g_known)

    def _still_sample(self, rg: Vec3, ra: Vec3, t: float) -> None:
        """A perfectly still sample: into the still run; every ``bias_still_s`` of it the biases
        are merged by weight (shank, thigh), or the block's mean rate is kept for the navigation
        filter (the foot: ``take_still_rate``)."""
        st = self.still_s
        st[0] += rg[0]
        st[1] += rg[1]
        st[2] += rg[2]
        sa = self.still_a
        sa[0] += ra[0]
        sa[1] += ra[1]
        sa[2] += ra[2]
        self.still_n += 1
        n = self.still_n
        if n == 1:
            # a still run begins: what we know so far, its weight faded by its age
            w0 = self.bias_w * math.exp(-max(0.0, t - self.bias_t) * self.bias_fade)
            self.b_base = (self.bx, self.by, self.bz, *self.ab, w0)
        if n % self.bias_n == 0 and not self.learn_bias:
            # the foot: this block's mean rate is a measurement of the bias for the
            # navigation filter (``still_rate``), weighed there with its uncertainty
            e = self.still_e
            k = 1.0 / self.bias_n
            self.still_rate = ((st[0] - e[0]) * k, (st[1] - e[1]) * k, (st[2] - e[2]) * k)
            self.still_e = (st[0], st[1], st[2])
        elif n >= self.bias_n and n % self.bias_n == 0:
            # this run's mean, merged with the earlier estimate by weight: a short still run
            # (noise breaks a standstill often) must not overwrite a long one's estimate
            b = self.b_base
            w0 = b[6]
            k0, k1 = w0 / (w0 + n), n / (w0 + n)  # weights of the earlier estimate and this run's
            self.bx = k0 * b[0] + k1 * st[0] / n
            self.by = k0 * b[1] + k1 * st[1] / n
            self.bz = k0 * b[2] + k1 * st[2] / n
            ab_run = acc_bias_along_gravity((sa[0] / n, sa[1] / n, sa[2] / n), self.g_known)
            self.ab = (k0 * b[3] + k1 * ab_run[0], k0 * b[4] + k1 * ab_run[1], k0 * b[5] + k1 * ab_run[2])
            self.bias_w = w0 + n
            self.bias_t = t or 0.0

    def _still_broken(self) -> None:
        """The still run ended: its sums restart."""
        self.still_n = 0
        self.still_e = (0.0, 0.0, 0.0)
        st = self.still_s
        st[0] = st[1] = st[2] = 0.0
        sa = self.still_a
        sa[0] = sa[1] = sa[2] = 0.0

    def step(
        self, r: ImuReading, t: float, dt: float, beta_gate: float, flat: bool = False, prior_acc: Vec3 | None = None
    ) -> Vec3:
        """One orientation step at sample time ``t`` (bias removal, gain schedule, mag gating).

        ``beta_gate`` < 0: shank/thigh schedule (β_marg/β_imu, 0 when |‖a‖/g − 1| > acc_reject);
        ≥ 0: that gain (the foot's stance gate, the chain gain). ``flat``: the sensor is flat
        (the foot in stance): with ``mag_yaw_only`` the field is gated and measured then.
        ``prior_acc``: the gravity reading to correct against, of the last sample (in its frame,
        where the step takes its gradient): the chain's compensated gravity, whose ω̇ is a
        central difference one sample late. Returns the bias-corrected rate.
        """
        rg = r.gyr
        gx = rg[0] - self.bx
        gy = rg[1] - self.by
        gz = rg[2] - self.bz
        ra = r.acc
        ab = self.ab
        ax, ay, az = ra[0] - ab[0], ra[1] - ab[1], ra[2] - ab[2]
        dev = math.sqrt(ax * ax + ay * ay + az * az) * self.inv_g - 1.0
        if dev < 0.0:
            dev = -dev
        w2 = gx * gx + gy * gy + gz * gz
        # gyro bias re-estimation while perfectly still
        if w2 < self.bias_w2 and dev < STILL_ACC_DEV:
            self._still_sample(rg, ra, t)
        elif self.still_n:
            self._still_broken()
        if beta_gate < 0.0:
            marg_b, imu_b = (self.beta_marg, self.beta_imu) if dev < self.acc_reject else (0.0, 0.0)
        else:
            marg_b = imu_b = beta_gate
        m = r.mag
        used = False
        self.mag_k += 1
        if (
            m is not None
            and (marg_b > 0.0 or (flat and self.mag_yaw_only))
            and self.mag_norm > 0.0
            and self.mag_nav
            and self.mag_k >= self.mag_every
        ):
            self.mag_k = 0
            mb = self.mb
            mx, my, mz = m[0] - mb[0], m[1] - mb[1], m[2] - mb[2]
            mn = math.sqrt(mx * mx + my * my + mz * mz)
            if mn > 0.0 and abs(mn / self.mag_norm - 1.0) < self.mag_tol:
                w, x, y, z = self.q
                sd = (2.0 * (x * z - w * y) * mx + 2.0 * (y * z + w * x) * my + (1.0 - 2.0 * (x * x + y * y)) * mz) / mn
                if abs(sd - self.mag_dip_sin) < self.mag_dip_tol:
                    # heading innovation: the field in the nav frame must point (nearly) to +x;
                    # a disturbance that keeps norm and dip still turns the horizontal field
                    hx = (1.0 - 2.0 * (y * y + z * z)) * mx + 2.0 * (x * y - w * z) * my + 2.0 * (x * z + w * y) * mz
                    hy = 2.0 * (x * y + w * z) * mx + (1.0 - 2.0 * (x * x + z * z)) * my + 2.0 * (y * z - w * x) * mz
                    used = hx > 0.0 and abs(hy) < self.mag_head_tan * hx
                    self.yaw_err = -math.atan2(hy, hx) if hx > 0.0 else 0.0
                    if used:
                        self.mag_rej = 0
                    else:
                        # norm and dip fine but heading off for long: our heading drifted, not
                        # the field (rejection timeout, like Fusion's): trust the field again
                        self.mag_rej += 1
                        used = self.mag_rej > self.mag_recover_n
            if used and self.prefit_turn > 0.0:
                # before the hard-iron fit the field's heading is off by up to 2·|offset|/H·
                # sin(Δψ/2) after a turn Δψ from the alignment heading (zero there by definition):
                # beyond mag_prefit_turn_deg the gyro alone is the better heading
                self.hi_ok = True  # still a point for the fit
                used = abs(math.remainder(yaw_of(self.q) - yaw_of(self.q0), 2.0 * math.pi)) < self.prefit_turn
        # Rotation over the sample interval: the mean of the previous and the current rate
        # (trapezoidal, like eq. 15) plus the coning term, scaled so that the filter's
        # first-order step q + ½ q⊗ω dt (then normalised) rotates by exactly that angle (eq. 6 is
        # the exact exponential). The right-endpoint rate leads the attitude by ω·dt/2 (~3° at a
        # 10 rad/s swing at 100 Hz) and tilts the swing acceleration into the vertical.
        rp = self.rate_prev
        self.rate_prev2 = rp
        self.rate_prev = (gx, gy, gz)
        if rp is not None:
            px, py, pz = rp
            h = 0.5 * dt
            k = dt * dt / 12.0
            ix = (px + gx) * h + k * (py * gz - pz * gy)
            iy = (py + gy) * h + k * (pz * gx - px * gz)
            iz = (pz + gz) * h + k * (px * gy - py * gx)
        else:
            ix, iy, iz = gx * dt, gy * dt, gz * dt
        self.rot_inc = (ix, iy, iz)  # kept for the push-off re-integration (strapdown.py)
        a2 = ix * ix + iy * iy + iz * iz
        if a2 < TAN_SERIES_MAX2:  # tan(a/2)/(a/2) by its series
            f = (1.0 + a2 * (1.0 / 12.0 + a2 * (1.0 / 120.0 + a2 * (17.0 / 20160.0)))) / dt
        else:
            ang = math.sqrt(a2)
            f = (math.tan(0.5 * ang) / (0.5 * ang) if ang < TAN_SCALE_MAX else 1.0) / dt
        ix *= f
        iy *= f
        iz *= f
        # one Madgwick step: with the field when it passed the gates, gravity only, or (gain 0:
        # swing) the gyro integration alone. The step takes its gradient at the prior q (sample
        # k−1), so the readings of sample k go into that frame first (to_prior_frame)
        if prior_acc is not None:
            ax, ay, az = prior_acc[0] - ab[0], prior_acc[1] - ab[1], prior_acc[2] - ab[2]
        elif marg_b > 0.0 or imu_b > 0.0:
            ax, ay, az = to_prior_frame(*self.rot_inc, ax, ay, az)
        if used and not self.mag_yaw_only:
            mx, my, mz = to_prior_frame(*self.rot_inc, mx, my, mz)
            self.q = madgwick_step(self.q, ix, iy, iz, ax, ay, az, marg_b, dt, (mx, my, mz))
        else:
            self.q = madgwick_step(self.q, ix, iy, iz, ax, ay, az, imu_b, dt)
        self.mag_used = used
        return gx, gy, gz
