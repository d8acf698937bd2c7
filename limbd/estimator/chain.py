"""The kinematic chain: segment mountings, the leg's orientation while the foot is flat, joint calibration.

Each segment's anatomical frame coincides with the world frame at the alignment standstill
(standing upright, facing forward): segment → world = q_pre ⊗ q ⊗ q_post, with q the sensor's
attitude (``SegmentOrientation``, sensor → nav), q_pre = Rz(−ψ + ε) the nav → world yaw (ε: the
sensor's nav frame relative to the foot's) and q_post the fixed mounting (anatomical → sensor).
This removes the sensor misplacement (paper eq. 2, R_trans) and makes the long axis the gravity
direction while standing.

While the foot is flat the ankle is fixed, so the shank's (and through the knee the thigh's)
sensor acceleration is known from its rotation (``_compensated``): it is removed and the tilt
corrected against true gravity with ``beta_chain``. After ``joint_calib_s`` of walking the ankle
and knee centres are located from the motion (``joints.py``) and the shank/thigh long axes and
the ankle offset are replaced by them; after ``joint_refine_s`` they are solved again on all the
motion buffered by then. Without magnetometers the yaw between the sensors' nav frames is found
at the first stride from the direction in which the shank/thigh long axes swing (they move from
"knee ahead" to "ankle ahead" during every swing, i.e. against the walking direction).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from limbd.estimator.config import EstimatorConfig
from limbd.estimator.joints import JointBuffer, hinge_axis, mean_quat, solve_joint
from limbd.estimator.orientation import SegmentOrientation
from limbd.estimator.quat import IDENTITY, Quat, Vec3, qconj, qmul, qrot, qz, yaw_of
from limbd.estimator.types import ImuReading
from limbd.frozen import Frozen

# samples: the joint-centre solve needs at least this many whatever joint_calib_s and the rate:
# 3 equations per sample for 6 unknowns (two 3-vectors), 150 equations against noise
JOINT_MIN_SAMPLES = 50
# m: an ankle centre farther than this from the foot sensor is a failed solve (the foot is
# ~25 cm long; the sensor sits on the instep)
ANKLE_OFFSET_MAX_M = 0.3
# m: a solved knee-to-ankle distance outside this range is not a shank (Winter's anthropometry:
# shank = 0.246 × height, 0.37-0.49 m for adults of 1.5-2.0 m): keep the standing axis then
SHANK_LENGTH_RANGE_M = (0.2, 0.7)
# unit-vector change of a long axis since heel-off below which its direction is noise (≈ 3°; a
# shank or thigh swings by tens of degrees in every stride)
SWING_AXIS_MIN = 0.05


class ChainConfig(Frozen):
    """The chain's settings (``[estimator]`` keys of the same names, the ``[body]`` lengths)."""

    beta_chain: float
    ankle_offset_m: tuple[float, ...]
    joint_calib_s: float
    joint_refine_s: float
    shank_length_m: float
    thigh_length_m: float

    @classmethod
    def of(cls, config: EstimatorConfig, shank_length_m: float, thigh_length_m: float) -> ChainConfig:
        """The chain slice of an ``EstimatorConfig`` plus the ``[body]`` segment lengths."""
        c = config
        offset = tuple(float(v) for v in c.ankle_offset_m)
        lengths = float(shank_length_m), float(thigh_length_m)
        return cls(c.beta_chain, offset, c.joint_calib_s, c.joint_refine_s, *lengths)


class Mount:
    """One segment's place in the chain: its sensor's orientation and the mounting rotations."""

    __slots__ = ("acc_prev", "eps", "name", "o", "q_post", "q_pre", "u_func", "u_h0", "u_s", "w")

    def __init__(self, o: SegmentOrientation) -> None:
        self.o = o
        self.name = o.name
        self.q_pre: Quat = IDENTITY  # nav -> world: Rz(-psi + eps)
        self.q_post: Quat = IDENTITY  # anatomical -> sensor
        self.eps = 0.0  # yaw of this sensor's nav frame relative to the foot's nav frame
        self.u_s: Vec3 = (0.0, 0.0, 1.0)  # long axis in the sensor frame (gravity while standing)
        self.u_h0: tuple[float, float] | None = None  # long axis (nav, horizontal) at heel-off
        self.u_func: Vec3 | None = None  # long axis from the joint centres
        self.w: Quat = IDENTITY  # segment -> world, this sample
        self.acc_prev: Vec3 | None = None  # the sensor's reading of the last sample (None after a gap)


