"""Host-side raw calibration: eqs. 12–13 and their inverse."""

from __future__ import annotations

import numpy as np
import pytest

from limbd.xbus.calibration import ADC_CENTRE, RawCalibration, raw_temperature, raw_to_si, si_to_raw


def test_defaults_centre_is_zero() -> None:
    acc, gyr, mag, temp = raw_to_si([int(ADC_CENTRE)] * 9 + [25 * 256])
    assert np.allclose(acc, 0) and np.allclose(gyr, 0) and np.allclose(mag, 0) and temp == 25.0


def test_raw_temperature_sign() -> None:
    assert raw_temperature(0xE6F0) == -25.0625
    assert raw_temperature(0x1900) == 25.0
    assert np.allclose(raw_temperature(np.array([0xE6F0, 0x1900])), [-25.0625, 25.0])


def test_equation_k_inverse() -> None:
    cal = RawCalibration(
        acc_gain=(600.0, 610.0, 620.0),
        acc_misalignment=((1.0, 0.01, -0.02), (0.005, 1.0, 0.01), (0.01, -0.01, 1.0)),
        acc_bias=(32000.0, 33000.0, 32500.0),
    )
    u = np.array([33000, 32000, 38500], float)
    k = np.diag([600.0, 610.0, 620.0]) @ np.array(cal.acc_misalignment)
    expect = np.linalg.solve(k, u - np.array(cal.acc_bias))
    acc, _, _, _ = raw_to_si([*u.astype(int), 32768, 32768, 32768, 32768, 32768, 32768, 0], cal)
    assert np.allclose(acc, expect)


@pytest.mark.parametrize("seed", range(5))
def test_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    gain, bias = tuple(rng.uniform(1400, 1600, 3)), tuple(rng.uniform(32000, 33500, 3))
    cal = RawCalibration(gyr_gain=gain, mag_bias=bias)
    acc, gyr, mag = rng.uniform(-20, 20, 3), rng.uniform(-5, 5, 3), rng.uniform(-1, 1, 3)
    raw = si_to_raw(acc, gyr, mag, 31.25, cal)
    assert len(raw) == 10 and all(0 <= x <= 0xFFFF for x in raw)
    a2, g2, m2, t2 = raw_to_si(raw, cal)
    assert np.allclose(a2, acc, atol=1 / 600) and np.allclose(g2, gyr, atol=1 / 1400)
    assert np.allclose(m2, mag, atol=1 / 20000) and t2 == 31.25
    batch = raw_to_si(np.array([raw, raw]), cal)
    assert batch[0].shape == (2, 3) and np.allclose(batch[0][1], a2)


def test_clipping() -> None:
    raw = si_to_raw((1e6, -1e6, 0), (0, 0, 0), (0, 0, 0), -200)
    assert raw[0] == 0xFFFF and raw[1] == 0 and raw_temperature(raw[9]) == -128.0
