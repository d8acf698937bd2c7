"""Stride validity: what makes a stride untrustworthy, collected while it happens, judged at its end.

Why a verdict at all: on real running the stance detector misses most stances, and the strapdown
then integrates through two or more strides (or drifts for seconds) and ends a "stride" of up to
88 m. Such a stride is still published and recorded (a subscriber may want to see it), but with
``valid = False`` and a reason, and it is never counted in a distance or a stride count.

Reasons, checked in this order (``limbd.estimator.types.STRIDE_REASONS``):

* ``gap``: more than ``GAP_TOLERATED_S`` of samples lost while the foot moved;
* ``saturated``: foot samples clipped at the sensor's range, and the navigation filter's
  covariance, inflated by what they may have lost (``navfilter.clip_variance``) and narrowed by
  the landing's zero-velocity update, leaves the stride unsure beyond ``STRIDE_TOL_M``;
* ``stance_missed``: the foot moved longer than ``max_swing_s`` (two swings and the stance
  between), or the velocity the filter had left when the next stance was confirmed was unlikely
  against its own covariance (``LANDING_NIS_MAX``);
* ``implausible_length``: faster than ``max_speed_mps`` over the stride's duration.
"""

from __future__ import annotations

import math
from typing import Any

from limbd.estimator.navfilter import PEAK_RATE
from limbd.frozen import Frozen

# a sample at or above this fraction of the sensor's full scale is taken as clipped (the MTx
# reports its range's last codes, not the exact limit, after its on-board calibration)
SAT_FRACTION = 0.995
# samples lost while the foot moves that a stride survives: the gap is bridged by a straight line
# of acceleration; in swing |a| changes by ~30 m/s² within 50 ms, so beyond ~30 ms (3 samples at
# 100 Hz) the hole alone is worth ½·Δa·t² ≈ 1.4 cm
GAP_TOLERATED_S = 0.03
# rad/s²: how fast a foot's rate can rise beyond the range it just reached: the swing's peak is
# smooth. Measured on the 22 real running trials' unclipped samples at 200 Hz (per-axis first
# differences): where the rate nears their plateau (7-9 rad/s) at most 1566 (99.9th percentile
# 1164); anywhere, heel strikes included, at most 2384 (99.9th percentile 855)
PEAK_ANG_ACC = 2000.0
# m: how far a counted stride may be off before it is no measurement (the bench's "off by
# > 15 cm", a tenth of a running stride): a stride whose clipped samples may leave more is invalid
STRIDE_TOL_M = 0.15
GRAVITY = 9.81

# The velocity the filter has left when the next stance is confirmed is its own error: against
# its covariance (the normalised innovation squared, χ² with 3 degrees of freedom) a swing from
# rest to rest leaves a likely one, a stance the detector missed (two swings integrated as one,
# the drift of a second swing unmodelled) an unlikely one. 21.1: χ²₃ at 1 − 1e-4
LANDING_NIS_MAX = 21.1


class ValidityConfig(Frozen):
    """The validity checks' settings (the ``[estimator]`` keys of the same names)."""

    acc_range: float  # m/s², accelerometer full scale (MTx ±50, datasheet)
    gyro_range_dps: float  # °/s, gyro full scale (MTx ±1200, datasheet)
    max_swing_s: float  # s, longest time the foot may move between two stances
    max_speed_mps: float  # m/s, a stride faster than this is not a gait

    @classmethod
    def of(cls, config: Any) -> ValidityConfig:
        """The fields of this config taken from an ``EstimatorConfig`` (or anything with them)."""
        return cls(config.acc_range, config.gyro_range_dps, config.max_swing_s, config.max_speed_mps)


class StrideValidity:
    """Collects, per stride, what would make it untrustworthy; ``verdict()`` judges and restarts."""

    __slots__ = (
        "_acc_sat",
        "_cfg",
        "_clip_k",
        "_clip_max",
        "_clip_rad",
        "_dt",
        "_gap_s",
        "_gyr_sat",
        "land_nis",
    )

    def __init__(self, config: ValidityConfig, dt: float) -> None:
        self._cfg = config
        self._dt = dt
        self._acc_sat = SAT_FRACTION * config.acc_range
        self._gyr_sat = SAT_FRACTION * math.radians(config.gyro_range_dps)
        # rad/s: the most a clipped gyro sample may exceed the range by
        self._clip_max = max(0.0, PEAK_RATE - math.radians(config.gyro_range_dps))
        self._clip_k = 0  # the current clipped run's length (samples)
        self.restart()

    def restart(self) -> None:
        """A new stride begins (at a stance onset)."""
        self._gap_s = 0.0  # s of samples lost while the foot moved
        self._clip_rad = 0.0  # rad: what the stride's clipped gyro samples may have lost
        self.land_nis = 0.0  # how unlikely the filter found the velocity it had left at the landing (χ², 3 dof)

    def acc_clipped(self, acc: tuple[float, float, float]) -> bool:
        """Is this (raw, sensor-frame) accelerometer sample clipped? (Its unknown Δv is the
        filter's to weigh, ``navfilter.clip_variance``: the landing's update sees the velocity it
        made and moves the position linearly, so it invalidates no stride by itself.)"""
        s = self._acc_sat
        return bool(abs(acc[0]) >= s or abs(acc[1]) >= s or abs(acc[2]) >= s)

    def gyro_clipped(self, gyr: tuple[float, float, float]) -> float:
        """What this (raw) foot gyro sample may have lost (rad; 0: not clipped), added to the
        stride's. The k-th sample of a clipped run may exceed the range by at most
        ``PEAK_ANG_ACC`` × its time since the run began (and never by more than ``PEAK_RATE`` −
        range): a short plateau loses little, whatever the range."""
        s = self._gyr_sat
        if abs(gyr[0]) >= s or abs(gyr[1]) >= s or abs(gyr[2]) >= s:
            self._clip_k += 1
            dt = self._dt
            loss = min(PEAK_ANG_ACC * self._clip_k * dt, self._clip_max) * dt
            self._clip_rad += loss
            return loss
        self._clip_k = 0
        return 0.0

    def clip_error_m(self, moved_s: float) -> float:
        """What the stride's clipped gyro samples may leave in its length after the landing's
        update (m). The update recovers an attitude error linearly (the velocity it makes is seen
        at the landing, navfilter's inflated covariance moves the position): what it cannot is
        the second order, ½θ² of the displacement gravity makes over the swing, g·T²/2, for θ the
        rotation the clipped samples may have lost (each at most ``PEAK_RATE`` − range)."""
        th = self._clip_rad
        return 0.5 * th * th * 0.5 * GRAVITY * moved_s * moved_s

    def lost(self, seconds: float) -> None:
        """Samples lost (bridged) while the foot moved."""
        self._gap_s += seconds

    def verdict(self, moved_s: float, length_m: float, duration_s: float) -> str:
        """The reason the stride just ended is invalid ("" = valid); starts the next stride.

        ``moved_s``: heel-off to the new stance; ``duration_s``: the stride's own duration.
        """
        c = self._cfg
        if self._gap_s > GAP_TOLERATED_S:
            reason = "gap"
        elif self.clip_error_m(moved_s) > STRIDE_TOL_M:
            reason = "saturated"
        elif moved_s > c.max_swing_s or self.land_nis > LANDING_NIS_MAX:
            reason = "stance_missed"
        elif length_m > c.max_speed_mps * max(duration_s, self._dt):
            reason = "implausible_length"
        else:
            reason = ""
        self.restart()
        return reason
