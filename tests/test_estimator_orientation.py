"""SegmentOrientation on its own: gravity held, a constant gyro bias learnt, the field gated.

Expected values come from the physics of a still sensor and the documented bias-merging rule
(weights n / (n + w0)), not from running the component.
"""

from __future__ import annotations

import math

import pytest

from limbd.estimator.config import EstimatorConfig
from limbd.estimator.orientation import (
    OrientationConfig,
    SegmentOrientation,
    acc_bias_along_gravity,
    to_prior_frame,
)
from limbd.estimator.quat import qexp, qrot, qrot_inv, yaw_of
from limbd.estimator.types import ImuReading

G = 9.81
RATE = 100.0
DT = 1.0 / RATE


def _tilted_gravity(roll_deg: float, pitch_deg: float) -> tuple[float, float, float]:
    """A still sensor's specific force (sensor frame) for R = Ry(pitch) Rx(roll)."""
    r, p = math.radians(roll_deg), math.radians(pitch_deg)
    return (-G * math.sin(p), G * math.cos(p) * math.sin(r), G * math.cos(p) * math.cos(r))


def _aligned(acc: tuple[float, float, float], cfg: OrientationConfig | None = None) -> SegmentOrientation:
    o = SegmentOrientation("foot", cfg or OrientationConfig.of(EstimatorConfig(), with_foot=True), RATE)
    o.align(acc, (0.0, 0.0, 0.0), None, 50, 0.0)
    o.inv_g = 1.0 / G
    return o


def test_acc_bias_along_gravity_is_norm_minus_g_along_the_reading() -> None:
    assert acc_bias_along_gravity((0.0, 0.0, 9.91), G) == pytest.approx((0.0, 0.0, 0.1))
    b = acc_bias_along_gravity((3.0, 0.0, 4.0), 4.9)  # ‖a‖ = 5: 0.1 too much, along (0.6, 0, 0.8)
    assert b == pytest.approx((0.06, 0.0, 0.08))
    assert acc_bias_along_gravity((0.0, 0.0, 9.91), 0.0) == (0.0, 0.0, 0.0)  # unknown g: nothing


def test_a_still_tilted_sensor_keeps_gravity_where_it_is() -> None:
    acc = _tilted_gravity(10.0, -15.0)
    o = _aligned(acc)
    for i in range(1000):
        o.step(ImuReading(acc, (0.0, 0.0, 0.0), None), (i + 1) * DT, DT, 0.1)
    up = qrot_inv(o.q, (0.0, 0.0, 1.0))  # world up in the sensor frame = the gravity direction
    # the normalised gradient step has the size β·dt however small the error: the attitude
    # dithers within that (1e-3 rad) around gravity, it does not walk away
    err = math.acos(min(1.0, sum(u * a / G for u, a in zip(up, acc, strict=True))))
    assert err < 0.1 * DT


def test_a_wrong_tilt_converges_to_gravity_at_the_gain() -> None:
    """Gradient descent moves the quaternion toward gravity at |q̇| = β, i.e. the attitude at 2β
    rad/s (|q̇| = ω/2): a 5° error at β = 0.1 shrinks by 0.2 rad/s, and is gone after 3 s."""
    acc = (0.0, 0.0, G)
    o = _aligned(acc)
    e = math.radians(5.0)
    o.q = (math.cos(e / 2), math.sin(e / 2), 0.0, 0.0)  # 5° of roll
    for i in range(300):
        o.step(ImuReading(acc, (0.0, 0.0, 0.0), None), (i + 1) * DT, DT, 0.1)
    up = qrot(o.q, (0.0, 0.0, 1.0))
    assert math.degrees(math.acos(min(1.0, up[2]))) < 0.05
    # after 0.2 s it was still tilted by 5° − 2β · 0.2 s = 2.71° (the gain limits the rate)
    o.q = (math.cos(e / 2), math.sin(e / 2), 0.0, 0.0)
    for i in range(20):
        o.step(ImuReading(acc, (0.0, 0.0, 0.0), None), (i + 1) * DT, DT, 0.1)
    up = qrot(o.q, (0.0, 0.0, 1.0))
    assert math.degrees(math.acos(min(1.0, up[2]))) == pytest.approx(5.0 - math.degrees(2 * 0.1 * 0.2), abs=0.05)


def test_to_prior_frame_is_the_rotation_over_the_interval() -> None:
    """A world-fixed vector v_k in the frame of sample k is R(θ) v_k in the frame of k−1, with θ
    the interval's rotation vector (q_k = q_k−1 ⊗ exp(θ)): compared with the quaternion rotation."""
    theta = (0.03, -0.08, 0.05)  # 0.1 rad: a 10 rad/s swing at 100 Hz
    v = (0.3, -9.5, 2.0)
    assert to_prior_frame(*theta, *v) == pytest.approx(qrot(qexp(*theta), v), abs=1e-9)
    assert to_prior_frame(0.0, 0.0, 0.0, *v) == v