def rigid_acc(gx: float, gy: float, gz: float, dx: float, dy: float, dz: float, o: Vec3) -> Vec3:
    """Γ o = ω̇ × o + ω × (ω × o): acceleration of the point o of a body rotating with ω, ω̇."""
    ox, oy, oz = o
    cx, cy, cz = gy * oz - gz * oy, gz * ox - gx * oz, gx * oy - gy * ox
    return (
        dy * oz - dz * oy + gy * cz - gz * cy,
        dz * ox - dx * oz + gz * cx - gx * cz,
        dx * oy - dy * ox + gx * cy - gy * cx,
    )


class KinematicChain:
    """Mountings of the worn segments, the leg's orientation steps, and the joint calibration."""

    __slots__ = (
        "ak_s",
        "ankle_sensor",
        "beta_chain",
        "calibrated",
        "calibration",
        "cfg",
        "dt",
        "foot",
        "jbuf",
        "jneed_first",
        "jneed_last",
        "l1",
        "l2",
        "lat",
        "legs",
        "mount_list",
        "mounts",
        "o_as",
        "o_kt",
        "off",
        "shank",
        "thigh",
    )

    def __init__(self, config: ChainConfig, segments: Mapping[str, SegmentOrientation], rate_hz: float) -> None:
        c = config
        self.cfg = c
        self.dt = 1.0 / rate_hz
        self.l1 = c.shank_length_m
        self.l2 = c.thigh_length_m
        self.mounts = {name: Mount(o) for name, o in segments.items()}
        self.mount_list = tuple(self.mounts.values())
        self.foot = self.mounts.get("foot")
        self.shank = self.mounts.get("shank")
        self.thigh = self.mounts.get("thigh")
        self.legs = tuple(m for m in (self.shank, self.thigh) if m is not None)  # shank first: the knee
        self.beta_chain = c.beta_chain
        self.lat: Vec3 = (0.0, 1.0, 0.0)  # foot lateral axis in the foot sensor frame
        self.off: Vec3 = c.ankle_offset_m  # type: ignore[assignment]  # ankle in the foot's anatomical frame
        self.calibration: dict[str, float] = {}
        self.ankle_sensor: Vec3 | None = None  # the calibrated ankle, foot sensor frame
        self.o_as: Vec3 | None = None  # ankle in the shank sensor frame
        self.ak_s: Vec3 | None = None  # ankle -> knee, shank sensor frame
        self.o_kt: Vec3 | None = None  # knee in the thigh sensor frame
        # joint centres located from the motion (o_as known); a foot alone has no joint: True.
        # A plain attribute, not a property: every pose reads it
        self.calibrated = self.shank is None and self.thigh is None
        # joint-centre solves: a first one early (the knee is off by the standing lean until
        # then), a refined one on all the motion buffered so far (see _calibrate_joints)
        self.jneed_first = max(JOINT_MIN_SAMPLES, round(c.joint_calib_s * rate_hz))
        self.jneed_last = max(self.jneed_first, round(c.joint_refine_s * rate_hz))
        names = tuple(segments)
        calib = c.joint_calib_s > 0 and "foot" in names and "shank" in names
        self.jbuf: JointBuffer | None = JointBuffer(names, self.jneed_first) if calib else None

    # ------------------------------------------------------------------ frames
    def align_segment(self, name: str, acc: tuple[float, ...]) -> None:
        """At alignment: the long axis is the gravity direction of the still mean ``acc``."""
        m = self.mounts[name]
        an = math.sqrt(sum(v * v for v in acc))
        m.u_s = (acc[0] / an, acc[1] / an, acc[2] / an)
        m.eps = 0.0

    def reframe(self, psi: float) -> None:
        """A new world heading ψ: re-derive every mounting (anatomical = world at alignment)."""
        qw = qz(-psi)
        for m in self.mount_list:
            m.q_pre = qmul(qw, qz(m.eps))
            if m.u_func is not None:
                self.set_long_axis(m, m.u_func)  # a calibrated long axis outlives the new heading
            else:
                m.q_post = qconj(qmul(m.q_pre, m.o.q0))
        self._foot_axes()

    def _foot_axes(self) -> None:
        foot = self.foot
        if foot is not None:
            qp = foot.q_post  # anatomical -> sensor
            # foot lateral axis (anatomical y) in the sensor frame
            self.lat = qrot(qp, (0.0, 1.0, 0.0))
            if self.ankle_sensor is not None:
                self.off = qrot(qconj(qp), self.ankle_sensor)  # so does the calibrated ankle

    def reference_yaw(self) -> float:
        """The world heading of the reference segment (the foot, else the first worn one)."""
        ref = self.foot or self.mount_list[0]
        return yaw_of(qmul(ref.q_pre, qmul(ref.o.q, ref.q_post)))

    def relevel(self, alpha: float, accs: Mapping[str, tuple[float, ...]]) -> None:
        """After a re-levelling standstill (orientations already re-levelled): the anatomical
        frames are upright again, facing the heading ``alpha`` (world); a functionally calibrated
        long axis survives."""
        for name, m in self.mounts.items():
            if m.u_func is not None:
                continue
            acc = accs[name]
            an = math.sqrt(sum(v * v for v in acc))
            m.u_s = (acc[0] / an, acc[1] / an, acc[2] / an)
            # q_post such that q_pre ⊗ q ⊗ q_post = Rz(alpha)
            m.q_post = qmul(qconj(qmul(m.q_pre, m.o.q)), qz(alpha))
        if self.foot is not None:
            self.lat = qrot(self.foot.q_post, (0.0, 1.0, 0.0))
            if self.ankle_sensor is not None:
                self.off = qrot(qconj(self.foot.q_post), self.ankle_sensor)

    def nav_turned(self, d: float, psi: float) -> None:
        """The foot's nav frame turned by ``d`` (hard-iron fit), the world heading is now ψ: the
        foot's nav → world yaw follows, the other sensors' nav frames did not move."""
        foot = self.foot
        assert foot is not None
        foot.q_pre = qmul(qz(-psi), qz(foot.eps))
        for m in self.mount_list:
            if m is not foot:
                m.eps -= d  # their nav frames did not move: q_pre stays

    def record_heel_off(self) -> None:
        """Before the first stride: the shank/thigh long axes (nav, horizontal) at heel-off."""
        for m in (self.shank, self.thigh):
            if m is not None:
                u = qrot(m.o.q, m.u_s)
                m.u_h0 = (u[0], u[1])

    def yaw_offsets_from_swing(self, psi_d: float) -> None:
        """First stride, no common magnetic nav frame: each leg sensor's nav yaw ε from the
        direction its long axis swung since heel-off (against ``psi_d``, the walking direction)."""
        for m in (self.shank, self.thigh):
            if m is None or m.u_h0 is None:
                continue
            u = qrot(m.o.q, m.u_s)
            du = (u[0] - m.u_h0[0], u[1] - m.u_h0[1])
            if math.hypot(*du) > SWING_AXIS_MIN:
                m.eps = psi_d - math.atan2(-du[1], -du[0])

    def set_long_axis(self, m: Mount, u: Vec3) -> None:
        """Tilt the segment's anatomical frame so that its z axis is ``u`` (sensor frame).

        Always from the alignment frame (a second calibration replaces the first tilt rather than
        adding to it, and a new heading keeps it)."""
        m.u_func = u
        m.q_post = qconj(qmul(m.q_pre, m.o.q0))
        ua = qrot(qconj(m.q_post), u)  # in the current anatomical frame
        # minimal rotation ẑ -> ua
        cx, cy, cz = -ua[1], ua[0], 0.0  # ẑ × ua
        w = 1.0 + ua[2]
        n = math.sqrt(w * w + cx * cx + cy * cy + cz * cz)
        if n < 1e-9:
            return
        m.q_post = qmul(m.q_post, (w / n, cx / n, cy / n, cz / n))
        m.u_s = u

    # ------------------------------------------------------------------ per sample
    def track_leg(
        self,
        readings: Mapping[str, ImuReading],
        t: float,
        dt: float,
        missing: int,
        rates: dict[str, Vec3] | None,
        foot_flat: bool,
    ) -> None:
        """Shank and thigh orientation steps (chain-compensated gravity while the foot is flat)."""
        flat = foot_flat and self.o_as is not None and not missing
        knee_acc = None
        for m in self.legs:
            r = readings.get(m.name)
            if r is not None:
                o = m.o
                if flat:
                    # foot flat: the ankle is fixed, so the shank's (and through the knee the
                    # thigh's) sensor acceleration is known from its rotation: remove it and
                    # correct the tilt against true gravity with the stance gain
                    prior, knee_acc = self._compensated(m, r, dt, knee_acc)
                    w = o.step(r, t, dt, self.beta_chain, prior_acc=prior)
                else:
                    w = o.step(r, t, dt, -1.0)
                    if missing:
                        o.rate_prev2 = None  # ω̇ must not span the gap
                m.acc_prev = None if missing else r.acc
                if rates is not None:
                    rates[m.name] = w

    def _compensated(
        self, m: Mount, r: ImuReading, dt: float, knee_acc: Vec3 | None
    ) -> tuple[Vec3 | None, Vec3 | None]:
        """Gravity seen by a shank/thigh sensor at the last sample while the foot is flat (rigid
        rotation about the fixed ankle; the thigh about the knee, whose acceleration the shank
        gives), in that sample's frame: where ``SegmentOrientation.step`` takes its gradient.

        Why the last sample: its ω̇ is the central difference of this and the one before,
        (ω_k − ω_k−2) / 2dt, with no lag and half the backward difference's error (dt²/6 ω⃛):
        at 100 Hz the backward one put up to 20° of error into the compensated gravity as the
        leg's rates turn at heel strike and heel-off, and the attitude ended each stance on it
        (0.3-0.7° of thigh tilt on noise-free straight walks). ``None``: no such sample (after a
        gap, the first ones); the step then corrects against this sample's reading as it is."""
        seg = m.o
        rp, r2, ap = seg.rate_prev, seg.rate_prev2, m.acc_prev
        if rp is None or r2 is None or ap is None:
            return None, knee_acc
        k = 0.5 / dt  # ω̇ at the last sample from this rate and the one before it
        dx = (r.gyr[0] - seg.bx - r2[0]) * k
        dy = (r.gyr[1] - seg.by - r2[1]) * k
        dz = (r.gyr[2] - seg.bz - r2[2]) * k
        gx, gy, gz = rp
        ax, ay, az = ap
        if m is self.shank:
            ga = rigid_acc(gx, gy, gz, dx, dy, dz, self.o_as)  # type: ignore[arg-type]
            acc = (ax + ga[0], ay + ga[1], az + ga[2])  # sensor acc = Γ(−o_as): remove it
            if self.ak_s is not None:
                gk = rigid_acc(gx, gy, gz, dx, dy, dz, self.ak_s)  # knee acceleration, shank frame
                knee_acc = qrot(seg.q, gk)  # to the shank's nav frame (seg.q: the last sample's)
            return acc, knee_acc
        if knee_acc is None or self.o_kt is None:
            return None, knee_acc
        d_eps = self.shank.eps - m.eps  # type: ignore[union-attr]
        if d_eps:  # shank nav -> thigh nav (they differ by a yaw without magnetometers)
            c, s_ = math.cos(d_eps), math.sin(d_eps)
            knee_acc = (c * knee_acc[0] - s_ * knee_acc[1], s_ * knee_acc[0] + c * knee_acc[1], knee_acc[2])
        w, x, y, z = seg.q
        kt = qrot((w, -x, -y, -z), knee_acc)  # -> thigh sensor frame (the last sample's, as the shank's)
        gk = rigid_acc(gx, gy, gz, dx, dy, dz, self.o_kt)
        return (ax - kt[0] + gk[0], ay - kt[1] + gk[1], az - kt[2] + gk[2]), knee_acc

    def feed_joints(
        self,
        readings: Mapping[str, ImuReading],
        missing: int,
        rates: dict[str, Vec3] | None,
    ) -> None:
        """Buffer one sample of the walking motion for the joint-centre solve (``joints.py``)."""
        jb = self.jbuf
        if jb is None:
            return
        if missing or rates is None or len(rates) != len(self.mounts):
            jb.clear()  # the solve needs contiguous samples
        else:
            rows: dict[str, tuple[float, ...]] = {}
            for name, m in self.mounts.items():
                seg = m.o
                q = qmul(m.q_pre, seg.q)
                ra, ab = readings[name].acc, seg.ab
                rows[name] = (*q, *rates[name], ra[0] - ab[0], ra[1] - ab[1], ra[2] - ab[2])
            if jb.push(rows):
                self._calibrate_joints()

    def _calibrate_joints(self) -> None:
        """Solve the ankle/knee joint centres from the buffered motion (see ``joints.py``)."""
        jb = self.jbuf
        if jb is None:
            return
        if jb.need < self.jneed_last:
            jb.need = self.jneed_last  # keep buffering for the refined solve
        else:
            self.jbuf = None
        foot, shank, thigh = self.foot, self.shank, self.thigh
        assert foot is not None and shank is not None
        info: dict[str, float] = {}
        try:
            qf, wf, af = jb.arrays("foot")
            qs, ws, as_ = jb.arrays("shank")
            o_af, o_as, res_a = solve_joint(qf, wf, af, qs, ws, as_, self.dt)
            info["ankle_residual"] = res_a
            # along the ankle's flexion axis the centre is unobservable: keep the configured
            # (lateral) component there, in both frames (the shank one shifted consistently)
            ja = hinge_axis(qf, wf, qs, ws)
            prior: np.ndarray = np.asarray(qrot(foot.q_post, self.cfg.ankle_offset_m))  # type: ignore[arg-type]
            shift = float((prior - o_af) @ ja)
            o_af = o_af + shift * ja
            jf = (float(ja[0]), float(ja[1]), float(ja[2]))
            jas = np.asarray(qrot(qconj(mean_quat(qs)), qrot(mean_quat(qf), jf)))  # same axis, shank frame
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
                lo, hi = SHANK_LENGTH_RANGE_M
                u = axis / length if lo < length < hi else None
            else:
                u = None
        except (np.linalg.LinAlgError, ValueError):
            return
        if not (np.all(np.isfinite(o_af)) and float(np.linalg.norm(o_af)) < ANKLE_OFFSET_MAX_M):
            return
        # ankle offset: foot sensor frame -> the foot's anatomical frame (what the pose rotates)
        self.off = qrot(qconj(foot.q_post), (float(o_af[0]), float(o_af[1]), float(o_af[2])))
        self.ankle_sensor = (float(o_af[0]), float(o_af[1]), float(o_af[2]))
        self.o_as = (float(o_as[0]), float(o_as[1]), float(o_as[2]))
        self.calibrated = True
        if thigh is not None:
            ak = o_ks - o_as
            self.ak_s = (float(ak[0]), float(ak[1]), float(ak[2]))
            self.o_kt = (float(o_kt[0]), float(o_kt[1]), float(o_kt[2]))
        if u is not None:
            self.set_long_axis(shank, (float(u[0]), float(u[1]), float(u[2])))
            if thigh is not None:
                # thigh: hip above the ankle while standing at alignment (no pelvis sensor)
                a0 = qrot(qmul(foot.q_pre, foot.o.q0), self.ankle_sensor)
                us0 = qrot(qmul(shank.q_pre, shank.o.q0), shank.u_func)  # type: ignore[arg-type]
                k0 = (a0[0] + self.l1 * us0[0], a0[1] + self.l1 * us0[1], a0[2] + self.l1 * us0[2])
                dx, dy = a0[0] - k0[0], a0[1] - k0[1]
                h2 = self.l2 * self.l2 - dx * dx - dy * dy
                if h2 > 0.0:
                    ut0 = (dx / self.l2, dy / self.l2, math.sqrt(h2) / self.l2)
                    ut = qrot(qconj(qmul(thigh.q_pre, thigh.o.q0)), ut0)
                    self.set_long_axis(thigh, ut)
        self.calibration = info
