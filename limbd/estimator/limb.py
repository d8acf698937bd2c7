"""``LimbEstimator``: the causal per-sample estimator of one instrumented leg.

Per sample and O(1): for every worn segment a Madgwick step (``madgwick.py``) on the
bias-corrected gyro; for the foot, the ZUPT detector (``stance.py``), strapdown integration
(eqs. 14-15, trapezoidal) with a zero-velocity Kalman filter (``trajectory.py``), the gait phase
and the stride builder; then the kinematic chain (ankle, knee, hip) and the joint angles.

Frames. Each sensor is integrated in a *nav* frame (z up; x = magnetic north when the
magnetometers are used at alignment, else the sensor's own x heading at alignment). The world
frame of the messages is nav rotated about z so that world x is the subject's forward direction
at alignment: the direction of the first stride (``forward = "first_stride"``, the default; until
it is known, poses carry ``frame_provisional = True`` and use the foot sensor's x heading) or the
foot sensor's x axis (``forward = "sensor_x"``). The origin is the foot sensor at alignment.

Segments. Each segment's anatomical frame is defined to coincide with the world frame at the
alignment standstill (standing upright, facing forward): this removes the sensor misplacement
(paper eq. 2, R_trans) and makes the segment long axis the gravity direction while standing.
After ``joint_calib_s`` of walking the ankle and knee centres are located from the motion
(``joints.py``) and the shank/thigh long axes and the ankle offset are replaced by them; after
``joint_refine_s`` they are solved again on all the motion buffered by then. Until the first
solve the knee carries the standing lean (a few cm): an early first solve shortens that.
Without magnetometers the yaw between the sensors' nav frames is unknown at alignment; it is
found at the first stride from the direction in which the shank/thigh long axes swing (they move
from "knee ahead" to "ankle ahead" during every swing, i.e. against the walking direction).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np

from limbd.estimator.alignment import StillRun, initial_orientation
from limbd.estimator.config import EstimatorConfig
from limbd.estimator.hardiron import HardIronFit
from limbd.estimator.joints import JointBuffer, hinge_axis, solve_joint
from limbd.estimator.madgwick import madgwick_step
from limbd.estimator.phase import FOOT_FLAT, GaitPhaseDetector
from limbd.estimator.quat import IDENTITY, Quat, qconj, qmul, qz, yaw_of
from limbd.estimator.stance import StanceDetector
from limbd.estimator.trajectory import ZuptKalman
from limbd.estimator.types import SEGMENTS, ImuReading, LimbPose, Stride, Update
from limbd.estimator.validity import StrideValidity, ValidityConfig

_RAD2DEG = 180.0 / math.pi


# s of stance kept for the push-off re-integration (see _reintegrate)
LOOKBACK_S = 0.5


class LookBack(NamedTuple):
    """One stance sample kept for the push-off re-integration (``_reintegrate``)."""

    a_nav: tuple[float, float, float]  # gravity-free specific force, nav frame
    dt: float
    moving: bool  # the foot already rotated or accelerated here (the stance was ending)
    p: tuple[float, float, float]  # position after this sample's update
    q: Quat  # foot attitude after this sample
    rot_inc: tuple[float, float, float]  # rotation vector of the sample interval, sensor frame
    acc: tuple[float, float, float]  # bias-corrected specific force, sensor frame


class _Segment:
    """Orientation state of one sensor/segment."""

    __slots__ = (
        "ab",
        "b_base",
        "bias_t",
        "bias_w",
        "bx",
        "by",
        "bz",
        "eps",
        "m0",
        "mag_dip_sin",
        "mag_dip_tol",
        "mag_k",
        "mag_norm",
        "mag_rej",
        "mag_used",
        "mb",
        "name",
        "q",
        "q0",
        "q_post",
        "q_pre",
        "rate_prev",
        "rate_prev2",
        "rot_inc",
        "still_a",
        "still_n",
        "still_s",
        "u_func",
        "u_h0",
        "u_s",
        "w",
    )

    def __init__(self, name: str) -> None:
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
        self.mb = (0.0, 0.0, 0.0)  # magnetometer hard-iron offset (sensor frame), subtracted
        self.m0: tuple[float, ...] | None = None  # raw mean field at alignment (sensor frame)
        self.mag_k = 0
        self.mag_rej = 0
        self.q_pre: Quat = IDENTITY
        self.q_post: Quat = IDENTITY
        self.eps = 0.0  # yaw of this sensor's nav frame relative to the foot's nav frame
        self.u_s = (0.0, 0.0, 1.0)  # long axis in the sensor frame (gravity while standing)
        self.u_h0: tuple[float, float] | None = None  # long axis (nav, horizontal) at heel-off
        self.u_func: tuple[float, float, float] | None = None  # long axis from the joint centres
        self.still_n = 0
        self.still_s = [0.0, 0.0, 0.0]
        self.still_a = [0.0, 0.0, 0.0]
        self.w: Quat = IDENTITY  # segment -> world, this sample
        self.rate_prev: tuple[float, float, float] | None = None  # bias-corrected rate, last sample
        self.rate_prev2: tuple[float, float, float] | None = None  # ... and the one before (ω̇, _compensated)
        self.rot_inc = (0.0, 0.0, 0.0)  # rotation vector of the last sample interval (sensor frame)


def _col_x(q: Quat) -> tuple[float, float, float]:
    w, x, y, z = q
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y))


class LimbEstimator:
    """Causal estimator for any subset of thigh, shank and foot (see the module docstring).

    ``update()`` returns ``Update(pose, stride)``: ``pose`` is ``None`` while aligning (the
    subject must stand still for ``align_time_s`` first), ``stride`` is set on the sample where a
    stride is completed (the next stance has been confirmed, ``min_stance_s`` after its onset).
    """

    def __init__(
        self,
        config: EstimatorConfig,
        segments: Sequence[str],
        rate_hz: float,
        shank_length_m: float = 0.43,
        thigh_length_m: float = 0.52,
    ) -> None:
        segs = tuple(s for s in SEGMENTS if s in segments)
        unknown = sorted(set(segments) - set(SEGMENTS))
        if unknown:
            raise ValueError(f"segments: unknown segment {unknown[0]!r} (known: {', '.join(SEGMENTS)})")
        if not segs:
            raise ValueError("segments: at least one of thigh, shank, foot is needed")
        if not 1.0 <= rate_hz <= 2000.0:
            raise ValueError(f"rate_hz must be within 1..2000, not {rate_hz}")
        if not 0.0 < shank_length_m < 2.0 or not 0.0 < thigh_length_m < 2.0:
            raise ValueError("shank_length_m and thigh_length_m must be within 0..2 m")
        self.config = config
        self.segment_names = segs
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.l1 = float(shank_length_m)
        self.l2 = float(thigh_length_m)
        self._segs = {s: _Segment(s) for s in segs}
        self._seg_list = tuple(self._segs.values())
        self._foot = self._segs.get("foot")
        self._shank = self._segs.get("shank")
        self._thigh = self._segs.get("thigh")
        c = config
        self._stance = StanceDetector(
            self.rate_hz,
            c.lambda_acc,
            c.lambda_gyro,
            c.window_m,
            c.window_n,
            c.sigma_omega,
            c.hysteresis,
            c.min_stance_s,
            c.min_swing_s,
        )
        self._kf = ZuptKalman(c.sigma_acc, c.sigma_zupt)
        self._runs = {s: StillRun(c.align_gyro_max, c.align_acc_dev) for s in segs}
        self._align_n = max(2, round(c.align_time_s * self.rate_hz))
        self._state = "aligning"
        self._realign = False
        self._seq = 0
        self._t_prev: float | None = None
        self.g = 9.81
        # world = Rz(-psi) nav (foot nav)
        self._psi = 0.0
        self._cw = 1.0
        self._sw = 0.0
        self._provisional = True
        self._mag_nav = False
        # foot strapdown state (nav frame)
        self._a_prev = (0.0, 0.0, 0.0)
        self._lat = (0.0, 1.0, 0.0)  # foot lateral axis in the foot sensor frame
        self._off = tuple(float(v) for v in c.ankle_offset_m)
        # gait phases and strides
        self._gait = GaitPhaseDetector(c.phase_gyro_threshold)
        self._t_onset = 0.0  # onset of the current/last stance
        self._t_ho = 0.0
        self._has_stance = False
        self._p_stance: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._stride_index = 0
        self._swing_buf: list[tuple[float, float, float, float]] = []
        self._swing_cap = max(8, round(10.0 * self.rate_hz))
        self._first_stride_done = False
        self._fwd = (1.0, 0.0)
        self._fwd_n = 0
        self._fwd_live = False  # provisional forward follows the first swing (see _track)
        self._moved = False
        self._p_still: tuple[float, float, float] | None = None
        # the stance's samples kept for the push-off re-integration: long enough to reach back to
        # the last still sample before a heel-off roll (50-150 ms of the foot rolling about the toes
        # while the trailing windows still say stance; the roll's ZUPTs are then undone)
        n_lb = max(2 * max(self._stance._acc.n, self._stance._gyr.n) + 4, round(LOOKBACK_S * self.rate_hz))
        self._lookback: deque[LookBack] = deque(maxlen=n_lb)
        self._move_w2 = c.move_gyro * c.move_gyro
        self._bias_n = max(2, round(c.bias_still_s * self.rate_hz))
        self._bias_w2 = c.bias_gyro_max * c.bias_gyro_max
        self._bias_fade = 1.0 / c.bias_memory_s if c.bias_memory_s > 0 else 1e12
        # shank/thigh gain outside foot-flat: with a foot worn, the chain-compensated stance
        # correction (beta_chain) is the unbiased one, and any gain against an accelerometer that
        # feels the leg's own acceleration biases the tilt (beta_chain_swing, 0 by default)
        if self._foot is not None:
            self._beta_marg = self._beta_imu = c.beta_chain_swing
        else:
            self._beta_marg, self._beta_imu = c.beta_marg, c.beta_imu
        self._acc_reject, self._mag_tol = c.acc_reject, c.mag_norm_tol
        self._mag_every = c.mag_every
        self._mag_head_tan = math.tan(math.radians(c.mag_heading_tol_deg))
        self._mag_recover_n = max(1, round(c.mag_recover_s * self.rate_hz / c.mag_every))
        self.calibration: dict[str, float] = {}
        self._ankle_sensor: tuple[float, float, float] | None = None
        self._o_as: tuple[float, float, float] | None = None  # ankle in the shank sensor frame
        self._ak_s: tuple[float, float, float] | None = None  # ankle -> knee, shank sensor frame
        self._o_kt: tuple[float, float, float] | None = None  # knee in the thigh sensor frame
        # joint-centre solves: a first one early (the knee is off by the standing lean until
        # then), a refined one on all the motion buffered so far (see _calibrate_joints)
        self._jneed_first = max(50, round(c.joint_calib_s * self.rate_hz))
        self._jneed_last = max(self._jneed_first, round(c.joint_refine_s * self.rate_hz))
        self._jbuf: JointBuffer | None = (
            JointBuffer(segs, self._jneed_first) if c.joint_calib_s > 0 and "foot" in segs and "shank" in segs else None
        )
        self._swing_sat = False  # an over-range sample since the last stance onset
        self._validity = StrideValidity(ValidityConfig.of(c), self.dt)  # the stride in progress
        self._t_aligned: float | None = None
        self._tilt_max2 = math.radians(c.max_tilt_correction_deg) ** 2
        self._q_rel = c.sigma_acc_rel * c.sigma_acc_rel
        self._zupt_w2 = c.zupt_gyro_max * c.zupt_gyro_max
        self._zupt_var = c.zupt_var_max if c.zupt_var_max > 0 else math.inf
        self._lever2 = c.zupt_lever_m * c.zupt_lever_m
        self._inv_g = 1.0 / self.g
        # foot magnetometer hard-iron fit (see _hard_iron_point): normal equations, stance sums
        self._hi: HardIronFit | None = None
        self._hi_sum = [0.0, 0.0, 0.0, 0.0]
        self._hi_q: Quat = IDENTITY
        self._hi_done = False  # the foot's hard-iron offset has been fitted
        self._hi_ok = False  # this sample's foot field passed the gates (if not used for heading)
        self._prefit_turn = math.radians(c.mag_prefit_turn_deg)  # 0: the field is used at any heading
        self._hi_min = max(3, round(0.1 * self.rate_hz / c.mag_every))

    # ------------------------------------------------------------------ public API
    @property
    def state(self) -> str:
        """``"aligning"`` until the initial standstill has been seen, then ``"tracking"``."""
        return self._state

    @property
    def segments(self) -> tuple[str, ...]:
        return self.segment_names

    @property
    def aligned(self) -> bool:
        """True once the initial standstill has been seen (poses and strides flow from then on)."""
        return self._t_aligned is not None

    @property
    def t_aligned(self) -> float | None:
        """Sample time of the first alignment, ``None`` while the estimator has never aligned."""
        return self._t_aligned

    @property
    def joints_calibrated(self) -> bool:
        """Joint centres located from the motion (``joint_calib_s``); until then the knee, hip and
        joint angles assume the start-up posture. A foot alone has no joint to calibrate: True."""
        return self._o_as is not None or (self._shank is None and self._thigh is None)

    def realign(self) -> None:
        """Re-level all sensors, re-estimate gyro biases and segment axes at the next standstill.

        Tracking continues meanwhile; position and heading stay continuous. The subject should
        stand upright facing forward (the segments' anatomical frames are re-defined then, with
        x = the foot's current heading).
        """
        self._realign = True
        for r in self._runs.values():
            r.reset()

    def update(
        self,
        t: float,
        readings: Mapping[str, ImuReading],
        missing: int = 0,
        stamp_ns: int | None = None,
        *,
        build_pose: bool = True,
    ) -> Update:
        """Process one sample of every worn sensor (sensor frame, SI units).

        ``missing`` = samples lost just before this one (counter gap): the gap is bridged by
        integrating over ``(missing + 1) / rate_hz`` and inflating the trajectory covariance; the
        pose reports it. A segment absent from ``readings`` keeps its previous orientation.
        ``build_pose=False`` (offline runs that keep only the last pose) skips assembling the
        pose, about a quarter of an update; ``last_pose()`` builds it for the latest sample.
        """
        self._build_pose = build_pose
        dt = self.dt * (1 + missing) if missing > 0 else self.dt
        if self._t_prev is not None:
            d = t - self._t_prev
            if 0.0 < d < 10.0 * dt and missing == 0 and abs(d - dt) > 0.5 * dt:
                dt = d  # trust the given timestamps when they disagree with the nominal rate
        self._t_prev = t
        if self._state == "aligning":
            return Update(self._align_step(t, readings), None)
        if self._realign:
            self._realign_step(t, readings)
        return self._track(t, readings, dt, missing, stamp_ns)

    # ------------------------------------------------------------------ alignment
    def _align_step(self, t: float, readings: Mapping[str, ImuReading]) -> None:
        ready = True
        for name in self.segment_names:
            r = readings.get(name)
            run = self._runs[name]
            if r is None:
                ready = False
                continue
            run.push(r.acc, r.gyr, r.mag)
            if run.n < self._align_n:
                ready = False
        foot = readings.get("foot")
        if foot is not None:
            ax, ay, az = foot.acc
            gx, gy, gz = foot.gyr
            self._stance.update(t, math.sqrt(ax * ax + ay * ay + az * az), gx * gx + gy * gy + gz * gz)
        if ready:
            self._do_align(t)
        return None

    def _do_align(self, t: float) -> None:
        c = self.config
        means = {s: self._runs[s].means() for s in self.segment_names}
        ref = "foot" if self._foot else self.segment_names[0]
        acc0 = means[ref][0]
        self.g = c.gravity if c.gravity > 0 else math.sqrt(sum(v * v for v in acc0))
        self._inv_g = 1.0 / self.g
        self._stance.g = self.g
        all_mag = True
        for name, seg in self._segs.items():
            acc, gyr, mag = means[name]
            q, used = initial_orientation(acc, mag, c.use_magnetometer)
            all_mag = all_mag and used
            seg.q = seg.q0 = q
            seg.bx, seg.by, seg.bz = gyr
            seg.bias_w, seg.bias_t = float(self._runs[name].n), t
            an = math.sqrt(sum(v * v for v in acc))
            seg.u_s = (acc[0] / an, acc[1] / an, acc[2] / an)
            seg.ab = self._acc_bias(acc)
            seg.mag_norm = 0.0
            seg.mb = (0.0, 0.0, 0.0)
            seg.m0 = mag
            if mag is not None and c.use_magnetometer:
                mn = math.sqrt(sum(v * v for v in mag))
                if mn > 0.0:
                    seg.mag_norm = mn
                    rz = _col_z_row(q)
                    sin_dip = (rz[0] * mag[0] + rz[1] * mag[1] + rz[2] * mag[2]) / mn
                    seg.mag_dip_sin = sin_dip
                    dip = math.asin(max(-1.0, min(1.0, sin_dip)))
                    seg.mag_dip_tol = max(1e-3, math.cos(dip) * math.radians(c.mag_dip_tol_deg))
            seg.eps = 0.0
        self._mag_nav = all_mag
        foot = self._foot
        fit = all_mag and c.mag_calib and foot is not None and foot.mag_norm > 0.0
        self._hi = HardIronFit(c.mag_calib_spread) if fit else None
        self._hi_sum = [0.0, 0.0, 0.0, 0.0]
        if not all_mag:
            # nav frames differ per sensor: nobody may use the magnetometer in the update
            # (the yaw offsets are estimated from the first stride instead)
            for seg in self._segs.values():
                q, _ = initial_orientation(means[seg.name][0], None, False)
                seg.q = seg.q0 = q
        self._set_heading(self._initial_heading())
        self._kf.reset()
        self._a_prev = (0.0, 0.0, 0.0)
        self._has_stance = self._stance.stance
        self._t_onset = t
        self._p_stance = (0.0, 0.0, 0.0)
        self._gait.phase = FOOT_FLAT
        self._state = "tracking"
        if self._t_aligned is None:
            self._t_aligned = t
        self._provisional = self._foot is not None and c.forward == "first_stride"
        self._fwd_live = self._provisional and not self._first_stride_done

    def _acc_bias(self, acc: tuple[float, ...]) -> tuple[float, float, float]:
        """Accelerometer bias along gravity from a still mean reading: ‖a‖ − g along a/‖a‖.

        Why: with g taken from the same reading (``gravity = 0``) this bias vanishes from the
        vertical channel at rest, but not when the foot pitches in swing: there it turns into the
        horizontal (b·sin θ forward at push-off, backward at heel strike, zero net velocity so the
        ZUPT cannot see it) and shortens or lengthens every stride by ~2 mm per 0.03 m/s² (the
        −0.1…−0.3 % distance bias of the synthetic walks). Only a known g separates it; the
        horizontal bias components stay unobservable (absorbed in the levelling).
        """
        g = self.config.gravity
        an = math.sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2])
        if g <= 0.0 or an <= 0.0:
            return (0.0, 0.0, 0.0)
        k = (an - g) / an
        return (k * acc[0], k * acc[1], k * acc[2])

    def _initial_heading(self) -> float:
        seg = self._foot or self._segs[self.segment_names[0]]
        cx = _col_x(seg.q)
        if math.hypot(cx[0], cx[1]) < 0.3:
            return 0.0
        return yaw_of(seg.q)

    def _set_heading(self, psi: float) -> None:
        """World = Rz(-psi) nav; re-derive every segment's mounting rotation (anatomical = world at t0)."""
        self._psi = psi
        self._cw = math.cos(psi)
        self._sw = math.sin(psi)
        qw = qz(-psi)
        for seg in self._segs.values():
            seg.q_pre = qmul(qw, qz(seg.eps))
            if seg.u_func is not None:
                self._set_long_axis(seg, seg.u_func)  # a calibrated long axis outlives the new heading
            else:
                seg.q_post = qconj(qmul(seg.q_pre, seg.q0))
        if self._foot is not None:
            qp = self._foot.q_post  # anatomical -> sensor
            # foot lateral axis (anatomical y) in the sensor frame
            self._lat = _rot(qp, (0.0, 1.0, 0.0))
            if self._ankle_sensor is not None:
                self._off = _rot(qconj(qp), self._ankle_sensor)  # so does the calibrated ankle

    def _realign_step(self, t: float, readings: Mapping[str, ImuReading]) -> None:
        ready = True
        for name in self.segment_names:
            r = readings.get(name)
            if r is None:
                ready = False
                continue
            run = self._runs[name]
            run.push(r.acc, r.gyr, r.mag)
            if run.n < self._align_n:
                ready = False
        if not ready:
            return
        self._realign = False
        # anatomical frames re-defined: upright, facing the foot's current heading (world)
        ref = self._foot or self._segs[self.segment_names[0]]
        alpha = yaw_of(qmul(ref.q_pre, qmul(ref.q, ref.q_post)))
        for name, seg in self._segs.items():
            acc, gyr, _mag = self._runs[name].means()
            yaw = yaw_of(seg.q)
            q, _ = initial_orientation(acc, None, False)
            q = qmul(qz(yaw - yaw_of(q)), q)
            seg.q = q
            seg.bx, seg.by, seg.bz = gyr
            seg.bias_w, seg.bias_t = float(self._runs[name].n), t
            seg.ab = self._acc_bias(acc)
            if seg.u_func is not None:
                continue  # functionally calibrated axes survive a re-levelling
            an = math.sqrt(sum(v * v for v in acc))
            seg.u_s = (acc[0] / an, acc[1] / an, acc[2] / an)
            # q_post such that q_pre ⊗ q ⊗ q_post = Rz(alpha)
            seg.q_post = qmul(qconj(qmul(seg.q_pre, q)), qz(alpha))
        if self._foot is not None:
            self._lat = _rot(self._foot.q_post, (0.0, 1.0, 0.0))
            if self._ankle_sensor is not None:
                self._off = _rot(qconj(self._foot.q_post), self._ankle_sensor)
        for r in self._runs.values():
            r.reset()

    # ------------------------------------------------------------------ tracking
    def _orient(self, seg: _Segment, r: ImuReading, dt: float, beta_gate: float) -> tuple[float, float, float]:
        """One orientation step of one segment (bias removal, gain schedule, mag gating).

        ``beta_gate`` < 0: shank/thigh schedule (β_marg/β_imu, 0 when |‖a‖/g − 1| > acc_reject);
        ≥ 0: that gain (the foot's stance gate). Returns the bias-corrected rate.
        """
        rg = r.gyr
        gx = rg[0] - seg.bx
        gy = rg[1] - seg.by
        gz = rg[2] - seg.bz
        ra = r.acc
        ab = seg.ab
        ax, ay, az = ra[0] - ab[0], ra[1] - ab[1], ra[2] - ab[2]
        dev = math.sqrt(ax * ax + ay * ay + az * az) * self._inv_g - 1.0
        if dev < 0.0:
            dev = -dev
        w2 = gx * gx + gy * gy + gz * gz
        # gyro bias re-estimation while perfectly still
        if w2 < self._bias_w2 and dev < 0.02:
            st = seg.still_s
            st[0] += rg[0]
            st[1] += rg[1]
            st[2] += rg[2]
            sa = seg.still_a
            sa[0] += ra[0]
            sa[1] += ra[1]
            sa[2] += ra[2]
            seg.still_n += 1
            n = seg.still_n
            if n == 1:
                # a still run begins: what we know so far, its weight faded by its age
                age = self._t_prev - seg.bias_t if self._t_prev is not None else 0.0
                w0 = seg.bias_w * math.exp(-max(0.0, age) * self._bias_fade)
                seg.b_base = (seg.bx, seg.by, seg.bz, *seg.ab, w0)
            if n >= self._bias_n and n % self._bias_n == 0:
                # this run's mean, merged with the earlier estimate by weight: a short still run
                # (noise breaks a standstill often) must not overwrite a long one's estimate
                b = seg.b_base
                w0 = b[6]
                k0, k1 = w0 / (w0 + n), n / (w0 + n)  # weights of the earlier estimate and this run's
                seg.bx = k0 * b[0] + k1 * st[0] / n
                seg.by = k0 * b[1] + k1 * st[1] / n
                seg.bz = k0 * b[2] + k1 * st[2] / n
                ab_run = self._acc_bias((sa[0] / n, sa[1] / n, sa[2] / n))
                seg.ab = (k0 * b[3] + k1 * ab_run[0], k0 * b[4] + k1 * ab_run[1], k0 * b[5] + k1 * ab_run[2])
                seg.bias_w = w0 + n
                seg.bias_t = self._t_prev or 0.0
        elif seg.still_n:
            seg.still_n = 0
            st = seg.still_s
            st[0] = st[1] = st[2] = 0.0
            sa = seg.still_a
            sa[0] = sa[1] = sa[2] = 0.0
        if beta_gate < 0.0:
            marg_b, imu_b = (self._beta_marg, self._beta_imu) if dev < self._acc_reject else (0.0, 0.0)
        else:
            marg_b = imu_b = beta_gate
        m = r.mag
        used = False
        seg.mag_k += 1
        if m is not None and marg_b > 0.0 and seg.mag_norm > 0.0 and self._mag_nav and seg.mag_k >= self._mag_every:
            seg.mag_k = 0
            mb = seg.mb
            mx, my, mz = m[0] - mb[0], m[1] - mb[1], m[2] - mb[2]
            mn = math.sqrt(mx * mx + my * my + mz * mz)
            if mn > 0.0 and abs(mn / seg.mag_norm - 1.0) < self._mag_tol:
                w, x, y, z = seg.q
                sd = (2.0 * (x * z - w * y) * mx + 2.0 * (y * z + w * x) * my + (1.0 - 2.0 * (x * x + y * y)) * mz) / mn
                if abs(sd - seg.mag_dip_sin) < seg.mag_dip_tol:
                    # heading innovation: the field in the nav frame must point (nearly) to +x;
                    # a disturbance that keeps norm and dip still turns the horizontal field
                    hx = (1.0 - 2.0 * (y * y + z * z)) * mx + 2.0 * (x * y - w * z) * my + 2.0 * (x * z + w * y) * mz
                    hy = 2.0 * (x * y + w * z) * mx + (1.0 - 2.0 * (x * x + z * z)) * my + 2.0 * (y * z - w * x) * mz
                    used = hx > 0.0 and abs(hy) < self._mag_head_tan * hx
                    if used:
                        seg.mag_rej = 0
                    else:
                        # norm and dip fine but heading off for long: our heading drifted, not
                        # the field (rejection timeout, like Fusion's): trust the field again
                        seg.mag_rej += 1
                        used = seg.mag_rej > self._mag_recover_n
            if used and self._prefit_turn > 0.0 and seg is self._foot and self._hi is not None and not self._hi_done:
                # before the hard-iron fit the field's heading is off by up to 2·|offset|/H·
                # sin(Δψ/2) after a turn Δψ from the alignment heading (zero there by definition):
                # beyond mag_prefit_turn_deg the gyro alone is the better heading
                self._hi_ok = True  # still a point for the fit
                used = abs(math.remainder(yaw_of(seg.q) - yaw_of(seg.q0), 2.0 * math.pi)) < self._prefit_turn
        # Rotation over the sample interval: the mean of the previous and the current rate
        # (trapezoidal, like eq. 15) plus the coning term, scaled so that the filter's
        # first-order step q + ½ q⊗ω dt (then normalised) rotates by exactly that angle (eq. 6 is
        # the exact exponential). The right-endpoint rate leads the attitude by ω·dt/2 (~3° at a
        # 10 rad/s swing at 100 Hz) and tilts the swing acceleration into the vertical.
        rp = seg.rate_prev
        seg.rate_prev2 = rp
        seg.rate_prev = (gx, gy, gz)
        if rp is not None:
            px, py, pz = rp
            h = 0.5 * dt
            k = dt * dt / 12.0
            ix = (px + gx) * h + k * (py * gz - pz * gy)
            iy = (py + gy) * h + k * (pz * gx - px * gz)
            iz = (pz + gz) * h + k * (px * gy - py * gx)
        else:
            ix, iy, iz = gx * dt, gy * dt, gz * dt
        seg.rot_inc = (ix, iy, iz)  # kept for the push-off re-integration (_reintegrate)
        a2 = ix * ix + iy * iy + iz * iz
        if a2 < 0.16:  # tan(a/2)/(a/2) by its series (error < 1e-7 below 0.4 rad per sample)
            f = (1.0 + a2 * (1.0 / 12.0 + a2 * (1.0 / 120.0 + a2 * (17.0 / 20160.0)))) / dt
        else:
            ang = math.sqrt(a2)
            f = (math.tan(0.5 * ang) / (0.5 * ang) if ang < 3.0 else 1.0) / dt
        ix *= f
        iy *= f
        iz *= f
        # one Madgwick step: with the field when it passed the gates, gravity only, or (gain 0:
        # swing) the gyro integration alone
        if used:
            seg.q = madgwick_step(seg.q, ix, iy, iz, ax, ay, az, marg_b, dt, (mx, my, mz))
        else:
            seg.q = madgwick_step(seg.q, ix, iy, iz, ax, ay, az, imu_b, dt)
        seg.mag_used = used
        return gx, gy, gz

    def _track(
        self, t: float, readings: Mapping[str, ImuReading], dt: float, missing: int, stamp_ns: int | None
    ) -> Update:
        """One tracked sample: the foot (stance, strapdown, phases, strides), then the leg
        segments, then the joint-calibration buffer, then the pose."""
        stride: Stride | None = None
        foot = self._foot
        fr = readings.get("foot") if foot is not None else None
        rates: dict[str, tuple[float, float, float]] | None = None
        if foot is not None and fr is not None:
            stride = self._track_foot(t, fr, dt, missing)
            if self._jbuf is not None:
                rates = {"foot": foot.rate_prev}  # type: ignore[dict-item]
        self._track_leg(readings, dt, missing, rates)
        self._feed_joints(readings, missing, rates)
        if self._build_pose:
            return Update(self._pose(t, missing, stamp_ns), stride)
        self._deferred = (t, missing, stamp_ns, self._seq)
        self._seq += 1
        return Update(None, stride)

    def _track_foot(self, t: float, fr: ImuReading, dt: float, missing: int) -> Stride | None:
        """The foot's sample: stance detection, orientation, strapdown + ZUPT, gait phase, strides."""
        c = self.config
        foot = self._foot
        assert foot is not None
        stride: Stride | None = None
        gx = fr.gyr[0] - foot.bx
        gy = fr.gyr[1] - foot.by
        gz = fr.gyr[2] - foot.bz
        ab = foot.ab
        fa = fr.acc
        ax, ay, az = fa[0] - ab[0], fa[1] - ab[1], fa[2] - ab[2]
        event = self._stance.update(t, math.sqrt(ax * ax + ay * ay + az * az), gx * gx + gy * gy + gz * gz)
        stance = self._stance.stance
        still = stance and self._stance.var_acc < self._zupt_var
        self._hi_ok = False
        self._orient(foot, fr, dt, c.beta_stance if still else 0.0)
        if (foot.mag_used or self._hi_ok) and still and self._hi is not None:
            # the foot is flat and the field passed the gates: sum it for this stance's point
            fm = fr.mag
            hs = self._hi_sum
            hs[0] += fm[0]  # type: ignore[index]
            hs[1] += fm[1]  # type: ignore[index]
            hs[2] += fm[2]  # type: ignore[index]
            hs[3] += 1.0
            self._hi_q = foot.q
        # strapdown: nav-frame specific force minus gravity (eq. 14), trapezoidal (eq. 15)
        w, x, y, z = foot.q
        anx = (1.0 - 2.0 * (y * y + z * z)) * ax + 2.0 * (x * y - w * z) * ay + 2.0 * (x * z + w * y) * az
        any_ = 2.0 * (x * y + w * z) * ax + (1.0 - 2.0 * (x * x + z * z)) * ay + 2.0 * (y * z - w * x) * az
        anz = 2.0 * (x * z - w * y) * ax + 2.0 * (y * z + w * x) * ay + (1.0 - 2.0 * (x * x + y * y)) * az - self.g
        kf = self._kf
        if dt > c.max_gap_s:
            kf.bridge(dt)
            self._a_prev = (0.0, 0.0, 0.0)
        else:
            kf.propagate(self._a_prev, (anx, any_, anz), dt, inflate=missing > 0)
            self._a_prev = (anx, any_, anz)
            if self._q_rel > 0.0:
                # scale-factor, misalignment and timing errors grow with the dynamics
                kf.p22 += self._q_rel * (anx * anx + any_ * any_ + anz * anz) * dt * dt
            if self._validity.acc_clipped(fa):
                # over-range: the true specific force is unknown -> the velocity error is a
                # step here; tell the filter so the next ZUPT moves the position accordingly
                kf.p22 += (c.acc_range * dt) ** 2
                self._swing_sat = True
        self._validity.gyro(fr.gyr)
        if missing and (not stance or dt > c.max_gap_s):
            self._validity.lost(dt - self.dt)
        if stance:
            if event == 1:
                self._validity.v_land = math.sqrt(kf.vx * kf.vx + kf.vy * kf.vy + kf.vz * kf.vz)
            if event == 1 and self._has_stance and c.swing_tilt_correction:
                self._swing_tilt_correction(t)
            p_before = (kf.px, kf.py, kf.pz)
            w2 = gx * gx + gy * gy + gz * gz
            if w2 < self._zupt_w2 and self._stance.var_acc < self._zupt_var:
                # a foot still rolling about heel or toe moves its sensor at ≈ ‖ω‖·lever
                kf.zupt(self._lever2 * w2)
            an = math.sqrt(ax * ax + ay * ay + az * az)
            moving = w2 > self._move_w2 or abs(an - self.g) > c.move_acc
            self._lookback.append(
                LookBack((anx, any_, anz), dt, moving, (kf.px, kf.py, kf.pz), foot.q, foot.rot_inc, (ax, ay, az))
            )
        else:
            p_before = None
            if len(self._swing_buf) < self._swing_cap:
                self._swing_buf.append((t, kf.px, kf.py, kf.pz))
            if self._fwd_live and self._has_stance:
                # first swing: the foot sensor's x axis may point 20° off the walking
                # direction (misplacement); the swing's own displacement is a better
                # provisional forward as soon as the foot has moved 10 cm
                ps = self._p_stance
                dx, dy = kf.px - ps[0], kf.py - ps[1]
                if dx * dx + dy * dy > 0.01:
                    self._set_heading(math.atan2(dy, dx))
        # gait phase from the peaks of the foot's sagittal rate (anatomical y), see phase.py
        if event == 1 or event == 3:
            if event == 1:
                stride = self._stance_onset(t, p_before)
            self._gait.stance_began()
        elif event == 2:
            self._gait.stance_ended()
            cur = LookBack((anx, any_, anz), dt, True, (0.0, 0.0, 0.0), foot.q, foot.rot_inc, (ax, ay, az))
            self._t_ho = t - self._reintegrate(cur)
            self._p_stance = self._p_still or (kf.px, kf.py, kf.pz)
            if self._hi is not None and self._hi_sum[3] >= self._hi_min:
                self._hard_iron_point()
            self._hi_sum = [0.0, 0.0, 0.0, 0.0]
            self._moved = True
            self._swing_buf.clear()
            self._record_heel_off()
        elif not stance:
            lx, ly, lz = self._lat
            self._gait.update(t, lx * gx + ly * gy + lz * gz)
        return stride

    def _track_leg(
        self,
        readings: Mapping[str, ImuReading],
        dt: float,
        missing: int,
        rates: dict[str, tuple[float, float, float]] | None,
    ) -> None:
        """Shank and thigh orientation (chain-compensated gravity while the foot is flat)."""
        c = self.config
        foot = self._foot
        flat = foot is not None and self._stance.stance and self._o_as is not None and not missing
        knee_acc = None
        for seg in (self._shank, self._thigh):
            if seg is not None:
                r = readings.get(seg.name)
                if r is not None:
                    if flat:
                        # foot flat: the ankle is fixed, so the shank's (and through the knee the
                        # thigh's) sensor acceleration is known from its rotation: remove it and
                        # correct the tilt against true gravity with the stance gain
                        r, knee_acc = self._compensated(seg, r, dt, knee_acc)
                        w = self._orient(seg, r, dt, c.beta_chain)
                    else:
                        w = self._orient(seg, r, dt, -1.0)
                        if missing:
                            seg.rate_prev2 = None  # ω̇ must not span the gap
                    if rates is not None:
                        rates[seg.name] = w

    def _feed_joints(
        self,
        readings: Mapping[str, ImuReading],
        missing: int,
        rates: dict[str, tuple[float, float, float]] | None,
    ) -> None:
        """Buffer the walking motion for the joint-centre solve (``joints.py``)."""
        jb = self._jbuf
        if jb is not None and (self._first_stride_done or (self._mag_nav and self._moved)):
            if missing or rates is None or len(rates) != len(self._segs):
                jb.__init__(tuple(self._segs), jb.need)  # needs contiguous samples
            else:
                rows = {}
                for name, seg in self._segs.items():
                    q = qmul(seg.q_pre, seg.q)
                    ra, ab = readings[name].acc, seg.ab
                    rows[name] = (*q, *rates[name], ra[0] - ab[0], ra[1] - ab[1], ra[2] - ab[2])
                if jb.push(rows):
                    self._calibrate_joints()

    _build_pose = True
    _deferred: tuple[float, int, int | None, int] | None = None

    def last_pose(self) -> LimbPose | None:
        """The pose of the latest ``update(build_pose=False)``, exactly as it would have been built.

        Valid until the next update (the pose is assembled from the current state).
        """
        if self._deferred is None:
            return None
        t, missing, stamp_ns, seq = self._deferred
        after = self._seq
        self._seq = seq
        try:
            return self._pose(t, missing, stamp_ns)
        finally:
            self._seq = after

    def _compensated(
        self, seg: _Segment, r: ImuReading, dt: float, knee_acc: tuple[float, float, float] | None
    ) -> tuple[ImuReading, tuple[float, float, float] | None]:
        """Gravity seen by a shank/thigh sensor while the foot is flat (rigid rotation about the
        fixed ankle; the thigh about the knee, whose acceleration the shank gives)."""
        rp = seg.rate_prev
        if rp is None:
            return r, knee_acc
        gx, gy, gz = r.gyr[0] - seg.bx, r.gyr[1] - seg.by, r.gyr[2] - seg.bz
        # ω̇ at this sample by the second-order backward difference: the first-order one is ω̇
        # half a sample late, and over a stance that lag biased the compensated gravity (the
        # shank's tilt, 1.1 cm at the knee on a noise-free straight walk; 0.5 cm with this one)
        r2 = seg.rate_prev2
        if r2 is not None:
            k = 1.0 / dt
            dx = (1.5 * gx - 2.0 * rp[0] + 0.5 * r2[0]) * k
            dy = (1.5 * gy - 2.0 * rp[1] + 0.5 * r2[1]) * k
            dz = (1.5 * gz - 2.0 * rp[2] + 0.5 * r2[2]) * k
        else:
            dx, dy, dz = (gx - rp[0]) / dt, (gy - rp[1]) / dt, (gz - rp[2]) / dt

        ax, ay, az = r.acc
        if seg is self._shank:
            ga = _gamma(gx, gy, gz, dx, dy, dz, self._o_as)  # type: ignore[arg-type]
            acc = (ax + ga[0], ay + ga[1], az + ga[2])  # sensor acc = Γ(−o_as): remove it
            if self._ak_s is not None:
                gk = _gamma(gx, gy, gz, dx, dy, dz, self._ak_s)  # knee acceleration, shank frame
                knee_acc = _rot(seg.q, gk)  # to the shank's nav frame
        else:
            if knee_acc is None or self._o_kt is None:
                return r, knee_acc
            d_eps = self._shank.eps - seg.eps  # type: ignore[union-attr]
            if d_eps:  # shank nav -> thigh nav (they differ by a yaw without magnetometers)
                c, s_ = math.cos(d_eps), math.sin(d_eps)
                knee_acc = (c * knee_acc[0] - s_ * knee_acc[1], s_ * knee_acc[0] + c * knee_acc[1], knee_acc[2])
            w, x, y, z = seg.q
            kt = _rot((w, -x, -y, -z), knee_acc)  # -> thigh sensor frame
            gk = _gamma(gx, gy, gz, dx, dy, dz, self._o_kt)
            acc = (ax - kt[0] + gk[0], ay - kt[1] + gk[1], az - kt[2] + gk[2])
        return ImuReading(acc, r.gyr, r.mag), knee_acc

    def _calibrate_joints(self) -> None:
        """Solve the ankle/knee joint centres from the buffered motion (see ``joints.py``)."""
        jb = self._jbuf
        if jb is None:
            return
        if jb.need < self._jneed_last:
            jb.need = self._jneed_last  # keep buffering for the refined solve
        else:
            self._jbuf = None
        foot, shank, thigh = self._foot, self._shank, self._thigh
        info: dict[str, float] = {}
        try:
            qf, wf, af = jb.arrays("foot")
            qs, ws, as_ = jb.arrays("shank")
            o_af, o_as, res_a = solve_joint(qf, wf, af, qs, ws, as_, self.dt)
            info["ankle_residual"] = res_a
            # along the ankle's flexion axis the centre is unobservable: keep the configured
            # (lateral) component there, in both frames (the shank one shifted consistently)
            ja = hinge_axis(qf, wf, qs, ws)
            prior = np.asarray(_rot(foot.q_post, tuple(float(v) for v in self.config.ankle_offset_m)))
            shift = float((prior - o_af) @ ja)
            o_af = o_af + shift * ja
            jf = (float(ja[0]), float(ja[1]), float(ja[2]))
            jas = np.asarray(_rot(qconj(_qmean(qs)), _rot(_qmean(qf), jf)))  # same axis, shank frame
            o_as = o_as + shift * jas
            u = o_as  # placeholder for typing
            if thigh is not None:
                qt, wt, at = jb.arrays("thigh")
                o_ks, o_kt, res_k = solve_joint(qs, ws, as_, qt, wt, at, self.dt)
                info["knee_residual"] = res_k
                axis = o_ks - o_as
                length = float(np.linalg.norm(axis))
                info["shank_length_m"] = length
                # the long axis is perpendicular to the knee flexion axis: removes the part of the
                # axis that the hinge ambiguity (position along the hinge) leaves undetermined
                j = hinge_axis(qs, ws, qt, wt)
                axis = axis - float(axis @ j) * j
                length = float(np.linalg.norm(axis))
                u = axis / length if 0.2 < length < 0.7 else None
            else:
                u = None
        except (np.linalg.LinAlgError, ValueError):
            return
        if not (np.all(np.isfinite(o_af)) and float(np.linalg.norm(o_af)) < 0.3):
            return
        # ankle offset: foot sensor frame -> the foot's anatomical frame (what _pose rotates)
        assert foot is not None and shank is not None
        self._off = _rot(qconj(foot.q_post), (float(o_af[0]), float(o_af[1]), float(o_af[2])))
        self._ankle_sensor = (float(o_af[0]), float(o_af[1]), float(o_af[2]))
        self._o_as = (float(o_as[0]), float(o_as[1]), float(o_as[2]))
        if thigh is not None:
            ak = o_ks - o_as
            self._ak_s = (float(ak[0]), float(ak[1]), float(ak[2]))
            self._o_kt = (float(o_kt[0]), float(o_kt[1]), float(o_kt[2]))
        if u is not None:
            self._set_long_axis(shank, (float(u[0]), float(u[1]), float(u[2])))
            if thigh is not None:
                # thigh: hip above the ankle while standing at alignment (no pelvis sensor)
                a0 = _rot(qmul(foot.q_pre, foot.q0), self._ankle_sensor)
                us0 = _rot(qmul(shank.q_pre, shank.q0), shank.u_func)  # type: ignore[arg-type]
                k0 = (a0[0] + self.l1 * us0[0], a0[1] + self.l1 * us0[1], a0[2] + self.l1 * us0[2])
                dx, dy = a0[0] - k0[0], a0[1] - k0[1]
                h2 = self.l2 * self.l2 - dx * dx - dy * dy
                if h2 > 0.0:
                    ut0 = (dx / self.l2, dy / self.l2, math.sqrt(h2) / self.l2)
                    ut = _rot(qconj(qmul(thigh.q_pre, thigh.q0)), ut0)
                    self._set_long_axis(thigh, ut)
        self.calibration = info

    def _set_long_axis(self, seg: _Segment, u: tuple[float, float, float]) -> None:
        """Tilt the segment's anatomical frame so that its z axis is ``u`` (sensor frame).

        Always from the alignment frame (a second calibration replaces the first tilt rather than
        adding to it, and a new heading keeps it)."""
        seg.u_func = u
        seg.q_post = qconj(qmul(seg.q_pre, seg.q0))
        ua = _rot(qconj(seg.q_post), u)  # in the current anatomical frame
        # minimal rotation ẑ -> ua
        cx, cy, cz = -ua[1], ua[0], 0.0  # ẑ × ua
        w = 1.0 + ua[2]
        n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
        if n < 1e-9:
            return
        seg.q_post = qmul(seg.q_post, (w / n, cx / n, cy / n, cz / n))
        seg.u_s = u

    def _reintegrate(self, current: LookBack) -> float:
        """The stance just ended, but the trailing windows noticed the motion a few samples late
        and those samples were zero-velocity updated, and their attitude was levelled against an
        accelerometer that already felt the push-off (a few 0.01° a sample: a tilt the swing then
        turns into ~1 mm of height per stride). Re-integrate them from the last still sample,
        attitude by the gyro alone, then position (buffered, at most a window or two: O(1) per
        stride). Returns the time moved."""
        lb = self._lookback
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
            redo = self.config.stance_end_attitude
            q = base.q
            g = self.g
            for item in [*items[-k:], current]:
                (ix, iy, iz), dt = item.a_nav, item.dt
                if redo:
                    q = _turned(q, *item.rot_inc)
                    ix, iy, iz = _rot(q, item.acc)
                    iz -= g
                h = 0.5 * dt
                nvx, nvy, nvz = vx + (a0x + ix) * h, vy + (a0y + iy) * h, vz + (a0z + iz) * h
                px += (vx + nvx) * h
                py += (vy + nvy) * h
                pz += (vz + nvz) * h
                vx, vy, vz = nvx, nvy, nvz
                a0x, a0y, a0z = ix, iy, iz
                moved += dt
            kf = self._kf
            kf.px, kf.py, kf.pz = px, py, pz
            kf.vx, kf.vy, kf.vz = vx, vy, vz
            if redo:
                self._foot.q = q  # type: ignore[union-attr]
                self._a_prev = (a0x, a0y, a0z)
            self._p_still = base.p
            moved -= current.dt
        else:
            self._p_still = None
        lb.clear()
        return moved

    def _hard_iron_point(self) -> None:
        """One stance's mean foot field → one point of a circle fit of the hard-iron offset.

        Why: a magnetometer offset fixed in the sensor frame (hard iron) turns the measured
        heading by an amount that depends on the heading itself (~1-2° for 0.005 a.u. of a
        0.5 a.u. horizontal field), so after every turn the foot's heading — and the whole
        trajectory — is rotated by a different error (tens of cm on turning walks). In every
        foot-flat the foot has the same tilt, so the stance's mean field, levelled by that tilt
        (heading removed), lies on a circle of the horizontal earth field around the offset's
        horizontal part: a 3-parameter linear least-squares fit (|v|² = 2 c·v + k), a few scalar
        operations per stance. It is applied only once the stances' headings spread enough
        (``mag_calib_spread``); the offset's vertical part is unobservable this way and not
        needed for the heading. Applying it redefines the nav frame (x = the corrected field at
        alignment), so the foot's state is rotated by that change and the world frame is kept.
        """
        hs = self._hi_sum
        foot = self._foot
        hi = self._hi
        if foot is None or hi is None:
            return
        n = hs[3]
        mx, my, mz = hs[0] / n, hs[1] / n, hs[2] / n
        w, x, y, z = self._hi_q
        hx = (1.0 - 2.0 * (y * y + z * z)) * mx + 2.0 * (x * y - w * z) * my + 2.0 * (x * z + w * y) * mz
        hy = 2.0 * (x * y + w * z) * mx + (1.0 - 2.0 * (x * x + z * z)) * my + 2.0 * (y * z - w * x) * mz
        psi = yaw_of(self._hi_q)
        cp, sp = math.cos(psi), math.sin(psi)
        vx, vy = cp * hx + sp * hy, -sp * hx + cp * hy  # levelled, heading removed
        hi.add(vx, vy)
        fit = hi.solve(foot.mag_norm)
        if fit is None:
            return
        cx, cy = fit
        # levelled frame -> sensor frame (vertical part 0): R(q)ᵀ Rz(psi) (cx, cy, 0)
        ux, uy = cp * cx - sp * cy, sp * cx + cp * cy
        b = _rot((w, -x, -y, -z), (ux, uy, 0.0))
        foot.mb = b
        self._hi_done = True
        m0 = foot.m0
        if m0 is None:
            return
        c0 = (m0[0] - b[0], m0[1] - b[1], m0[2] - b[2])
        h0 = _rot(foot.q0, c0)
        d = math.atan2(h0[1], h0[0])  # the corrected alignment field's direction in nav
        mn = math.sqrt(c0[0] * c0[0] + c0[1] * c0[1] + c0[2] * c0[2])
        foot.mag_norm = mn
        foot.mag_dip_sin = h0[2] / mn
        if d == 0.0:
            return
        # nav' = Rz(-d) nav: rotate the foot's state, keep world = Rz(-psi) nav fixed
        cd, sd = math.cos(d), math.sin(d)
        kf = self._kf
        kf.px, kf.py = cd * kf.px + sd * kf.py, -sd * kf.px + cd * kf.py
        kf.vx, kf.vy = cd * kf.vx + sd * kf.vy, -sd * kf.vx + cd * kf.vy
        a = self._a_prev
        self._a_prev = (cd * a[0] + sd * a[1], -sd * a[0] + cd * a[1], a[2])
        p = self._p_stance
        self._p_stance = (cd * p[0] + sd * p[1], -sd * p[0] + cd * p[1], p[2])
        f = self._fwd
        self._fwd = (cd * f[0] + sd * f[1], -sd * f[0] + cd * f[1])
        rz = qz(-d)
        foot.q = qmul(rz, foot.q)
        foot.q0 = qmul(rz, foot.q0)
        self._psi -= d
        self._cw, self._sw = math.cos(self._psi), math.sin(self._psi)
        foot.q_pre = qmul(qz(-self._psi), qz(foot.eps))
        for seg in self._seg_list:
            if seg is not foot:
                seg.eps -= d  # their nav frames did not move: q_pre stays

    def _record_heel_off(self) -> None:
        if self._first_stride_done:
            return
        for seg in (self._shank, self._thigh):
            if seg is not None:
                u = _rot(seg.q, seg.u_s)
                seg.u_h0 = (u[0], u[1])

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
        kf = self._kf
        dur = t - self._t_ho
        sat, self._swing_sat = self._swing_sat, False
        if sat or not 0.1 < dur < self.config.max_foot_flat_s + 3.0:
            return  # an over-range sample made a velocity error that is not a tilt
        gt = self.g * dur
        ex, ey = -kf.vy / gt, kf.vx / gt
        if ex * ex + ey * ey > self._tilt_max2:
            return  # more than a levelling error can be: the velocity came from something else
        ps = self._p_stance
        dx, dy, dz = kf.px - ps[0], kf.py - ps[1], kf.pz - ps[2]
        kf.px -= ey * dz
        kf.py += ex * dz
        kf.pz -= ex * dy - ey * dx

    def _stance_onset(self, t: float, p_before: tuple[float, float, float] | None) -> Stride | None:
        """A new stance was confirmed: close the stride that started at the previous stance."""
        kf = self._kf
        onset = self._stance.onset
        end = (kf.px, kf.py, kf.pz)
        stride = None
        if self._has_stance:
            start = self._p_stance
            t_start = self._t_onset
            if self._t_ho - t_start > self.config.max_foot_flat_s:
                t_start = self._t_ho  # after a standstill the stride starts when the foot leaves
            length = math.hypot(end[0] - start[0], end[1] - start[1])
            reason = self._validity.verdict(onset - self._t_ho, length, onset - t_start)
            if not reason and self._stance.missed:  # the detector saw the foot move past a stance
                reason = "stance_missed"
            if reason:
                pass  # an invalid stride must not define the world frame
            elif not self._first_stride_done:
                self._first_stride(start, end)
            elif self._provisional:
                self._refine_forward(start, end)
            t_sw = self._gait.t_sw if self._gait.t_sw is not None else onset
            t_hs = self._gait.t_hs if self._gait.t_hs is not None else onset
            t_sw = min(max(t_sw, self._t_ho), onset)
            t_hs = min(max(t_hs, t_sw), onset)
            phases = (onset - t_hs, self._t_ho - t_start, t_sw - self._t_ho, t_hs - t_sw)
            clearance = self._clearance(start, end, p_before, t)
            stride = Stride(
                index=self._stride_index,
                t_start=t_start,
                t_end=onset,
                start=self._to_world(start),
                end=self._to_world(end),
                phases_s=phases,
                clearance_m=clearance,
                valid=not reason,
                reason=reason,
            )
            self._stride_index += 1
        else:
            self._validity.restart()
        self._has_stance = True
        self._t_onset = onset
        self._swing_buf.clear()
        return stride

    def _first_stride(self, start: tuple[float, float, float], end: tuple[float, float, float]) -> None:
        dx, dy = end[0] - start[0], end[1] - start[1]
        if math.hypot(dx, dy) < 0.3:
            return  # a shuffle, not a stride: wait for a real one
        self._first_stride_done = True
        self._fwd_live = False
        psi_d = math.atan2(dy, dx)
        if not self._mag_nav:
            for seg in (self._shank, self._thigh):
                if seg is None or seg.u_h0 is None:
                    continue
                u = _rot(seg.q, seg.u_s)
                du = (u[0] - seg.u_h0[0], u[1] - seg.u_h0[1])
                if math.hypot(*du) > 0.05:
                    seg.eps = psi_d - math.atan2(-du[1], -du[0])
        psi = psi_d if self.config.forward == "first_stride" else self._psi
        self._set_heading(psi)
        self._fwd = (dx, dy)
        self._fwd_n = 1
        self._provisional = self.config.forward == "first_stride" and self.config.forward_strides > 1

    def _refine_forward(self, start: tuple[float, float, float], end: tuple[float, float, float]) -> None:
        """Average the walking direction over the first ``forward_strides`` strides (a short first
        step's few-mm lateral error would otherwise tilt the whole world frame), as long as they
        go the same way; then the frame is final."""
        dx, dy = end[0] - start[0], end[1] - start[1]
        fx, fy = self._fwd
        ang = abs(math.remainder(math.atan2(dy, dx) - math.atan2(fy, fx), 2 * math.pi))
        if math.hypot(dx, dy) < 0.3 or ang > math.radians(15.0):
            self._provisional = False  # turning or shuffling: keep what we have
            return
        self._fwd = (fx + dx, fy + dy)
        self._fwd_n += 1
        self._set_heading(math.atan2(fy + dy, fx + dx))
        if self._fwd_n >= self.config.forward_strides:
            self._provisional = False

    def _clearance(
        self,
        start: tuple[float, float, float],
        end: tuple[float, float, float],
        p_before: tuple[float, float, float] | None,
        t_end: float,
    ) -> float:
        """Max height above the start->end line, on the de-drifted swing (amortised O(1))."""
        buf = self._swing_buf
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

    def _to_world(self, p: tuple[float, float, float]) -> tuple[float, float, float]:
        c, s = self._cw, self._sw
        return (c * p[0] + s * p[1], -s * p[0] + c * p[1], p[2])

    def _pose(self, t: float, missing: int, stamp_ns: int | None) -> LimbPose:
        """Assemble the pose: segment frames, chain, angles (scalar code, ~30 % of an update)."""
        segments: dict[str, Quat] = {}
        for seg in self._seg_list:
            # q_pre is a pure z rotation (c, 0, 0, s): its product costs 8 multiplications
            c, s_ = seg.q_pre[0], seg.q_pre[3]
            bw, bx, by, bz = seg.q
            tw, tx, ty, tz = c * bw - s_ * bz, c * bx - s_ * by, c * by + s_ * bx, c * bz + s_ * bw
            cw, cx, cy, cz = seg.q_post
            w = tw * cw - tx * cx - ty * cy - tz * cz
            x = tw * cx + tx * cw + ty * cz - tz * cy
            y = tw * cy - tx * cz + ty * cw + tz * cx
            z = tw * cz + tx * cy - ty * cx + tz * cw
            q = (w, x, y, z) if w >= 0.0 else (-w, -x, -y, -z)
            seg.w = q
            segments[seg.name] = q
        ankle = knee = hip = fp = fv = None
        foot = self._foot
        if foot is not None:
            cw_, sw_ = self._cw, self._sw
            kf = self._kf
            px, py, vx, vy = kf.px, kf.py, kf.vx, kf.vy
            fp = (cw_ * px + sw_ * py, cw_ * py - sw_ * px, kf.pz)
            fv = (cw_ * vx + sw_ * vy, cw_ * vy - sw_ * vx, kf.vz)
            w, x, y, z = foot.w
            xf0, xf1, xf2 = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)
            yf0, yf1, yf2 = 2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)
            zf0, zf1, zf2 = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
            ox, oy, oz = self._off
            ankle = (
                fp[0] + xf0 * ox + yf0 * oy + zf0 * oz,
                fp[1] + xf1 * ox + yf1 * oy + zf1 * oz,
                fp[2] + xf2 * ox + yf2 * oy + zf2 * oz,
            )
        hf = kn = ad = None
        sh, th = self._shank, self._thigh
        if sh is not None:
            w, x, y, z = sh.w
            zs0, zs1, zs2 = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
            if ankle is not None:
                l1 = self.l1
                knee = (ankle[0] + l1 * zs0, ankle[1] + l1 * zs1, ankle[2] + l1 * zs2)
                xs0, xs1, xs2 = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)
                ad = _RAD2DEG * math.atan2(zs0 * xf0 + zs1 * xf1 + zs2 * xf2, xs0 * xf0 + xs1 * xf1 + xs2 * xf2)
        if th is not None:
            w, x, y, z = th.w
            zt0, zt1, zt2 = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
            xt0, xt1, xt2 = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)
            if knee is not None:
                l2 = self.l2
                hip = (knee[0] + l2 * zt0, knee[1] + l2 * zt1, knee[2] + l2 * zt2)
            hn = math.sqrt(xt0 * xt0 + xt1 * xt1)
            if hn > 1e-9:
                hf = -_RAD2DEG * math.atan2((zt0 * xt0 + zt1 * xt1) / hn, zt2)
            if sh is not None:
                kn = _RAD2DEG * math.atan2(xt0 * zs0 + xt1 * zs1 + xt2 * zs2, zt0 * zs0 + zt1 * zs1 + zt2 * zs2)
        seq = self._seq
        self._seq = seq + 1
        return LimbPose(
            t,
            seq,
            round(t * 1e9) if stamp_ns is None else stamp_ns,
            segments,
            fp,
            fv,
            (ankle, knee, hip),
            (hf, kn, ad),
            self._gait.phase if foot is not None else None,
            self._stance.stance if foot is not None else False,
            self._stride_index,
            missing,
            [seg.mag_used for seg in self._seg_list],
            self._provisional,
            self.segment_names,
            self.joints_calibrated,
        )


