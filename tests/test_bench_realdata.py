"""The real-data bench's converter and scoring (bench/realdata.py, bench/bench_realdata.py).

The converter must hand ``limbd process`` and the peer the very same float32 samples, through
limbd's own encoder; the scoring helpers must match and align what they claim to.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
from conftest import require_data, shared_path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import bench_realdata as br  # noqa: E402
import realdata  # noqa: E402

WALKS = shared_path("datasets", "real_foot_walks")


def test_stream_round_trip_is_bit_exact() -> None:
    """What the encoder writes, the decoder reads back as the same float32 values, at 200 Hz."""
    rng = np.random.default_rng(1)
    acc = np.add(rng.normal(0, 5, (300, 3)), (0.0, 0.0, 9.81)).astype(np.float32)
    gyr = rng.normal(0, 2, (300, 3)).astype(np.float32)
    rate, a, g = realdata.decode_stream(realdata.encode_stream(acc, gyr))
    assert rate == 200.0
    assert np.array_equal(a, acc.astype(np.float64))
    assert np.array_equal(g, gyr.astype(np.float64))


def test_align_sequences_skips_an_extra_stride() -> None:
    ref = [1.2, 1.3, 1.25, 1.3]
    est = [1.18, 0.3, 1.31, 1.22, 1.29]  # an extra short stride after the first
    assert br.align_sequences(est, ref) == [0, 2, 3, 4]


def test_rigid_rms_ignores_rotation_translation_and_mirror() -> None:
    pts = np.array([[0, 0], [1.2, 0.1], [2.3, 0.9], [2.8, 2.0], [2.0, 3.1]], float)
    c, s = math.cos(0.7), math.sin(0.7)
    moved = pts @ np.array([[c, s], [-s, c]]) + [4.0, -2.0]
    assert br.rigid_rms(moved, pts) < 1e-9
    assert br.rigid_rms(moved * [1, -1], pts) < 1e-9  # the Vicon frame is a mirror image
    bent = moved.copy()
    bent[0] += (0.1, 0.0)
    assert br.rigid_rms(bent, pts) > 0.01


def test_foot_config_is_foot_only_without_magnetometer(tmp_path: Path) -> None:
    from limbd.config import load_config

    p = tmp_path / "c.toml"
    p.write_text(br.foot_config(None, {"move_gyro": 0.4}))
    cfg = load_config(p)
    assert cfg.segments.worn() == {"foot": 1}
    assert cfg.estimator.use_magnetometer is False
    assert cfg.estimator.move_gyro == 0.4


def test_convert_cli_gives_a_file_limbd_process_reads(tmp_path: Path) -> None:
    require_data(WALKS / "vicon", "the real foot-IMU walks")
    out, truth = tmp_path / "v01.mtb", tmp_path / "v01.json"
    p = subprocess.run(
        [
            sys.executable,
            str(ROOT / "bench" / "realdata.py"),
            "convert",
            str(WALKS),
            "v01",
            str(out),
            "--truth",
            str(truth),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    cfg = tmp_path / "foot.toml"
    cfg.write_text(br.foot_config(None))
    summ = tmp_path / "s.json"
    p = subprocess.run(
        [sys.executable, "-m", "limbd", "process", str(out), "--config", str(cfg), "--summary", str(summ)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert p.returncode == 0, p.stderr
    s = json.loads(summ.read_text())
    t = json.loads(truth.read_text())
    tr = realdata.load_trial(WALKS, "v01")
    assert s["samples"] == tr.n
    assert t["count"] == 22 and len(t["strides"]) >= 20
    assert abs(s["n_strides"] - t["count"]) <= 2  # a real walk of 22 strides, not a crash or a stall


def test_convert_cli_bad_trial_is_a_usage_error(tmp_path: Path) -> None:
    p = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "realdata.py"), "convert", str(tmp_path), "v01", str(tmp_path / "x.mtb")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and p.stderr.count("\n") == 1
