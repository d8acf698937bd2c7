"""Host-side calibration of raw MTx data (reference §5.2, eqs. 12–13): s = K⁻¹ (u − b), K = G·A.

Why on the host: in raw mode (0x4000) the device sends 16-bit ADC counts, e.g. to keep the
firmware's filtering out of the way or to save bandwidth (20 bytes per sensor instead of 36).
Only the *linear* part of Xsens' calibration can be reproduced from the per-device certificate
(gains in bits per unit, offsets in bits, alignment matrix); the firmware's calibrated mode also
models temperature and g-sensitivity and is more accurate (§5.2).

``K`` per sensor = ``diag(gain) @ misalignment``: gain in ADC bits per SI unit, misalignment rows
= the sensitive-axis directions (identity for a perfect sensor), bias in bits.

Defaults (DERIVED, not from a certificate): a 16-bit ADC centred at 32768 spanning the MTx
full scales — acc ±50 m/s² → 32768/50 ≈ 655.36 bits/(m/s²); gyr ±1200 °/s = ±20.944 rad/s →
≈ 1564.5 bits/(rad/s); mag ±1.5 a.u. (±750 mG for a ~500 mG earth field) → ≈ 21845.3 bits/a.u.
Use the certificate values of the actual sensors for real measurements.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

ADC_CENTRE = 32768.0
DEFAULT_ACC_GAIN = 32768.0 / 50.0
DEFAULT_GYR_GAIN = 32768.0 / math.radians(1200.0)
DEFAULT_MAG_GAIN = 32768.0 / 1.5

_I3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


def _k(gain: Sequence[float], misalignment: Sequence[Sequence[float]]) -> np.ndarray:
    return np.diag(np.asarray(gain, dtype=float)) @ np.asarray(misalignment, dtype=float)


@dataclass(frozen=True)
class RawCalibration:
    """Linear calibration of one MTx (acc, gyr, mag), see the module docstring for units/defaults."""

    acc_gain: Vec3 = (DEFAULT_ACC_GAIN,) * 3
    acc_misalignment: Mat3 = _I3
    acc_bias: Vec3 = (ADC_CENTRE,) * 3
    gyr_gain: Vec3 = (DEFAULT_GYR_GAIN,) * 3
    gyr_misalignment: Mat3 = _I3
    gyr_bias: Vec3 = (ADC_CENTRE,) * 3
    mag_gain: Vec3 = (DEFAULT_MAG_GAIN,) * 3
    mag_misalignment: Mat3 = _I3
    mag_bias: Vec3 = (ADC_CENTRE,) * 3
    _k: np.ndarray = field(init=False, repr=False, compare=False)
    _kinv: np.ndarray = field(init=False, repr=False, compare=False)
    _b: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # block-diagonal 9x9 K so that one matrix product handles all three sensors
        k = np.zeros((9, 9))
        k[0:3, 0:3] = _k(self.acc_gain, self.acc_misalignment)
        k[3:6, 3:6] = _k(self.gyr_gain, self.gyr_misalignment)
        k[6:9, 6:9] = _k(self.mag_gain, self.mag_misalignment)
        kinv = np.linalg.inv(k)  # LinAlgError for a singular calibration: a bad certificate
        b = np.concatenate([self.acc_bias, self.gyr_bias, self.mag_bias]).astype(float)
        object.__setattr__(self, "_k", k)
        object.__setattr__(self, "_kinv", kinv)
        object.__setattr__(self, "_b", b)


def raw_temperature(word: int | np.ndarray) -> float | np.ndarray:
    """Raw temperature word → °C: 16-bit two's complement / 256 (0xE6F0 → −25.0625)."""
    if isinstance(word, np.ndarray):
        wa = word.astype(np.int64) & 0xFFFF
        return np.where(wa >= 0x8000, wa - 0x10000, wa) / 256.0
    w = int(word) & 0xFFFF
    return (w - 0x10000 if w >= 0x8000 else w) / 256.0


def raw_to_si(
    raw10: Sequence[int] | np.ndarray, calib: RawCalibration | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float | np.ndarray]:
    """``(acc m/s², gyr rad/s, mag a.u., temp °C)`` from the 10 raw words of one sample.

    ``raw10`` may also be an ``(N, 10)`` array: then acc/gyr/mag are ``(N, 3)`` arrays and temp
    ``(N,)``. For one sample acc/gyr/mag are ``(3,)`` arrays and temp a float.
    """
    c = calib or _DEFAULT
    u = np.asarray(raw10)
    if u.shape[-1] != 10:
        raise ValueError(f"raw data needs 10 words per sample, got shape {u.shape}")
    s = (u[..., :9].astype(float) - c._b) @ c._kinv.T
    temp = raw_temperature(u[..., 9]) if u.ndim > 1 else raw_temperature(int(u[9]))
    return s[..., 0:3], s[..., 3:6], s[..., 6:9], temp


def si_to_raw(
    acc: Sequence[float], gyr: Sequence[float], mag: Sequence[float], temp: float,
    calib: RawCalibration | None = None,
) -> tuple[int, ...]:
    """Inverse of ``raw_to_si`` for one sample (the emulator's ADC): u = K s + b, rounded and
    clipped to 0..65535; the temperature word is round(temp·256) as 16-bit two's complement."""
    c = calib or _DEFAULT
    s = np.concatenate([np.asarray(acc, float), np.asarray(gyr, float), np.asarray(mag, float)])
    u = np.clip(np.rint(c._k @ s + c._b), 0, 0xFFFF).astype(int)
    t = max(-0x8000, min(0x7FFF, round(temp * 256.0))) & 0xFFFF
    return (*(int(x) for x in u), t)


_DEFAULT = RawCalibration()
