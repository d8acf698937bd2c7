"""``GaitPhaseDetector`` alone: the phase sequence and the peak times of a sagittal-rate swing."""

from __future__ import annotations

import math

from limbd.estimator.phase import FOOT_FLAT, HEEL_OFF, HEEL_STRIKE, SWING, GaitPhaseDetector


def _swing_rate(t: float) -> float:
    """Push-off peak +3 rad/s at 0.1 s, swing's negative peak −4 at 0.35 s, foot slap +2 at 0.6 s."""
    return 3.0 * math.exp(-(((t - 0.1) / 0.05) ** 2)) - 4.0 * math.exp(-(((t - 0.35) / 0.08) ** 2)) + 2.0 * math.exp(
        -(((t - 0.6) / 0.04) ** 2)
    )


def test_one_swing_gives_heel_off_swing_heel_strike_with_the_peak_times() -> None:
    d = GaitPhaseDetector(threshold=0.6)
    assert d.phase == FOOT_FLAT
    d.stance_ended()
    seen = [d.phase]
    for i in range(80):
        t = i / 100.0
        d.update(t, _swing_rate(t))
        if d.phase != seen[-1]:
            seen.append(d.phase)
    assert seen == [HEEL_OFF, SWING, HEEL_STRIKE]
    assert d.t_sw is not None and abs(d.t_sw - 0.1) < 0.011  # the push-off peak's time, not the lag
    assert d.t_hs is not None and abs(d.t_hs - 0.6) < 0.011
    d.stance_began()
    assert d.phase == FOOT_FLAT


def test_a_rate_below_the_threshold_does_not_advance_the_phase() -> None:
    d = GaitPhaseDetector(threshold=0.6)
    d.stance_ended()
    for i in range(80):
        d.update(i / 100.0, 0.1 * _swing_rate(i / 100.0))  # peaks 0.3 / -0.4 / 0.2 rad/s
    assert d.phase == HEEL_OFF and d.t_sw is None and d.t_hs is None


def test_a_second_swing_like_rotation_reopens_the_swing() -> None:
    """Stairs: after the foot slap another negative rotation is a swing again, no heel strike."""
    d = GaitPhaseDetector(threshold=0.6)
    d.stance_ended()
    for i in range(80):
        d.update(i / 100.0, _swing_rate(i / 100.0))
    assert d.phase == HEEL_STRIKE
    d.update(0.9, -1.0)
    assert d.phase == SWING and d.t_hs is None