def test_a_turning_sensor_fed_exact_gravity_is_not_a_sample_behind() -> None:
    """A sensor pitching at a constant 1.5 rad/s (a shank rolling over the flat foot) with its
    exact gravity reading at every sample: the attitude stays on gravity within the gain's
    dither (2β·dt = 0.06° at β = 0.05). A gradient taken at the last sample's attitude against
    this sample's reading would settle one interval's rotation behind, ω·dt = 0.86°."""
    w, beta = 1.5, 0.05
    o = _aligned((0.0, 0.0, G))
    worst = 0.0
    for i in range(1, 201):  # 2 s: the sensor turns by 172°, gravity sweeps through its frame
        a = w * i * DT
        acc = (-G * math.sin(a), 0.0, G * math.cos(a))  # Rᵀ g for R = Ry(a)
        o.step(ImuReading(acc, (0.0, w, 0.0), None), i * DT, DT, beta)
        up = qrot_inv(o.q, (0.0, 0.0, 1.0))
        cos = sum(u * c / G for u, c in zip(up, acc, strict=True))
        if i > 50:  # after any start-up transient
            worst = max(worst, math.degrees(math.acos(min(1.0, cos))))
    assert worst < 0.1, worst


def test_a_constant_gyro_bias_is_learnt_while_still() -> None:
    """A bias that appears after alignment (0.02 rad/s about z): each ``bias_still_s`` of stillness
    merges the run's mean with the alignment's estimate (weight 50 samples) as n / (n + 50).
    Without the re-estimate the heading drifts by b·T; with it only by the residual."""
    b = 0.02
    acc = (0.0, 0.0, G)
    n_s = 1000  # 10 s still
    o = _aligned(acc)
    frozen = _aligned(acc, OrientationConfig.of(EstimatorConfig(bias_still_s=600.0), with_foot=True))
    for i in range(n_s):
        r = ImuReading(acc, (0.0, 0.0, b), None)
        o.step(r, (i + 1) * DT, DT, 0.1)
        frozen.step(r, (i + 1) * DT, DT, 0.1)
    w0 = 50.0 * math.exp(-DT / 300.0)  # the run starts one sample after the alignment
    assert o.bz == pytest.approx(b * n_s / (n_s + w0), rel=1e-6)
    assert o.bx == 0.0 and o.by == 0.0
    assert frozen.bz == 0.0
    assert yaw_of(frozen.q) == pytest.approx(b * n_s * DT, rel=1e-3)  # 0.2 rad: gravity cannot see yaw
    assert abs(yaw_of(o.q)) < 0.3 * b * n_s * DT


def test_motion_stops_the_bias_estimate() -> None:
    """A rate above bias_gyro_max is motion, not bias: nothing is learnt from it."""
    acc = (0.0, 0.0, G)
    o = _aligned(acc)
    for i in range(300):
        o.step(ImuReading(acc, (0.0, 0.0, 0.2), None), (i + 1) * DT, DT, 0.1)
    assert o.bz == 0.0


def _mag_aligned() -> tuple[SegmentOrientation, tuple[float, float, float], tuple[float, float, float]]:
    acc = (0.0, 0.0, G)
    field = (0.5, 0.0, -0.3)  # north and down, sensor = nav at heading 0
    o = SegmentOrientation("foot", OrientationConfig.of(EstimatorConfig(mag_every=1), with_foot=True), RATE)
    assert o.align(acc, (0.0, 0.0, 0.0), field, 50, 0.0)
    o.inv_g = 1.0 / G
    o.mag_nav = True
    return o, acc, field


def test_the_field_is_used_when_it_agrees_and_rejected_when_disturbed() -> None:
    o, acc, field = _mag_aligned()
    o.step(ImuReading(acc, (0.0, 0.0, 0.0), field), DT, DT, 0.1)
    assert o.mag_used
    strong = tuple(1.3 * v for v in field)  # norm +30 % > mag_norm_tol 15 %
    o.step(ImuReading(acc, (0.0, 0.0, 0.0), strong), 2 * DT, DT, 0.1)  # type: ignore[arg-type]
    assert not o.mag_used
    c, s = math.cos(math.radians(20.0)), math.sin(math.radians(20.0))
    turned = (c * field[0], -s * field[0], field[2])  # same norm and dip, heading 20° off (> 5°)
    o.step(ImuReading(acc, (0.0, 0.0, 0.0), turned), 3 * DT, DT, 0.1)
    assert not o.mag_used
    o.step(ImuReading(acc, (0.0, 0.0, 0.0), field), 4 * DT, DT, 0.0)  # gain 0 (swing): no correction
    assert not o.mag_used


def test_the_pre_fit_gate_keeps_the_field_only_near_the_alignment_heading() -> None:
    o, acc, field = _mag_aligned()
    o.prefit_turn = math.radians(30.0)
    o.step(ImuReading(acc, (0.0, 0.0, 0.0), field), DT, DT, 0.1)
    assert o.mag_used and o.hi_ok
    a = math.radians(40.0)  # turn the sensor by 40°: the field turns the other way in its frame
    o.q = (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))
    c, s = math.cos(a), math.sin(a)
    fs = (c * field[0], -s * field[0], field[2])
    o.hi_ok = False
    o.step(ImuReading(acc, (0.0, 0.0, 0.0), fs), 2 * DT, DT, 0.1)
    assert o.hi_ok and not o.mag_used  # a point for the fit, but not a heading
