"""Load the gaitmap example recording (foot IMUs + mocap stride truth) for the benchmarks/tests.

Kept out of ``limbd.estimator`` on purpose: the estimator never touches files.
Units on return: acc m/s², gyr **rad/s** (the CSV has deg/s), t in s; stride lengths in m.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

RATE_HZ = 204.8


@dataclass
class GaitmapFoot:
    side: str
    rate_hz: float
    acc: np.ndarray  # (N, 3) m/s²
    gyr: np.ndarray  # (N, 3) rad/s
    strides: list[dict]  # s_id, start, end (samples), t_start, t_end (s), length_m (mocap heel)


def _load_multiheader(path: Path) -> tuple[np.ndarray, dict[tuple[str, str], np.ndarray]]:
    with open(path) as f:
        r = csv.reader(f)
        h1 = next(r)
        h2 = next(r)
    a = np.genfromtxt(path, delimiter=",", skip_header=2)
    return a[:, 0], {(h1[i], h2[i]): a[:, i] for i in range(1, len(h1))}


def load_gaitmap(root: str | Path, side: str = "left") -> GaitmapFoot:
    """The ``imu_sample.csv`` foot of one side with mocap stride lengths from ``position_sample.csv``."""
    root = Path(root)
    sensor = f"{side}_sensor"
    _, c = _load_multiheader(root / "imu_sample.csv")
    acc = np.stack([c[(sensor, "acc_" + a)] for a in "xyz"], 1)
    gyr = np.deg2rad(np.stack([c[(sensor, "gyr_" + a)] for a in "xyz"], 1))
    ev = np.genfromtxt(
        root / "stride_events_sample.csv", delimiter=",", names=True, dtype=None, encoding=None
    )
    pos = np.genfromtxt(root / "position_sample.csv", delimiter=",", skip_header=1, dtype=None, encoding=None)
    lengths: dict[int, float] = {}
    for sid in {int(r[1]) for r in pos if r[0] == sensor}:
        rows = [r for r in pos if r[0] == sensor and int(r[1]) == sid]
        rows.sort(key=lambda r: int(r[2]))
        lengths[sid] = math.hypot(rows[-1][3] - rows[0][3], rows[-1][4] - rows[0][4])
    strides = []
    for r in ev:
        if r["foot"] != side:
            continue
        sid = int(r["s_id"])
        if sid not in lengths:
            continue
        strides.append(
            {
                "s_id": sid,
                "start": int(r["start"]),
                "end": int(r["end"]),
                "t_start": float(r["start"]) / RATE_HZ,
                "t_end": float(r["end"]) / RATE_HZ,
                "length_m": lengths[sid],
            }
        )
    strides.sort(key=lambda s: s["start"])
    return GaitmapFoot(side, RATE_HZ, acc, gyr, strides)
