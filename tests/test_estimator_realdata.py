"""Real data against its own truth: the push-off re-integration reaches back far enough.

Vicon trial v02 of ``<shared>/datasets/real_foot_walks`` (one foot IMU, 200 Hz, no magnetometer;
skipped, saying so, without the shared data). Truth: stance positions of the Vicon marker (speed
below 0.2 m/s, out above 0.5 m/s, median-filtered against marker glitches), stride length = the
horizontal distance between consecutive stance positions.

The defect: at heel-off the foot rolls about its toes for 50-150 ms while the trailing stance
windows still say "stance", and each of those samples' ZUPT pins the sensor's real forward
velocity to zero. The look-back re-integration undoes them, but its buffer held 2 windows + 4
samples (120 ms at 200 Hz): a longer roll was not undone at all, and every stride came out short
(v02: −5.65 % distance, gaitmap's offline RtsKalman −2.6 % on the same samples).
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from conftest import require_data, shared_path

from limbd.estimator import EstimatorConfig, ImuReading, LimbEstimator

REPO = Path(__file__).resolve().parents[1]
WALKS = shared_path("datasets", "real_foot_walks")


def _truth_distance(gt: np.ndarray, ts: np.ndarray) -> float:
    from scipy.signal import medfilt

    g = np.stack([medfilt(gt[:, j], 9) for j in range(3)], axis=1)
    speed = medfilt(np.linalg.norm(np.gradient(g, ts, axis=0), axis=1), 9)
    stances, inside, s0 = [], False, 0
    for j, v in enumerate(speed):
        if not inside and v < 0.2:
            inside, s0 = True, j
        elif inside and v > 0.5:
            inside = False
            stances.append((s0, j))
    if inside:
        stances.append((s0, len(speed)))
    pos = [np.median(g[a:b, :2], axis=0) for a, b in stances if b - a >= 8]
    steps = [float(np.linalg.norm(q - p)) for p, q in itertools.pairwise(pos)]
    return sum(s for s in steps if s > 0.2)


def test_real_walk_strides_are_not_shortened_by_the_heel_off_roll() -> None:
    require_data(WALKS / "vicon", "the Vicon trials")
    files = sorted((WALKS / "vicon").glob("*.mat"))
    assert len(files) == 56, f"{WALKS / 'vicon'}: {len(files)} trials, the dataset has 56"
    sio = pytest.importorskip("scipy.io")
    d = sio.loadmat(str(files[1]))  # v02
    imu = d["imu"].astype(np.float32)
    truth = _truth_distance(d["gt"], d["ts"][0])
    est = LimbEstimator(EstimatorConfig(use_magnetometer=False), ("foot",), 200.0)
    strides = []
    for i, row in enumerate(imu.tolist()):
        out = est.update(i / 200.0, {"foot": ImuReading(tuple(row[:3]), tuple(row[3:]), None)}, build_pose=False)
        if out.stride is not None and out.stride.valid:
            strides.append(out.stride)
    err = 100.0 * (sum(s.length_m for s in strides) - truth) / truth
    assert len(strides) == 21  # the author's manual count
    assert -4.0 < err < 0.0  # before: -5.65 %; gaitmap RtsKalman (offline): -2.6 %
