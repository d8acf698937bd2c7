"""The stride builder: a confirmed stance onset closes the stride that began at the previous one.

A stride runs from one stance onset of the foot to the next (``t_start``, ``t_end``), or from
heel-off when the stance before it was a standstill (longer than ``max_foot_flat_s``). It carries
its start and end positions (world frame), the four gait phases (heel strike, foot flat, heel-off,
swing: from the stance detector and the gait-phase detector, clamped into order), the swing's
clearance and the validity verdict (``validity.py``): an invalid stride is still built and
published, but never defines the world frame.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from limbd.estimator.quat import Vec3
from limbd.estimator.types import Stride
from limbd.estimator.validity import StrideValidity

if TYPE_CHECKING:
    from limbd.estimator.frame import WorldFrame
    from limbd.estimator.phase import GaitPhaseDetector
    from limbd.estimator.stance import StanceDetector
    from limbd.estimator.strapdown import FootTrajectory


class StrideBuilder:
    """Turns stance onsets into ``Stride`` records (see the module docstring)."""

    __slots__ = ("frame", "gait", "index", "max_foot_flat_s", "stance", "t_onset", "traj", "validity")

    def __init__(
        self,
        max_foot_flat_s: float,
        validity: StrideValidity,
        stance: StanceDetector,
        gait: GaitPhaseDetector,
        traj: FootTrajectory,
        frame: WorldFrame,
    ) -> None:
        self.max_foot_flat_s = max_foot_flat_s  # a longer stance is a standstill
        self.validity = validity  # the stride in progress
        self.stance = stance
        self.gait = gait
        self.traj = traj
        self.frame = frame
        self.index = 0  # the next stride's index
        self.t_onset = 0.0  # onset of the current/last stance

    def start(self, t: float, in_stance: bool) -> None:
        """At alignment (time ``t``): a stride may start at once if the foot already stands."""
        self.traj.has_stance = in_stance
        self.t_onset = t

    def onset(self, t: float, p_before: Vec3 | None) -> Stride | None:
        """A new stance was confirmed at sample time ``t`` (back-dated onset: the detector's);
        ``p_before``: the position before this sample's zero-velocity update."""
        traj = self.traj
        kf = traj.kf
        onset = self.stance.onset
        end = (kf.px, kf.py, kf.pz)
        stride = None
        if traj.has_stance:
            start = traj.p_stance
            t_start = self.t_onset
            t_ho = traj.t_ho
            if t_ho - t_start > self.max_foot_flat_s:
                t_start = t_ho  # after a standstill the stride starts when the foot leaves
            length = math.hypot(end[0] - start[0], end[1] - start[1])
            reason = self.validity.verdict(onset - t_ho, length, onset - t_start)
            if not reason and self.stance.missed:  # the detector saw the foot move past a stance
                reason = "stance_missed"
            frame = self.frame
            if not reason:  # an invalid stride must not define the world frame
                frame.stride(start, end)
            gait = self.gait
            t_sw = gait.t_sw if gait.t_sw is not None else onset
            t_hs = gait.t_hs if gait.t_hs is not None else onset
            t_sw = min(max(t_sw, t_ho), onset)
            t_hs = min(max(t_hs, t_sw), onset)
            phases = (onset - t_hs, t_ho - t_start, t_sw - t_ho, t_hs - t_sw)
            clearance = traj.clearance(start, end, p_before, t)
            stride = Stride(
                index=self.index,
                t_start=t_start,
                t_end=onset,
                start=frame.to_world(start),
                end=frame.to_world(end),
                phases_s=phases,
                clearance_m=clearance,
                valid=not reason,
                reason=reason,
            )
            self.index += 1
        else:
            self.validity.restart()
        traj.has_stance = True
        self.t_onset = onset
        traj.swing_buf.clear()
        return stride
