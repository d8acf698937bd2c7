"""Gait phases from the peaks of the foot's sagittal angular rate (paper §III-C), causal, O(1).

Heel-off ends at the push-off peak (toes down, + rate), heel strike starts at the foot-slap peak
that follows the swing's (negative) peak. A peak is confirmed once the rate has fallen to half of
it: the label lags by that (~30-60 ms), the phase durations do not (they use the peak times).
Foot-flat comes from the stance detector (``stance.py``): ``stance_began`` / ``stance_ended``.
"""

from __future__ import annotations

HEEL_STRIKE, FOOT_FLAT, HEEL_OFF, SWING = "heel_strike", "foot_flat", "heel_off", "swing"


class GaitPhaseDetector:
    """The phase of the foot between stances, and the swing / heel-strike start times."""

    __slots__ = ("_neg", "_pk_t", "_pk_v", "phase", "t_hs", "t_sw", "threshold")

    def __init__(self, threshold: float) -> None:
        self.threshold = threshold  # rad/s on the sagittal rate (``phase_gyro_threshold``)
        self.phase = FOOT_FLAT
        self._pk_v = 0.0  # running peak of the sagittal rate
        self._pk_t = 0.0
        self._neg = False  # the swing's negative peak has been seen
        self.t_sw: float | None = None  # swing start (push-off peak) of the swing in progress
        self.t_hs: float | None = None  # heel-strike start (foot-slap peak)

    def stance_began(self) -> None:
        """A stance was confirmed (or resumed after a glitch)."""
        self.phase = FOOT_FLAT

    def stance_ended(self) -> None:
        """The foot left the ground: heel-off begins."""
        self.phase = HEEL_OFF
        self.t_sw = None
        self.t_hs = None
        self._pk_v = 0.0
        self._neg = False

    def update(self, t: float, wl: float) -> None:
        """One sample out of stance; ``wl`` = sagittal rate (foot lateral axis, + = toes down)."""
        thr = self.threshold
        ph = self.phase
        if wl > self._pk_v:
            self._pk_v = wl
            self._pk_t = t
        if ph == HEEL_OFF:
            if (self._pk_v > thr and wl < 0.5 * self._pk_v) or wl < -thr:
                self.phase = SWING
                self.t_sw = self._pk_t if self._pk_v > 0.0 else t
                self._pk_v = 0.0
                self._neg = wl < -thr
        elif ph == SWING:
            if wl < -thr:
                self._neg = True
                self._pk_v = 0.0
            elif self._neg and self._pk_v > thr and wl < 0.5 * self._pk_v:
                self.phase = HEEL_STRIKE
                self.t_hs = self._pk_t
        elif ph == HEEL_STRIKE and wl < -thr:  # another swing-like rotation (stairs)
            self.phase = SWING
            self.t_hs = None
            self._pk_v = 0.0
