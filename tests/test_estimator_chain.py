"""Kinematic chain geometry, joint angles, segment subsets, gaps, sample rates, message shapes."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from _walks import FIELD, G, walk
from _walks import run as run_walk

from limbd.estimator import EstimatorConfig, ImuReading, LimbEstimator
from limbd.estimator.quat import from_euler_zyx, qmul, qrot_inv

SEGS = ("thigh", "shank", "foot")


def _leg_stream(rate: float = 100.0, seconds: float = 6.0, segments=SEGS):
    """Foot still; shank and thigh swing about the knee/hip hinge (sensor misplaced)."""
    mounts = {s: from_euler_zyx(0.1 * i, -0.15 * i, 0.2 * i) for i, s in enumerate(SEGS)}  # sensor->segment
    n = int(seconds * rate)
    out = []
    for i in range(n):
        t = i / rate
        amp = 0.0 if t < 1.0 else 0.5
        u = t - 1.0
        ang = {"foot": 0.0, "shank": amp * math.sin(2 * u), "thigh": -0.6 * amp * math.sin(2 * u)}
        rate_y = {"foot": 0.0, "shank": amp * 2 * math.cos(2 * u), "thigh": -0.6 * amp * 2 * math.cos(2 * u)}
        row = {}
        for s in segments:
            q_seg = from_euler_zyx(0.0, ang[s], 0.0)
            q_s = qmul(q_seg, mounts[s])  # sensor -> world
            w_body = qrot_inv(mounts[s], (0.0, rate_y[s], 0.0))  # segment rate in the sensor frame
            row[s] = ImuReading(qrot_inv(q_s, (0.0, 0.0, G)), w_body, qrot_inv(q_s, tuple(FIELD)))
        out.append((t, row))
    return out


def test_segment_lengths_hold_every_sample() -> None:
    est = LimbEstimator(EstimatorConfig(forward="sensor_x"), SEGS, 100.0, 0.43, 0.52)
    n = 0
    for t, row in _leg_stream():
        p = est.update(t, row).pose
        if p is None:
            continue
        n += 1
        assert math.dist(p.knee, p.ankle) == pytest.approx(0.43, abs=1e-9)
        assert math.dist(p.hip, p.knee) == pytest.approx(0.52, abs=1e-9)
        # ankle = foot sensor + R_foot · configured offset (foot flat and still here)
        assert math.dist(p.ankle, p.foot_position) == pytest.approx(0.07, abs=1e-6)
    assert n > 400


def test_knee_angle_follows_the_segments() -> None:
    est = LimbEstimator(EstimatorConfig(forward="sensor_x"), SEGS, 100.0)
    worst = 0.0
    for t, row in _leg_stream():
        p = est.update(t, row).pose
        if p is None or t < 1.5:
            continue
        amp = 0.5
        true_knee = math.degrees(1.6 * amp * math.sin(2 * (t - 1.0)))
        hip_flex = p.angles_deg[0]
        worst = max(worst, abs(p.angles_deg[1] - true_knee))
        assert hip_flex is not None
    assert worst < 4.0


@pytest.mark.parametrize(
    ("segments", "has"),
    [
        (("foot",), {"ankle"}),
        (("shank", "foot"), {"ankle", "knee"}),
        (("thigh", "shank", "foot"), {"ankle", "knee", "hip"}),
        (("thigh", "shank"), set()),
        (("shank",), set()),
    ],
)
def test_any_subset_of_segments(segments, has) -> None:
    est = LimbEstimator(EstimatorConfig(), segments, 100.0)
    last = None
    for t, row in _leg_stream(segments=segments, seconds=3.0):
        last = est.update(t, row).pose or last
    assert last is not None
    msg = last.to_message()
    assert set(msg["segments"]) == set(segments)
    got = {k for k, v in msg["joints"].items() if v is not None}
    assert got == has
    assert ("foot" in msg) == ("foot" in segments)  # absent, not null, without a foot sensor
    assert ("knee_flexion" in msg["angles_deg"]) == ({"thigh", "shank"} <= set(segments))


def test_gaps_are_bridged_and_flagged() -> None:
    t, acc, gyr, mag, _pos, _ = walk(n_strides=6)
    poses, strides = run_walk(t, acc, gyr, mag, missing_every=37, missing_n=3)
    flagged = [p for p in poses if p.missing]
    assert flagged and all(p.missing == 3 for p in flagged)
    for p in poses:
        assert all(math.isfinite(v) for v in p.foot_position + p.foot_velocity)
        assert all(math.isfinite(v) for v in p.segments["foot"])
    assert len(strides) == 6
    assert sum(s.length_m for s in strides) == pytest.approx(7.2, rel=0.03)


def test_long_gap_does_not_blow_up() -> None:
    t, acc, gyr, mag, _pos, _ = walk(n_strides=6)
    poses, _strides = run_walk(t, acc, gyr, mag, missing_every=400, missing_n=150)  # 1.5 s gaps
    assert all(math.isfinite(v) for p in poses for v in p.foot_position)
    assert max(abs(v) for p in poses for v in p.foot_position) < 20.0


@pytest.mark.parametrize("rate", [10.0, 512.0])
def test_extreme_rates_run(rate: float) -> None:
    t, acc, gyr, mag, _pos, _ = walk(rate=rate, n_strides=5, swing=0.7, stance=0.7)
    poses, strides = run_walk(t, acc, gyr, mag)
    assert poses and all(math.isfinite(v) for p in poses for v in p.foot_position)
    assert len(strides) == 5
    tol = 0.25 if rate < 20 else 0.01  # 7 samples per swing at 10 Hz: integration error
    assert np.mean([s.length_m for s in strides]) == pytest.approx(1.2, abs=tol)


def test_message_shapes() -> None:
    t, acc, gyr, mag, _pos, _ = walk(n_strides=2)
    poses, strides = run_walk(t, acc, gyr, mag)
    m = poses[-1].to_message()
    assert set(m) == {
        "t",
        "seq",
        "stamp_ns",
        "segments",
        "foot",
        "joints",
        "angles_deg",
        "phase",
        "stance",
        "stride",
        "missing",
        "mag_used",
        "frame_provisional",
        "joints_calibrated",
    }
    assert set(m["foot"]) == {"position", "velocity"} and len(m["foot"]["position"]) == 3
    # a foot-only walk: what needs the shank or thigh is absent (omitted, not null)
    assert set(m["joints"]) == {"ankle"}
    assert m["angles_deg"] == {}
    assert m["phase"] in ("heel_strike", "foot_flat", "heel_off", "swing")
    assert len(m["segments"]["foot"]["q"]) == 4 and m["stamp_ns"] == round(m["t"] * 1e9)
    s = strides[-1].to_message()
    assert set(s) == {
        "index",
        "t_start",
        "t_end",
        "length_m",
        "length_3d_m",
        "height_change_m",
        "duration_s",
        "speed_mps",
        "phases_s",
        "start",
        "end",
        "clearance_m",
        "valid",
        "reason",
    }
    assert set(s["phases_s"]) == {"heel_strike", "foot_flat", "heel_off", "swing"}
    assert sum(s["phases_s"].values()) == pytest.approx(s["duration_s"], abs=1e-9)
    assert s["speed_mps"] == pytest.approx(s["length_m"] / s["duration_s"])
    import json

    json.dumps(m)
    json.dumps(s)


def test_phases_cycle_in_order() -> None:
    t, acc, gyr, mag, _pos, _ = walk(n_strides=4)
    poses, _ = run_walk(t, acc, gyr, mag)
    seq = [p.phase for p in poses]
    compact = [seq[0]] + [b for a, b in itertools.pairwise(seq) if a != b]
    assert compact[:5] == ["foot_flat", "heel_off", "swing", "heel_strike", "foot_flat"]


def test_config_validation_names_the_key() -> None:
    with pytest.raises(ValueError, match="lambda_acc"):
        EstimatorConfig(lambda_acc=-1.0)
    with pytest.raises(ValueError, match="window_n"):
        EstimatorConfig(window_n=0)
    with pytest.raises(ValueError, match="forward"):
        EstimatorConfig(forward="north")
    with pytest.raises(ValueError, match="ankle_offset_m"):
        EstimatorConfig(ankle_offset_m=(0.0, 1.0))


def test_deterministic() -> None:
    t, acc, gyr, mag, _pos, _ = walk(n_strides=3)
    a = [p.to_message() for p in run_walk(t, acc, gyr, mag)[0]]
    b = [p.to_message() for p in run_walk(t, acc, gyr, mag)[0]]
    assert a == b


def test_realign_at_a_later_standstill() -> None:
    """realign() re-levels and re-estimates the gyro bias at the next standstill."""
    t, acc, gyr, _mag, _pos, _ = walk(n_strides=3, stand=2.0)
    gyr_b = gyr + np.array([0.0, 0.0, 0.02])  # a bias that appears after the alignment
    i_mid = len(t) // 2
    gyr_b[:i_mid] = gyr[:i_mid]
    est = LimbEstimator(EstimatorConfig(bias_still_s=600.0), ["foot"], 100.0)  # no automatic re-estimate
    realigned = False
    for i in range(len(t)):
        if i == len(t) - 150 and not realigned:  # in the final standstill
            est.realign()
            realigned = True
        est.update(float(t[i]), {"foot": ImuReading(tuple(acc[i]), tuple(gyr_b[i]), None)})
    assert est._foot.bz == pytest.approx(0.02, abs=0.003)
    assert est.state == "tracking"
    est2 = LimbEstimator(EstimatorConfig(bias_still_s=600.0), ["foot"], 100.0)
    for i in range(len(t)):
        est2.update(float(t[i]), {"foot": ImuReading(tuple(acc[i]), tuple(gyr_b[i]), None)})
    assert abs(est2._foot.bz) < 0.005  # without realign() the new bias stays unnoticed


def test_estimator_table_loads_through_limbd_config() -> None:
    from limbd.config import config_from_dict

    cfg = config_from_dict({"estimator": {"lambda_acc": 0.001, "window_m": 7, "ankle_offset_m": [-0.05, 0.0, 0.01]}})
    assert cfg.estimator.lambda_acc == 0.001 and cfg.estimator.window_m == 7
    assert tuple(cfg.estimator.ankle_offset_m) == (-0.05, 0.0, 0.01)