def _qmean(q: np.ndarray) -> Quat:
    """A representative orientation of a buffered block (sign-aligned mean, normalised)."""
    ref = q[len(q) // 2]
    qq = np.where((q @ ref)[:, None] < 0, -q, q).mean(axis=0)
    qq /= np.linalg.norm(qq)
    return (float(qq[0]), float(qq[1]), float(qq[2]), float(qq[3]))


def _gamma(
    gx: float, gy: float, gz: float, dx: float, dy: float, dz: float, o: tuple[float, float, float]
) -> tuple[float, float, float]:
    """Γ o = ω̇ × o + ω × (ω × o): acceleration of the point o of a body rotating with ω, ω̇."""
    ox, oy, oz = o
    cx, cy, cz = gy * oz - gz * oy, gz * ox - gx * oz, gx * oy - gy * ox
    return (
        dy * oz - dz * oy + gy * cz - gz * cy,
        dz * ox - dx * oz + gz * cx - gx * cz,
        dx * oy - dy * ox + gx * cy - gy * cx,
    )


def _turned(q: Quat, ix: float, iy: float, iz: float) -> Quat:
    """``q`` turned by the rotation vector (ix, iy, iz) (sensor frame), exactly."""
    a = math.sqrt(ix * ix + iy * iy + iz * iz)
    if a < 1e-12:
        return q
    s = math.sin(0.5 * a) / a
    return qmul(q, (math.cos(0.5 * a), ix * s, iy * s, iz * s))


def _rot(q: Quat, v: tuple[float, float, float]) -> tuple[float, float, float]:
    w, x, y, z = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)


def _col_z_row(q: Quat) -> tuple[float, float, float]:
    """Third row of R(q): the world z axis expressed in the body frame."""
    w, x, y, z = q
    return (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))
