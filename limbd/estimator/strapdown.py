"""The foot trajectory: strapdown integration with ZUPTs, the push-off re-integration, the swing.

Per foot sample (``step``, O(1)): the bias-corrected specific force rotated into the nav frame
minus gravity (eq. 14), integrated trapezoidally (eq. 15) by the foot's navigation filter
(``navfilter.FootNavFilter``); in stance a zero-velocity update and a ``LookBack`` record of the
sample; in swing the position for the clearance. Once per stride: at heel-off the late-detected
push-off samples are re-integrated (``_reintegrate``), at the next stance the swing's tilt error
is removed from the position (``_swing_tilt_correction``). Where the foot left its last stance
(``p_stance``, ``t_ho``) is kept here; the stride builder (``strides.py``) reads it.

Only the foot has a trajectory. The stride's validity record (``validity.StrideValidity``) is
told from here, where they are seen, about over-range samples and how likely the filter found the
velocity it had left at the landing.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

from limbd.estimator.config import EstimatorConfig
from limbd.estimator.navfilter import PEAK_ACC, FootNavFilter, NavNoise, clip_variance
from limbd.estimator.orientation import SegmentOrientation
from limbd.estimator.quat import Quat, Vec3, qrot, qturn
from limbd.estimator.stance import StanceEvent
from limbd.estimator.validity import StrideValidity
from limbd.frozen import Frozen

# s of stance kept for the push-off re-integration: long enough to reach back to the last still
# sample before a heel-off roll (50-150 ms of the foot rolling about the toes while the trailing
# windows still say stance; the roll's ZUPTs are then undone), and at least two detector windows
LOOKBACK_S = 0.5
# s of swing positions kept for the clearance: a swing lasts ≤ 0.6 s (and one longer than
# max_swing_s = 1.6 s is invalid anyway); at least SWING_BUFFER_MIN samples at very low rates
SWING_BUFFER_S = 10.0
SWING_BUFFER_MIN = 8
# the swing tilt correction applies to a heel-off → stance time within
# (TILT_SWING_MIN_S, max_foot_flat_s + TILT_SWING_EXTRA_S): shorter is a glitch of the detector,
# longer a standstill or a missed stance, where the velocity left is not a levelling error's
TILT_SWING_MIN_S = 0.1
TILT_SWING_EXTRA_S = 3.0
# rad: the tilt's 1σ after a gap too long to integrate across: the foot may have turned any way,
# but the next foot-flat re-levels it (LimbEstimator), to the alignment's accuracy
GAP_TILT_SIGMA = 0.1
# m² (10 cm): a first swing this long gives a better provisional forward than the sensor's x axis
FOLLOW_SWING_MIN_M2 = 0.01


# records are built with tuple.__new__ (what NamedTuple._make does, without its Python frame):
# one per stance / swing sample, so the named record costs no more than the bare tuple it was
_record = tuple.__new__


class LookBack(NamedTuple):
    """One stance sample kept for the push-off re-integration (``FootTrajectory._reintegrate``)."""

    a_nav: Vec3  # gravity-free specific force, nav frame
    dt: float
    moving: bool  # the foot already rotated or accelerated here (the stance was ending)
    p: Vec3  # position after this sample's update
    q: Quat  # foot attitude after this sample
    rot_inc: Vec3  # rotation vector of the sample interval, sensor frame
    acc: Vec3  # bias-corrected specific force, sensor frame


class SwingPoint(NamedTuple):
    """One swing sample's position (nav frame) for the clearance."""

    t: float
    x: float
    y: float
    z: float


class TrajectoryConfig(Frozen):
    """The foot trajectory's settings (the ``[estimator]`` keys of the same names)."""

    sigma_acc: float
    sigma_acc_rel: float
    sigma_zupt: float
    zupt_gyro_max: float
    zupt_var_max: float
    zupt_lever_m: float
    move_gyro: float
    move_acc: float
    max_gap_s: float
    acc_range: float
    swing_tilt_correction: bool
    max_tilt_correction_deg: float
    stance_end_attitude: bool
    max_foot_flat_s: float

    @classmethod
    def of(cls, config: EstimatorConfig) -> TrajectoryConfig:
        """The trajectory slice of an ``EstimatorConfig`` (or anything with these fields)."""
        return cls(**{k: getattr(config, k) for k in cls.__struct_fields__})


