"""Our scalar Madgwick step against the independent ``ahrs`` implementation (test oracle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from limbd.estimator.madgwick import madgwick_imu, madgwick_marg

ahrs = pytest.importorskip("ahrs")
from ahrs.filters import Madgwick  # noqa: E402


def _random_state(rng: np.random.Generator):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    gyr = rng.normal(scale=3.0, size=3)
    acc = rng.normal(scale=4.0, size=3) + np.array([0.0, 0.0, 9.81])
    mag = rng.normal(size=3)
    return q, gyr, acc, mag


@pytest.mark.parametrize("beta", [0.033, 0.041, 0.5])
def test_single_steps_match_ahrs(beta: float) -> None:
    rng = np.random.default_rng(7)
    f = Madgwick(frequency=100.0, gain=beta)  # NB: without gain=, per-sample updateMARG uses 0.033
    worst = 0.0
    for _ in range(500):
        q, gyr, acc, mag = _random_state(rng)
        ref_m = np.asarray(f.updateMARG(q.copy(), gyr, acc, mag, dt=0.01), dtype=float)
        ref_i = np.asarray(f.updateIMU(q.copy(), gyr, acc, dt=0.01), dtype=float)
        ours_m = madgwick_marg(tuple(q), *gyr, *acc, *mag, beta, 0.01)
        ours_i = madgwick_imu(tuple(q), *gyr, *acc, beta, 0.01)
        worst = max(worst, np.abs(ref_m - ours_m).max(), np.abs(ref_i - ours_i).max())
    assert worst <= 1e-12


def test_long_sequence_matches_ahrs() -> None:
    """2000 chained steps of a smoothly rotating sensor: errors must not accumulate."""
    f = Madgwick(frequency=200.0, gain=0.041)
    q_ref = np.array([1.0, 0.0, 0.0, 0.0])
    q_ours = (1.0, 0.0, 0.0, 0.0)
    worst = 0.0
    for k in range(2000):
        t = k / 200.0
        gyr = np.array([0.5 * math.sin(t), 0.3 * math.cos(2 * t), 0.2 + 0.1 * math.sin(3 * t)])
        acc = np.array([0.3 * math.sin(t), 0.2, 9.8])
        mag = np.array([0.4, 0.1 * math.cos(t), -0.8])
        q_ref = np.asarray(f.updateMARG(q_ref, gyr, acc, mag, dt=1 / 200.0), dtype=float)
        q_ours = madgwick_marg(q_ours, *gyr, *acc, *mag, 0.041, 1 / 200.0)
        worst = max(worst, float(np.abs(q_ref - q_ours).max()))
    assert worst <= 1e-12


def test_deliberate_difference_zero_rate_still_corrects() -> None:
    """ahrs returns q unchanged when ‖gyr‖ = 0; we still apply the gravity correction."""
    f = Madgwick(frequency=100.0, gain=0.1)
    q = np.array([math.cos(0.1), math.sin(0.1), 0.0, 0.0])  # tilted 11.5° about x
    acc = np.array([0.0, 0.0, 9.81])
    ref = np.asarray(f.updateIMU(q.copy(), np.zeros(3), acc, dt=0.01), dtype=float)
    assert np.allclose(ref, q)  # ahrs: no correction at all
    ours = madgwick_imu(tuple(q), 0.0, 0.0, 0.0, *acc, 0.1, 0.01)
    assert abs(ours[1]) < abs(q[1])  # we move towards level


def test_zero_gain_is_pure_gyro_integration() -> None:
    q = madgwick_imu((1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 1.0, 5.0, 0.0, 5.0, 0.0, 0.01)
    assert q[3] == pytest.approx(0.005, rel=1e-4)
    assert q[1] == q[2] == 0.0
