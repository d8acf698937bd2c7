"""``LimbEstimator``: the causal per-sample estimator of one instrumented leg, wiring its components.

Per sample and O(1), for the foot: the stance/ZUPT detector (``stance.py``), the foot's
orientation (``orientation.py``: gyro integration, magnetometer gates), the strapdown trajectory
(``strapdown.py``) on the navigation filter (``navfilter.py``: a zero-velocity update corrects
the tilt and learns the biases), the gait phase (``phase.py``) and, at a stance onset, the stride
(``strides.py``, verdict by ``validity.py``); for shank and thigh their orientation, compensated
through the chain while the foot is flat (``chain.py``, joint centres by ``joints.py``); then the
pose (``pose.py``). Once per stance the foot's hard-iron fit (``hardiron.py``).

Component map (who owns what):

=================  =========================  ==============================================
component          file                       state
=================  =========================  ==============================================
alignment          alignment.py               still runs, initial orientation (eqs. 1-3)
orientation        orientation.py             q, gyro/acc bias, magnetometer gates (per sensor;
                                              the foot's corrected only by the navigation filter)
navigation filter  navfilter.py               the foot's p, v and 15-state error covariance
hard-iron fit      hardiron.py                the foot's stance fields, offset, nav rotation
stance detector    stance.py                  running windows, hysteresis (eqs. 16-18)
gait phase         phase.py                   heel-off / swing / heel-strike times
foot trajectory    strapdown.py               strapdown + ZUPT, look-back, swing buffer
stride builder     strides.py + validity.py   stride records and their verdicts
world frame        frame.py                   ψ (world = Rz(−ψ) nav), the forward direction
kinematic chain    chain.py + joints.py       mountings, leg compensation, joint centres
pose               pose.py                    (none: reads the others)
=================  =========================  ==============================================

Frames. Each sensor is integrated in a *nav* frame (z up; x = magnetic north when the
magnetometers are used at alignment, else the sensor's own x heading at alignment). The world
frame of the messages is nav rotated about z so that world x is the subject's forward direction
(``frame.py``). The origin is the foot sensor at alignment. Each segment's anatomical frame
coincides with the world frame at the alignment standstill (``chain.py``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from limbd.estimator.alignment import StillRun
from limbd.estimator.chain import ChainConfig, KinematicChain
from limbd.estimator.config import EstimatorConfig
from limbd.estimator.frame import FrameConfig, WorldFrame
from limbd.estimator.hardiron import FootHardIron
from limbd.estimator.orientation import OrientationConfig, SegmentOrientation
from limbd.estimator.phase import FOOT_FLAT, GaitPhaseDetector
from limbd.estimator.pose import PoseAssembler
from limbd.estimator.stance import StanceDetector, StanceEvent
from limbd.estimator.strapdown import LOOKBACK_S, FootTrajectory, LookBack, TrajectoryConfig
from limbd.estimator.strides import StrideBuilder
from limbd.estimator.types import SEGMENTS, ImuReading, LimbPose, Stride, Update
from limbd.estimator.validity import StrideValidity, ValidityConfig

__all__ = ["LOOKBACK_S", "LimbEstimator", "LookBack"]

# Timestamps that disagree with the nominal rate by more than this fraction of a sample, and are
# less than TIMESTAMP_MAX_STEPS nominal samples apart, are trusted (a jittery or resampled clock);
# farther apart is a gap the counter should have shown, and the nominal step is kept
TIMESTAMP_TOL = 0.5
TIMESTAMP_MAX_STEPS = 10.0
# the alignment standstill needs at least this many samples (a mean of one is no mean)
ALIGN_MIN_SAMPLES = 2
# s of foot-flat that an alignment on the walk (and the re-levelling after a gap) averages: a
# walking foot-flat lasts 0.2-0.6 s and the detector confirms it ≥ min_stance_s after its onset;
# 0.1 s of gravity levels to < 0.1° (the accelerometer's noise over 20 samples at 200 Hz), and a
# running stance (40-150 ms) may not last longer
WALK_ALIGN_S = 0.1
# rad/s: a rate above this before any alignment is a swing (a walking swing peaks at 4.5-14
# rad/s, stance.py), not a fidget (< 0.5 rad/s): the stream began in motion, and the first
# foot-flat aligns (a still standstill is waited for otherwise: its mean gives the gyro bias)
WALK_SWING_RATE = 1.5
# rad/s/√Hz: the MTx gyro's noise density (0.05 °/s/√Hz, datasheet): a still block's mean rate
# is known to GYRO_DENSITY/√T
GYRO_DENSITY = math.radians(0.05)
# rad/s: what a "perfectly still" foot (|ω − b| < bias_gyro_max, |‖a‖/g − 1| < 2 %) may still
# turn on average over a block: a tremor or a slow sway of 0.3 °/s is below both gates
ZARU_FLOOR = math.radians(0.3)
# rad/s: the gyro bias's 1σ about the standstill's mean rate: the MTx's bias stability (1 °/s,
# 1σ, datasheet). A mean rate beyond that is as likely motion as bias (a standstill that fidgets):
# the prior widens to the mean itself (``_bias_prior``), and the navigation filter learns the rest
BG_PRIOR_SIGMA = math.radians(1.0)
# m/s²: the accelerometer bias's 1σ (MTx bias stability 0.02 m/s², datasheet); the levelling's tilt
# is known to this over g
BA_PRIOR_SIGMA = 0.02
# rad²: a heading measurement's variance. The field's heading is off by 1-2.5° before the
# hard-iron fit (heading-dependent, hardiron.py), and that error is the same for every
# measurement of one stance (~7 at mag_every = 6 and 100 Hz): 2° × √7 ≈ 0.1 rad per measurement
MAG_HEADING_VAR = 0.1**2
# ``Update`` records are built with tuple.__new__ (NamedTuple._make without its Python frame): one
# per sample
_record = tuple.__new__


def _bias_prior(mean_rate: float) -> float:
    """The gyro bias's prior 1σ on one axis, given the alignment's mean rate (rad/s)."""
    return math.hypot(BG_PRIOR_SIGMA, mean_rate)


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
        c = config
        self.config = config
        self.segment_names = segs
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.l1 = float(shank_length_m)
        self.l2 = float(thigh_length_m)
        self.g = 9.81
        ocfg = OrientationConfig.of(c, with_foot="foot" in segs)
        self._segs = {s: SegmentOrientation(s, ocfg, self.rate_hz) for s in segs}
        self._seg_list = tuple(self._segs.values())
        self._foot = self._segs.get("foot")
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
        self._gait = GaitPhaseDetector(c.phase_gyro_threshold)
        self._validity = StrideValidity(ValidityConfig.of(c), self.dt)  # the stride in progress
        self._chain = KinematicChain(ChainConfig.of(c, self.l1, self.l2), self._segs, self.rate_hz)
        self._frame = WorldFrame(FrameConfig.of(c), self._chain)
        self._traj = FootTrajectory(
            TrajectoryConfig.of(c), self._foot, self._validity, self.rate_hz, self._stance.window
        )
        self._strides = StrideBuilder(
            c.max_foot_flat_s, self._validity, self._stance, self._gait, self._traj, self._frame
        )
        self._hi = FootHardIron(c.mag_calib_spread, c.mag_prefit_turn_deg, self.rate_hz, c.mag_every)
        self._poser = PoseAssembler(self._chain, self._traj, self._frame, self._gait, self._stance, self._strides, segs)
        self._runs = {s: StillRun(c.align_gyro_max, c.align_acc_dev) for s in segs}
        # the current foot-flat's readings (every sensor; no stillness test: the stance detector
        # decides), for an alignment on the walk and the re-levelling after a gap
        self._flat = {s: StillRun(math.inf, math.inf) for s in segs}
        self._flat_n = max(ALIGN_MIN_SAMPLES, round(WALK_ALIGN_S * self.rate_hz))
        self._swing2 = WALK_SWING_RATE * WALK_SWING_RATE
        self._walking = False  # the foot swung since the stream began (a walk, not a standstill)
        self._aligned_by: str | None = None
        self._zaru_var = GYRO_DENSITY**2 / max(c.bias_still_s, self.dt) + ZARU_FLOOR**2
        self._align_n = max(ALIGN_MIN_SAMPLES, round(c.align_time_s * self.rate_hz))
        self._beta_stance = c.beta_stance
        self._max_gap_s = c.max_gap_s
        self._state = "aligning"
        self._realign = False
        self._seq = 0
        self._t_prev: float | None = None
        self._t_aligned: float | None = None
        self._moved = False  # the foot has left a stance since alignment
        self._build_pose = True
        self._deferred: tuple[float, int, int | None, int] | None = None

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
    def aligned_by(self) -> str | None:
        """How the estimator aligned: ``"standstill"`` (the subject stood still for
        ``align_time_s``), ``"walk"`` (the stream began in motion: levelled at a foot-flat), or
        ``None`` while aligning."""
        return self._aligned_by

    @property
    def joints_calibrated(self) -> bool:
        """Joint centres located from the motion (``joint_calib_s``); until then the knee, hip and
        joint angles assume the start-up posture. A foot alone has no joint to calibrate: True."""
        return self._chain.calibrated

    @property
    def calibration(self) -> dict[str, float]:
        """After the joint calibration: ``ankle_residual``, ``knee_residual``, ``shank_length_m``."""
        return self._chain.calibration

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
            if 0.0 < d < TIMESTAMP_MAX_STEPS * dt and missing == 0 and abs(d - dt) > TIMESTAMP_TOL * dt:
                dt = d  # trust the given timestamps when they disagree with the nominal rate
        self._t_prev = t
        if self._state == "aligning":
            self._align_step(t, readings)
            return Update(None, None)
        if self._realign:
            self._realign_step(t, readings)
        return self._track(t, readings, dt, missing, stamp_ns)

    def last_pose(self) -> LimbPose | None:
        """The pose of the latest ``update(build_pose=False)``, exactly as it would have been built.

        Valid until the next update (the pose is assembled from the current state).
        """
        if self._deferred is None:
            return None
        t, missing, stamp_ns, seq = self._deferred
        return self._poser.build(t, missing, stamp_ns, seq)

    # ------------------------------------------------------------------ alignment
    def _push_still(self, readings: Mapping[str, ImuReading]) -> bool:
        """Every worn sensor's sample into its still run; True once all have been still long enough."""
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
        return ready

    def _align_step(self, t: float, readings: Mapping[str, ImuReading]) -> None:
        ready = self._push_still(readings)
        foot = readings.get("foot")
        det = self._stance
        if foot is not None:
            ax, ay, az = foot.acc
            gx, gy, gz = foot.gyr
            w2 = gx * gx + gy * gy + gz * gz
            det.update(t, math.sqrt(ax * ax + ay * ay + az * az), w2)
            if w2 > self._swing2:
                self._walking = True
        if ready:
            self._do_align(t, {s: self._runs[s].means() for s in self.segment_names}, "standstill")
        elif self._walking and self._push_flat(readings, det.stance) and self._foot is not None:
            # the stream began in motion (a restart mid-walk): level at this foot-flat. Its mean
            # rate is the foot's sway, not a bias: the gyro biases start at 0, as the datasheet
            # allows (BG_PRIOR_SIGMA), and the navigation filter learns them
            means = {}
            for s in self.segment_names:
                acc, _gyr, mag = self._flat[s].means()
                means[s] = (acc, (0.0, 0.0, 0.0), mag)
            self._do_align(t, means, "walk")
        return None

    def _push_flat(self, readings: Mapping[str, ImuReading], flat: bool) -> bool:
        """Every worn sensor's sample into the foot-flat means while the foot is flat (restarted
        when it is not); True once the flat has lasted ``WALK_ALIGN_S`` for every sensor."""
        ready = flat
        for name in self.segment_names:
            run = self._flat[name]
            r = readings.get(name)
            if not flat or r is None:
                run.reset()
                ready = False
                continue
            run.push(r.acc, r.gyr, r.mag)
            if run.n < self._flat_n:
                ready = False
        return ready

    def _do_align(
        self, t: float, means: Mapping[str, tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...] | None]],
        how: str,
    ) -> None:
        """Level every sensor from its mean reading (a standstill's, or a foot-flat's), start tracking."""
        c = self.config
        ref = "foot" if self._foot else self.segment_names[0]
        acc0 = means[ref][0]
        self.g = c.gravity if c.gravity > 0 else math.sqrt(sum(v * v for v in acc0))
        inv_g = 1.0 / self.g
        self._stance.g = self.g
        self._traj.g = self.g
        chain = self._chain
        all_mag = True
        for name, seg in self._segs.items():
            acc, gyr, mag = means[name]
            used = seg.align(acc, gyr, mag, self._runs[name].n if how == "standstill" else 0, t)
            all_mag = all_mag and used
            seg.inv_g = inv_g
            chain.align_segment(name, acc)
        for seg in self._seg_list:
            seg.mag_nav = all_mag
            if not all_mag:
                # nav frames differ per sensor: nobody may use the magnetometer in the update
                # (the yaw offsets are estimated from the first stride instead)
                seg.level(means[seg.name][0])
        frame = self._frame
        frame.mag_nav = all_mag
        foot = self._foot
        if foot is not None:
            self._hi.start(foot, all_mag and c.mag_calib and foot.mag_norm > 0.0)
            foot.learn_bias = False  # the navigation filter learns the foot's biases
            foot.mag_yaw_only = True  # ... and weighs its field's heading
        frame.set_heading(frame.initial_heading((foot or self._seg_list[0]).q))
        gyr = means[ref][1]
        self._traj.reset(
            BA_PRIOR_SIGMA * inv_g, (_bias_prior(gyr[0]), _bias_prior(gyr[1]), _bias_prior(gyr[2])), BA_PRIOR_SIGMA
        )
        self._strides.start(t, self._stance.stance)
        self._gait.phase = FOOT_FLAT
        self._state = "tracking"
        if self._t_aligned is None:
            self._t_aligned = t
            self._aligned_by = how
        frame.aligned(foot is not None)
        for r in self._flat.values():
            r.reset()

    def _realign_step(self, t: float, readings: Mapping[str, ImuReading]) -> None:
        if not self._push_still(readings):
            return
        self._realign = False
        # anatomical frames re-defined: upright, facing the foot's current heading (world)
        alpha = self._chain.reference_yaw()
        accs = {}
        for name, seg in self._segs.items():
            run = self._runs[name]
            acc, gyr, _mag = run.means()
            seg.relevel(acc, gyr, run.n, t)
            accs[name] = acc
        self._chain.relevel(alpha, accs)
        for r in self._runs.values():
            r.reset()

    def _heel_off(self, t: float, foot: SegmentOrientation) -> None:
        """The stance just ended: the push-off re-integration, the hard-iron fit's turn of the
        nav frame (the world frame is kept), the first heel-off for the chain."""
        self._gait.stance_ended()
        traj = self._traj
        traj.heel_off(t)
        turn = self._hi.heel_off(foot)
        frame = self._frame
        if turn:
            traj.rotate_nav(turn)
            frame.rotate_nav(turn)
            self._chain.nav_turned(turn, frame.psi)
        self._moved = True
        if not frame.first_stride_done:
            self._chain.record_heel_off()

    def _relevel_after_gap(self, fr: ImuReading, flat: bool) -> None:
        """A gap too long to integrate across left the foot's tilt stale (it turned meanwhile by
        an unknown amount): level it again at the first foot-flat after it, as an alignment on
        the walk does; position, heading and the learnt biases are kept."""
        run = self._flat["foot"]
        if not flat:
            run.reset()
            return
        run.push(fr.acc, fr.gyr, fr.mag)
        if run.n >= self._flat_n:
            foot = self._foot
            assert foot is not None
            ab = foot.ab
            acc = run.means()[0]
            foot.relevel_tilt((acc[0] - ab[0], acc[1] - ab[1], acc[2] - ab[2]))
            self._traj.releveled(BA_PRIOR_SIGMA / self.g)
            run.reset()

    # ------------------------------------------------------------------ tracking
    def _track(
        self, t: float, readings: Mapping[str, ImuReading], dt: float, missing: int, stamp_ns: int | None
    ) -> Update:
        """One tracked sample: the foot (stance, strapdown, phases, strides), then the leg
        segments, then the joint-calibration buffer, then the pose."""
        stride: Stride | None = None
        foot = self._foot
        chain = self._chain
        fr = readings.get("foot") if foot is not None else None
        rates: dict[str, tuple[float, float, float]] | None = None
        if fr is not None:
            stride = self._track_foot(t, fr, dt, missing)
            if chain.jbuf is not None:
                rates = {"foot": foot.rate_prev}  # type: ignore[union-attr,dict-item]
        # across a gap too long to integrate, the leg's attitudes keep still too (their heading
        # is the best guess left; their tilt is corrected at the foot-flats)
        dt_att = self.dt if dt > self._max_gap_s else dt
        chain.track_leg(readings, t, dt_att, missing, rates, foot is not None and self._stance.stance)
        if chain.jbuf is not None and (self._frame.first_stride_done or (self._frame.mag_nav and self._moved)):
            chain.feed_joints(readings, missing, rates)
        seq = self._seq
        self._seq = seq + 1
        if self._build_pose:
            return _record(Update, (self._poser.build(t, missing, stamp_ns, seq), stride))
        self._deferred = (t, missing, stamp_ns, seq)
        return _record(Update, (None, stride))

    def _track_foot(self, t: float, fr: ImuReading, dt: float, missing: int) -> Stride | None:
        """The foot's sample: stance detection, orientation, strapdown + ZUPT, gait phase, strides."""
        foot = self._foot
        assert foot is not None
        det = self._stance
        traj = self._traj
        rg = fr.gyr
        gx = rg[0] - foot.bx
        gy = rg[1] - foot.by
        gz = rg[2] - foot.bz
        ab = foot.ab
        fa = fr.acc
        ax, ay, az = fa[0] - ab[0], fa[1] - ab[1], fa[2] - ab[2]
        w2 = gx * gx + gy * gy + gz * gz
        bridged = dt > self._max_gap_s  # too long to integrate across: the attitude keeps still
        if bridged:
            det.gap()
        event = det.update(t, math.sqrt(ax * ax + ay * ay + az * az), w2)
        stance = det.stance
        var_acc = det.var_acc
        still = stance and var_acc < traj.zupt_var
        foot.hi_ok = False
        foot.step(fr, t, self.dt if bridged else dt, self._beta_stance if still else 0.0, still)
        if foot.mag_used:
            traj.kf.heading(foot.yaw_err, MAG_HEADING_VAR)
        still_rate = foot.take_still_rate()
        if still_rate is not None:
            b = foot.gyro_bias
            traj.kf.bias_measurement(
                (still_rate[0] - b[0], still_rate[1] - b[1], still_rate[2] - b[2]), self._zaru_var
            )
        hi = self._hi
        if (foot.mag_used or foot.hi_ok) and still and hi.fit is not None:
            hi.add(fr.mag, foot.q)  # type: ignore[arg-type]  # the foot is flat and the field passed the gates
        p_before = traj.step(fa, ax, ay, az, w2, dt, missing, stance, event, t, var_acc)
        if traj.stale:
            self._relevel_after_gap(fr, stance)
        val = self._validity
        loss = val.gyro_clipped(rg)
        if loss:
            # the rotation beyond the range is unknown: uniform in [0, loss], uncorrected
            traj.kf.inflate_attitude(loss * loss / 3.0)
        if missing and (not stance or dt > self._max_gap_s):
            val.lost(dt - self.dt)
        if not stance and self._frame.fwd_live and traj.has_stance:
            d = traj.swing_offset()
            if d is not None:
                self._frame.follow_swing(*d)
        # gait phase from the peaks of the foot's sagittal rate (anatomical y), see phase.py
        stride: Stride | None = None
        if event == StanceEvent.ONSET or event == StanceEvent.RESUMED:
            if event == StanceEvent.ONSET:
                stride = self._strides.onset(t, p_before)
            self._gait.stance_began()
        elif event == StanceEvent.END:
            self._heel_off(t, foot)
        elif not stance:
            lx, ly, lz = self._chain.lat
            self._gait.update(t, lx * gx + ly * gy + lz * gz)
        return stride
