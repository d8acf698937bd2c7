"""Pose assembly: segment frames, the chain's joint positions and the joint angles of one sample.

Why a component of its own: it only reads the others' state (orientations and mountings, the
foot trajectory, the world frame, the phase and stance detectors) and is skipped when nobody
reads the pose (``update(build_pose=False)``; ``LimbEstimator.last_pose`` builds it later from
the same state). Scalar code, ~30 % of an update, so the references it reads are bound once.

Angles (degrees): hip flexion = the thigh long axis' inclination in the sagittal plane of the
thigh (+ forward); knee flexion = the angle from the thigh's to the shank's long axis about the
thigh's lateral axis; ankle dorsiflexion = the angle between the shank's and the foot's x axes
about the lateral axis. Positions: ankle = foot sensor + the calibrated offset, knee = ankle +
L1·shank axis, hip = knee + L2·thigh axis (world frame).
"""

from __future__ import annotations

import math
from operator import attrgetter
from typing import TYPE_CHECKING

from limbd.estimator.quat import Quat
from limbd.estimator.types import LimbPose

if TYPE_CHECKING:
    from limbd.estimator.chain import KinematicChain
    from limbd.estimator.frame import WorldFrame
    from limbd.estimator.phase import GaitPhaseDetector
    from limbd.estimator.stance import StanceDetector
    from limbd.estimator.strapdown import FootTrajectory
    from limbd.estimator.strides import StrideBuilder

_RAD2DEG = 180.0 / math.pi
# below this horizontal length of the thigh's x axis (the thigh horizontal, sideways) its
# sagittal plane is undefined: no hip angle
_HORIZONTAL_MIN = 1e-9
_MAG_USED = attrgetter("mag_used")


class PoseAssembler:
    """Builds the ``LimbPose`` of the current state (see the module docstring)."""

    __slots__ = (
        "chain",
        "foot",
        "frame",
        "gait",
        "kf",
        "l1",
        "l2",
        "mounts",
        "names",
        "orients",
        "shank",
        "stance",
        "strides",
        "thigh",
    )

    def __init__(
        self,
        chain: KinematicChain,
        traj: FootTrajectory,
        frame: WorldFrame,
        gait: GaitPhaseDetector,
        stance: StanceDetector,
        strides: StrideBuilder,
        names: tuple[str, ...],
    ) -> None:
        self.chain = chain
        self.mounts = tuple((m, m.o) for m in chain.mount_list)
        self.orients = tuple(m.o for m in chain.mount_list)
        self.kf = traj.kf
        # fixed for the estimator's life: bound once (the pose is built for every sample)
        self.foot, self.shank, self.thigh = chain.foot, chain.shank, chain.thigh
        self.l1, self.l2 = chain.l1, chain.l2
        self.frame = frame
        self.gait = gait
        self.stance = stance
        self.strides = strides
        self.names = names

    def build(self, t: float, missing: int, stamp_ns: int | None, seq: int) -> LimbPose:
        """The pose at sample time ``t`` with sequence number ``seq``."""
        segments: dict[str, Quat] = {}
        for m, o in self.mounts:
            # q_pre is a pure z rotation (c, 0, 0, s): its product costs 8 multiplications
            c, s_ = m.q_pre[0], m.q_pre[3]
            bw, bx, by, bz = o.q
            tw, tx, ty, tz = c * bw - s_ * bz, c * bx - s_ * by, c * by + s_ * bx, c * bz + s_ * bw
            cw, cx, cy, cz = m.q_post
            w = tw * cw - tx * cx - ty * cy - tz * cz
            x = tw * cx + tx * cw + ty * cz - tz * cy
            y = tw * cy - tx * cz + ty * cw + tz * cx
            z = tw * cz + tx * cy - ty * cx + tz * cw
            q = (w, x, y, z) if w >= 0.0 else (-w, -x, -y, -z)
            m.w = q
            segments[m.name] = q
        ankle = knee = hip = fp = fv = None
        foot = self.foot
        if foot is not None:
            kf = self.kf
            fr = self.frame
            cw_, sw_ = fr.cw, fr.sw
            px, py, vx, vy = kf.px, kf.py, kf.vx, kf.vy
            fp = (cw_ * px + sw_ * py, cw_ * py - sw_ * px, kf.pz)
            fv = (cw_ * vx + sw_ * vy, cw_ * vy - sw_ * vx, kf.vz)
            w, x, y, z = foot.w
            xf0, xf1, xf2 = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)
            yf0, yf1, yf2 = 2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)
            zf0, zf1, zf2 = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)
            ox, oy, oz = self.chain.off
            ankle = (
                fp[0] + xf0 * ox + yf0 * oy + zf0 * oz,
                fp[1] + xf1 * ox + yf1 * oy + zf1 * oz,
                fp[2] + xf2 * ox + yf2 * oy + zf2 * oz,
            )
        hf = kn = ad = None
        sh, th = self.shank, self.thigh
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
            if hn > _HORIZONTAL_MIN:
                hf = -_RAD2DEG * math.atan2((zt0 * xt0 + zt1 * xt1) / hn, zt2)
            if sh is not None:
                kn = _RAD2DEG * math.atan2(xt0 * zs0 + xt1 * zs1 + xt2 * zs2, zt0 * zs0 + zt1 * zs1 + zt2 * zs2)
        with_foot = foot is not None
        return LimbPose(
            t,
            seq,
            round(t * 1e9) if stamp_ns is None else stamp_ns,
            segments,
            fp,
            fv,
            (ankle, knee, hip),
            (hf, kn, ad),
            self.gait.phase if with_foot else None,
            self.stance.stance if with_foot else False,
            self.strides.index,
            missing,
            list(map(_MAG_USED, self.orients)),
            self.frame.provisional,
            self.names,
            self.chain.calibrated,
        )
