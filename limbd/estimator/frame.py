"""The world frame of the messages: nav rotated about z so that world x is the walking direction.

World = Rz(−ψ) nav (the foot's nav frame), origin = the foot sensor at alignment. ψ is the foot
sensor's x heading at alignment until the walking direction is known; with ``forward =
"first_stride"`` the first stride gives it (poses carry ``frame_provisional`` until then, and
the first swing's own displacement is followed as soon as it is 10 cm long), and it is averaged
over the first ``forward_strides`` strides while they go the same way. With ``forward =
"sensor_x"`` ψ stays the foot sensor's heading.

Every heading change re-derives the segments' mounting rotations (``KinematicChain.reframe``):
each segment's anatomical frame coincides with the world frame at the alignment standstill.
"""

from __future__ import annotations

import math

from limbd.estimator.chain import KinematicChain
from limbd.estimator.config import EstimatorConfig
from limbd.estimator.quat import Quat, Vec3, qcol_x, yaw_of
from limbd.frozen import Frozen

# m: a first "stride" shorter than this does not define the walking direction (the next one does):
# a weight shift or shuffle moves the foot by cm, and over 0.3 m a few mm of lateral error are
# already ~1°. Real first steps can be shorter (truth strides of the real set: 0.22 m in the
# clean walk v22, 0.15 m in the crawl v56), so this is a floor for the direction, not for a stride
STRIDE_MIN_M = 0.3
# deg: a stride that turns more than this from the average so far ends the averaging: straight
# strides scatter by a few degrees in direction, a turn shows as tens of degrees per stride
FORWARD_TURN_MAX_DEG = 15.0
# the foot sensor's x axis must have this horizontal part (cos of its pitch) to give a heading:
# an x axis within 17° of the vertical (a sensor worn upright on its x axis) gives none, ψ = 0
HEADING_MIN_HORIZONTAL = 0.3


class FrameConfig(Frozen):
    """The world frame's settings (the ``[estimator]`` keys of the same names)."""

    forward: str
    forward_strides: int

    @classmethod
    def of(cls, config: EstimatorConfig) -> FrameConfig:
        """The world-frame slice of an ``EstimatorConfig``."""
        return cls(config.forward, config.forward_strides)


class WorldFrame:
    """ψ (world = Rz(−ψ) nav) and how it is found from the first strides."""

    __slots__ = (
        "cfg",
        "chain",
        "cw",
        "first_stride_done",
        "fwd",
        "fwd_live",
        "fwd_n",
        "mag_nav",
        "provisional",
        "psi",
        "sw",
    )

    def __init__(self, config: FrameConfig, chain: KinematicChain) -> None:
        self.cfg = config
        self.chain = chain
        self.psi = 0.0
        self.cw = 1.0  # cos ψ
        self.sw = 0.0  # sin ψ
        self.provisional = True  # the walking direction is not known yet
        self.mag_nav = False  # every sensor's nav frame is magnetic (the same for all)
        self.first_stride_done = False
        self.fwd = (1.0, 0.0)  # sum of the first strides' displacements (nav)
        self.fwd_n = 0
        self.fwd_live = False  # provisional forward follows the first swing

    def set_heading(self, psi: float) -> None:
        """World = Rz(−ψ) nav; re-derives every segment's mounting rotation."""
        self.psi = psi
        self.cw = math.cos(psi)
        self.sw = math.sin(psi)
        self.chain.reframe(psi)

    def initial_heading(self, q: Quat) -> float:
        """ψ at alignment from the reference sensor's attitude ``q``: its x heading."""
        cx = qcol_x(q)
        if math.hypot(cx[0], cx[1]) < HEADING_MIN_HORIZONTAL:
            return 0.0
        return yaw_of(q)

    def aligned(self, with_foot: bool) -> None:
        """Tracking starts: provisional until the first stride (when a foot gives strides)."""
        self.provisional = with_foot and self.cfg.forward == "first_stride"
        self.fwd_live = self.provisional and not self.first_stride_done

    def follow_swing(self, dx: float, dy: float) -> None:
        """First swing: the foot sensor's x axis may point 20° off the walking direction
        (misplacement); the swing's own displacement is a better provisional forward."""
        self.set_heading(math.atan2(dy, dx))

    def stride(self, start: Vec3, end: Vec3) -> None:
        """A valid stride (nav frame): the first defines the forward, the next refine it."""
        if not self.first_stride_done:
            self._first_stride(start, end)
        elif self.provisional:
            self._refine_forward(start, end)

    def _first_stride(self, start: Vec3, end: Vec3) -> None:
        dx, dy = end[0] - start[0], end[1] - start[1]
        if math.hypot(dx, dy) < STRIDE_MIN_M:
            return  # a shuffle, not a stride: wait for a real one
        self.first_stride_done = True
        self.fwd_live = False
        psi_d = math.atan2(dy, dx)
        if not self.mag_nav:
            self.chain.yaw_offsets_from_swing(psi_d)
        psi = psi_d if self.cfg.forward == "first_stride" else self.psi
        self.set_heading(psi)
        self.fwd = (dx, dy)
        self.fwd_n = 1
        self.provisional = self.cfg.forward == "first_stride" and self.cfg.forward_strides > 1

    def _refine_forward(self, start: Vec3, end: Vec3) -> None:
        """Average the walking direction over the first ``forward_strides`` strides (a short first
        step's few-mm lateral error would otherwise tilt the whole world frame), as long as they
        go the same way; then the frame is final."""
        dx, dy = end[0] - start[0], end[1] - start[1]
        fx, fy = self.fwd
        ang = abs(math.remainder(math.atan2(dy, dx) - math.atan2(fy, fx), 2 * math.pi))
        if math.hypot(dx, dy) < STRIDE_MIN_M or ang > math.radians(FORWARD_TURN_MAX_DEG):
            self.provisional = False  # turning or shuffling: keep what we have
            return
        self.fwd = (fx + dx, fy + dy)
        self.fwd_n += 1
        self.set_heading(math.atan2(fy + dy, fx + dx))
        if self.fwd_n >= self.cfg.forward_strides:
            self.provisional = False

    def rotate_nav(self, d: float) -> None:
        """The foot's nav frame turned (nav' = Rz(−d) nav): keep the world frame where it is."""
        cd, sd = math.cos(d), math.sin(d)
        f = self.fwd
        self.fwd = (cd * f[0] + sd * f[1], -sd * f[0] + cd * f[1])
        self.psi -= d
        self.cw, self.sw = math.cos(self.psi), math.sin(self.psi)

    def to_world(self, p: Vec3) -> Vec3:
        c, s = self.cw, self.sw
        return (c * p[0] + s * p[1], -s * p[0] + c * p[1], p[2])