class FootTrajectory:
    """Strapdown + ZUPT state of the foot (nav frame), with its look-back and swing buffers."""

    __slots__ = (
        "a_prev",
        "acc_range",
        "cfg",
        "dt",
        "foot",
        "g",
        "has_stance",
        "kf",
        "leaving",
        "lever2",
        "lookback",
        "max_gap_s",
        "move_acc",
        "move_w2",
        "p_stance",
        "p_still",
        "stale",
        "swing_buf",
        "swing_cap",
        "swing_sat",
        "t_ho",
        "tilt_max2",
        "tilt_on",
        "validity",
        "zupt_var",
        "zupt_w2",
    )

    def __init__(
        self,
        config: TrajectoryConfig,
        foot: SegmentOrientation | None,
        validity: StrideValidity,
        rate_hz: float,
        window: int,
    ) -> None:
        """``foot``: the foot's orientation (its attitude is read, and re-integrated; ``None``
        without a foot sensor: then nothing is ever stepped); ``window``: the stance detector's
        longest window (samples), the look-back's minimum."""
        c = config
        self.cfg = c
        self.foot = foot
        self.validity = validity
        self.dt = 1.0 / rate_hz
        self.kf = FootNavFilter(NavNoise(c.sigma_acc, c.sigma_acc_rel, c.sigma_zupt), rate_hz, foot)
        self.g = 9.81  # the estimator's g, set at alignment
        self.a_prev: Vec3 = (0.0, 0.0, 0.0)
        n_lb = max(2 * window + 4, round(LOOKBACK_S * rate_hz))
        self.lookback: deque[LookBack] = deque(maxlen=n_lb)
        self.p_still: Vec3 | None = None  # the last still sample before the heel-off roll
        self.leaving: LookBack | None = None  # the sample at which the stance ended
        self.swing_buf: list[SwingPoint] = []
        self.swing_cap = max(SWING_BUFFER_MIN, round(SWING_BUFFER_S * rate_hz))
        self.swing_sat = False  # an over-range sample since the last stance onset
        self.p_stance: Vec3 = (0.0, 0.0, 0.0)  # where the foot left its last stance
        self.t_ho = 0.0  # ... and when (heel-off)
        self.has_stance = False  # a stance has been seen since alignment (the stride builder's)
        self.move_w2 = c.move_gyro * c.move_gyro
        self.move_acc = c.move_acc
        self.tilt_max2 = math.radians(c.max_tilt_correction_deg) ** 2
        self.tilt_on = c.swing_tilt_correction
        self.stale = False  # a gap left the attitude stale: the next foot-flat re-levels it
        self.zupt_w2 = c.zupt_gyro_max * c.zupt_gyro_max
        self.zupt_var = c.zupt_var_max if c.zupt_var_max > 0 else math.inf
        self.lever2 = c.zupt_lever_m * c.zupt_lever_m
        self.max_gap_s = c.max_gap_s
        self.acc_range = c.acc_range

    def reset(self, tilt_sigma: float, bg_sigma: Vec3, ba_sigma: float) -> None:
        """At alignment: at rest at the origin, with the alignment's uncertainties (rad, rad/s
        per sensor axis, m/s²: ``FootNavFilter.reset``)."""
        self.kf.g = self.g
        self.kf.reset(tilt_sigma, bg_sigma, ba_sigma)
        self.a_prev = (0.0, 0.0, 0.0)
        self.p_stance = (0.0, 0.0, 0.0)

    def step(
        self,
        fa: Vec3,
        ax: float,
        ay: float,
        az: float,
        w2: float,
        dt: float,
        missing: int,
        stance: bool,
        event: StanceEvent,
        t: float,
        var_acc: float,
    ) -> Vec3 | None:
        """One foot sample after its orientation step: ``fa`` raw, (ax, ay, az) bias-corrected
        specific force (sensor frame), ``w2`` = ‖ω‖² bias-corrected; ``stance``/``event``/
        ``var_acc`` from the stance detector. Returns the position before this sample's ZUPT in
        stance (for the clearance of a stride that ends here), else None."""
        # strapdown: nav-frame specific force minus gravity (eq. 14), trapezoidal (eq. 15)
        foot = self.foot
        # narrowed, not ignored: a ``type: ignore`` here made every product below a boxed-object
        # operation in the compiled build (callgrind: 27 PyNumber_Multiply a sample, 4 % of the loop)
        assert foot is not None, "step() without a foot sensor"
        w, x, y, z = foot.q
        anx = (1.0 - 2.0 * (y * y + z * z)) * ax + 2.0 * (x * y - w * z) * ay + 2.0 * (x * z + w * y) * az
        any_ = 2.0 * (x * y + w * z) * ax + (1.0 - 2.0 * (x * x + z * z)) * ay + 2.0 * (y * z - w * x) * az
        anz = 2.0 * (x * z - w * y) * ax + 2.0 * (y * z + w * x) * ay + (1.0 - 2.0 * (x * x + y * y)) * az - self.g
        kf = self.kf
        val = self.validity
        if dt > self.max_gap_s:
            kf.bridge(dt, GAP_TILT_SIGMA)
            self.a_prev = (0.0, 0.0, 0.0)
            self.stale = True
        else:
            kf.propagate(self.a_prev, (anx, any_, anz), dt, w2, inflate=missing > 0)
            self.a_prev = (anx, any_, anz)
            if val.acc_clipped(fa):
                # over-range: the true specific force is unknown -> the velocity error is a
                # step here; tell the filter so the next ZUPT moves the position accordingly
                kf.inflate_velocity(clip_variance(self.acc_range, PEAK_ACC, dt))
                self.swing_sat = True
        if stance:
            if event == StanceEvent.ONSET:
                val.land_nis = kf.velocity_nis()
                if self.has_stance and self.tilt_on:
                    self._swing_tilt_correction(t)
            p_before = (kf.px, kf.py, kf.pz)
            if w2 < self.zupt_w2 and var_acc < self.zupt_var and (event == StanceEvent.ONSET or kf.due()):
                # a foot still rolling about heel or toe moves its sensor at ≈ ‖ω‖·lever; the
                # update runs on the covariance's schedule, and at the onset (the stride's end)
                kf.zupt(self.lever2 * w2)
            an = math.sqrt(ax * ax + ay * ay + az * az)
            moving = w2 > self.move_w2 or abs(an - self.g) > self.move_acc
            rec = ((anx, any_, anz), dt, moving, (kf.px, kf.py, kf.pz), foot.q, foot.rot_inc, (ax, ay, az))
            self.lookback.append(_record(LookBack, rec))
            return p_before
        if len(self.swing_buf) < self.swing_cap:
            self.swing_buf.append(_record(SwingPoint, (t, kf.px, kf.py, kf.pz)))
        if event == StanceEvent.END:  # the stance just ended: this sample closes the look-back (heel_off)
            self.leaving = LookBack((anx, any_, anz), dt, True, (0.0, 0.0, 0.0), foot.q, foot.rot_inc, (ax, ay, az))
        return None

    def releveled(self, tilt_sigma: float) -> None:
        """The foot's attitude was re-levelled after a gap (``LimbEstimator``): the filter's tilt
        is known again to ``tilt_sigma``, and the look-back's attitudes (stale) are dropped."""
        self.kf.relevel(tilt_sigma)
        self.lookback.clear()
        self.stale = False

    def heel_off(self, t: float) -> None:
        """The stance ended at this sample (after ``step``): re-integrate its late push-off
        samples, note where and when the foot left, start a new swing."""
        kf = self.kf
        self.t_ho = t - self._reintegrate(self.leaving)  # type: ignore[arg-type]
        self.p_stance = self.p_still or (kf.px, kf.py, kf.pz)
        self.swing_buf.clear()

    def swing_offset(self) -> tuple[float, float] | None:
        """Horizontal displacement since the last stance once it exceeds 10 cm (the first swing's
        direction: a provisional forward), else None."""
        kf, ps = self.kf, self.p_stance
        dx, dy = kf.px - ps[0], kf.py - ps[1]
        if dx * dx + dy * dy > FOLLOW_SWING_MIN_M2:
            return dx, dy
        return None

    def rotate_nav(self, d: float) -> None:
        """The foot's nav frame turned (nav' = Rz(−d) nav, the hard-iron fit): rotate the state."""
        cd, sd = math.cos(d), math.sin(d)
        self.kf.rotate_nav(d)
        a = self.a_prev
        self.a_prev = (cd * a[0] + sd * a[1], -sd * a[0] + cd * a[1], a[2])
        p = self.p_stance
        self.p_stance = (cd * p[0] + sd * p[1], -sd * p[0] + cd * p[1], p[2])

    def _swing_tilt_correction(self, t: float) -> None:
        """Undo what the swing's tilt error did to the position, from the velocity it left.

        Why: a tilt error ε (a few 0.01°: the levelling's noise and the accelerometer bias it
        absorbs) leaks ε × f into the strapdown acceleration. Over a swing from rest to rest,
        ∫f dt = g·T·ẑ, so the velocity found at the next stance is g·T·(ε × ẑ): it gives ε's
        horizontal components. The position error is ε × (Δp + g·T²/2·ẑ): the second term is
        the linear velocity drift that the zero-velocity Kalman update already removes (its
        position–velocity covariance), the first, ε × Δp, is not — ε_pitch × stride length, about
        1 mm of height per 0.05° — and it is invisible to any zero-velocity update because the
        velocity it causes is back to zero at landing. Removed here, once per stride, before the
        stance's first update."""
        kf = self.kf
        dur = t - self.t_ho
        sat, self.swing_sat = self.swing_sat, False
        if sat or not TILT_SWING_MIN_S < dur < self.cfg.max_foot_flat_s + TILT_SWING_EXTRA_S:
            return  # an over-range sample made a velocity error that is not a tilt
        gt = self.g * dur
        ex, ey = -kf.vy / gt, kf.vx / gt
        if ex * ex + ey * ey > self.tilt_max2:
            return  # more than a levelling error can be: the velocity came from something else
        ps = self.p_stance
        dx, dy, dz = kf.px - ps[0], kf.py - ps[1], kf.pz - ps[2]
        kf.px -= ey * dz
        kf.py += ex * dz
        kf.pz -= ex * dy - ey * dx

    def _reintegrate(self, current: LookBack) -> float:
        """The stance just ended, but the trailing windows noticed the motion a few samples late
        and those samples were zero-velocity updated, and their attitude was levelled against an
        accelerometer that already felt the push-off (a few 0.01° a sample: a tilt the swing then
        turns into ~1 mm of height per stride). Re-integrate them from the last still sample,
        attitude by the gyro alone, then position (buffered, at most a window or two: O(1) per
        stride). Returns the time moved."""
        lb = self.lookback
        k = 0
        for item in reversed(lb):
            if not item.moving:
                break
            k += 1
        moved = 0.0
        if 0 < k < len(lb):
            items = list(lb)
            base = items[-k - 1]
            px, py, pz = base.p
            vx = vy = vz = 0.0
            a0x, a0y, a0z = base.a_nav
            redo = self.cfg.stance_end_attitude
            q = base.q
            g = self.g
            for item in [*items[-k:], current]:
                (ix, iy, iz), dt = item.a_nav, item.dt
                if redo:
                    q = qturn(q, *item.rot_inc)
                    ix, iy, iz = qrot(q, item.acc)
                    iz -= g
                h = 0.5 * dt
                nvx, nvy, nvz = vx + (a0x + ix) * h, vy + (a0y + iy) * h, vz + (a0z + iz) * h
                px += (vx + nvx) * h
                py += (vy + nvy) * h
                pz += (vz + nvz) * h
                vx, vy, vz = nvx, nvy, nvz
                a0x, a0y, a0z = ix, iy, iz
                moved += dt
            kf = self.kf
            kf.px, kf.py, kf.pz = px, py, pz
            kf.vx, kf.vy, kf.vz = vx, vy, vz
            if redo:
                self.foot.set_attitude(q)  # type: ignore[union-attr]
                self.a_prev = (a0x, a0y, a0z)
            self.p_still = base.p
            moved -= current.dt
        else:
            self.p_still = None
        lb.clear()
        return moved

    def clearance(self, start: Vec3, end: Vec3, p_before: Vec3 | None, t_end: float) -> float:
        """Max height above the start->end line, on the de-drifted swing (amortised O(1)).

        The swing's positions are corrected by the stride's final ZUPT correction ``end −
        p_before``, distributed quadratically in time (a velocity error that grew linearly)."""
        buf = self.swing_buf
        if not buf:
            return 0.0
        t0 = buf[0][0]
        span = max(t_end - t0, 1e-9)
        if p_before is None:
            cx = cy = cz = 0.0
        else:
            cx, cy, cz = end[0] - p_before[0], end[1] - p_before[1], end[2] - p_before[2]
        ex, ey = end[0] - start[0], end[1] - start[1]
        l2 = ex * ex + ey * ey
        best = 0.0
        for ti, x, y, z in buf:
            f = (ti - t0) / span
            f *= f
            x += cx * f
            y += cy * f
            z += cz * f
            s = ((x - start[0]) * ex + (y - start[1]) * ey) / l2 if l2 > 1e-6 else 0.0
            s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
            h = z - (start[2] + s * (end[2] - start[2]))
            if h > best:
                best = h
        return best
