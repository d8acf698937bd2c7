"""Alignment that real standstills pass, and strides that never lie (issue 12, items 4 and 5).

Real data: the development set in ``<shared>/datasets/real_foot_walks`` (its README): one foot
IMU at 200 Hz, no magnetometer. Those tests skip, saying so, when the shared data is missing.
Synthetic: the walker of ``test_estimator_synthetic`` with the faults put in by hand.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from _walks import run as run_walk
from _walks import walk
from conftest import require_data, shared_path
from msgspec.structs import replace

from limbd.estimator import EstimatorConfig, ImuReading, LimbEstimator

REPO = Path(__file__).resolve().parents[1]
WALKS = shared_path("datasets", "real_foot_walks")
# the dataset author's manual stride counts (README), for the trials used here
MANUAL = {14: 34, 18: 15, 19: 10, 54: 16}
REAL = EstimatorConfig(use_magnetometer=False)


def _vicon(i: int) -> tuple[np.ndarray, np.ndarray]:
    require_data(WALKS / "vicon", "the Vicon trials")
    files = sorted((WALKS / "vicon").glob("*.mat"))
    assert len(files) == 56, f"{WALKS / 'vicon'}: {len(files)} trials, the dataset has 56"
    sio = pytest.importorskip("scipy.io")
    imu = sio.loadmat(str(files[i - 1]))["imu"].astype(np.float32)  # float32, as an Xbus stream carries
    return imu[:, :3], imu[:, 3:]


def _run(acc: np.ndarray, gyr: np.ndarray, rate: float = 200.0, config: EstimatorConfig = REAL):
    est = LimbEstimator(config, ("foot",), rate)
    strides = []
    for i, (a, g) in enumerate(zip(acc.tolist(), gyr.tolist(), strict=True)):
        out = est.update(i / rate, {"foot": ImuReading(tuple(a), tuple(g), None)}, build_pose=False)
        if out.stride is not None:
            strides.append(out.stride)
    return est, strides


@pytest.mark.parametrize("trial", sorted(MANUAL))
def test_real_standstill_with_a_wandering_accelerometer_aligns(trial: int) -> None:
    """v14/v18/v19/v54 stand still by their gyro for 0.7-1.3 s at the start while the
    accelerometer wanders by 0.4-0.9 m/s²; the old 0.4 m/s² gate aligned them only after the walk
    (0-1 strides)."""
    acc, gyr = _vicon(trial)
    est, strides = _run(acc, gyr)
    assert est.aligned and est.t_aligned is not None and est.t_aligned < 1.5
    valid = [s for s in strides if s.valid]
    assert abs(len(valid) - MANUAL[trial]) <= 1
    assert all(s.length_m < 2.0 for s in valid)  # no runaway among them (real strides: 0.1-1.6 m)


def test_synthetic_standstill_with_a_wandering_accelerometer_aligns() -> None:
    t, acc, gyr, mag, _pos, _ = walk(n_strides=4, stand=1.0)
    acc = acc.copy()
    still = t < 1.0
    # weight shifts: 1 m/s² peak to peak along the sensor's x while the gyro says still
    acc[still, 0] += 0.5 * np.sin(2 * np.pi * 3.0 * t[still])
    poses, strides = run_walk(t, acc, gyr, mag)
    assert poses and poses[0].t < 1.0
    assert len(strides) == 4 and all(s.valid for s in strides)


def test_a_foot_that_never_stands_still_never_aligns() -> None:
    t = np.arange(0.0, 12.0, 0.01)
    est = LimbEstimator(EstimatorConfig(), ("foot",), 100.0)
    for ti in t:
        w = 0.5 + 0.4 * math.sin(3.0 * ti)  # always turning
        est.update(float(ti), {"foot": ImuReading((0.0, 0.0, 9.81), (0.0, 0.0, w), None)})
    assert not est.aligned and est.t_aligned is None and est.state == "aligning"


def _spinning_recording(seconds: float = 12.0, rate: float = 100.0) -> SimpleNamespace:
    """Three sensors turning all the time (never still by their gyro), as ``write_mtb`` takes it."""
    n = int(seconds * rate)
    t = np.arange(n) / rate
    yaw = 0.8 * t
    acc = np.tile([0.0, 0.0, 9.81], (n, 1))
    gyr = np.tile([0.0, 0.0, 0.8], (n, 1))
    mag = np.stack([np.cos(yaw) * 0.5, -np.sin(yaw) * 0.5, np.full(n, -0.8)], axis=1)
    q = np.stack([np.cos(yaw / 2), np.zeros(n), np.zeros(n), np.sin(yaw / 2)], axis=1)
    segs = ("thigh", "shank", "foot")
    return SimpleNamespace(
        rate_hz=rate, n=n, acc=dict.fromkeys(segs, acc), gyr=dict.fromkeys(segs, gyr),
        mag=dict.fromkeys(segs, mag), q_sensor=dict.fromkeys(segs, q),
    )


def test_process_says_on_stderr_when_a_recording_never_aligns(tmp_path: Path) -> None:
    from limbd.sim.mtb import write_mtb

    src = tmp_path / "spinning.mtb"
    write_mtb(_spinning_recording(), src)  # type: ignore[arg-type]
    summary = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "limbd", "process", str(src), "--summary", str(summary)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if "never aligned" in ln]
    assert len(lines) == 1 and str(src) in lines[0]
    s = json.loads(summary.read_text())
    assert s["aligned"] is False and s["t_aligned_s"] is None and s["n_strides"] == 0
    assert s["samples"] == 1200


def test_process_reports_alignment_of_a_good_recording() -> None:
    r = subprocess.run([sys.executable, "-m", "limbd", "process", str(REPO / "fixtures" / "straight.mtb")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "never aligned" not in r.stderr
    s = json.loads(r.stdout)
    assert s["aligned"] is True and 0.4 < s["t_aligned_s"] < 1.0
    assert s["n_strides_invalid"] == 0 and s["n_strides"] == 20


# ---------------------------------------------------------------------- stride validity
def test_a_missed_stance_is_published_invalid() -> None:
    """The detector is blinded through one stance (a gyro wobble there): the two swings become
    one 'stride' of twice the length; it is flagged, and not counted by its consumers."""
    t, acc, gyr, mag, _pos, _ends = walk(n_strides=8, stand=2.0)
    gyr = gyr.copy()
    k = 4  # blind the stance that starts stride k
    t0 = 2.0 + k * 1.2
    blind = (t >= t0 - 0.05) & (t < t0 + 0.65)
    gyr[blind, 0] += 3.0 * np.sin(2 * np.pi * 7.0 * t[blind])  # rolls about x: no pitch, no motion
    _poses, strides = run_walk(t, acc, gyr, mag)
    bad = [s for s in strides if not s.valid]
    assert len(bad) == 1 and bad[0].reason == "stance_missed"
    assert bad[0].length_m > 2.0  # the two strides
    good = [s for s in strides if s.valid]
    assert len(good) == 6 and all(abs(s.length_m - 1.2) < 0.05 for s in good)


def test_a_clipped_gyro_makes_the_stride_invalid() -> None:
    t, acc, gyr, mag, _pos, _ = walk(n_strides=4)
    # the walker's swing pitch rate peaks at ~6 rad/s: a 300 °/s sensor clips it
    cfg = EstimatorConfig(gyro_range_dps=300.0)
    assert np.abs(gyr).max() > math.radians(300.0)
    _poses, strides = run_walk(t, acc, np.clip(gyr, -math.radians(300.0), math.radians(300.0)), mag, config=cfg)
    assert strides and all(not s.valid and s.reason == "saturated" for s in strides)
    _poses, strides = run_walk(t, acc, gyr, mag)  # the MTx's ±1200 °/s: nothing clips
    assert len(strides) == 4 and all(s.valid for s in strides)


def test_samples_lost_in_swing_make_the_stride_invalid() -> None:
    t, acc, gyr, mag, _pos, _ = walk(n_strides=6)
    # every 2.3 s 6 samples (60 ms) vanish: some fall into a swing, some into a stance
    _poses, strides = run_walk(t, acc, gyr, mag, missing_every=230, missing_n=6)
    gap = [s for s in strides if s.reason == "gap"]
    assert gap and all(not s.valid for s in gap)
    assert all(s.valid for s in strides if s.reason != "gap")
    _poses, strides = run_walk(t, acc, gyr, mag, missing_every=230, missing_n=2)  # 20 ms: bridged
    assert all(s.valid for s in strides)


def test_a_stride_faster_than_any_gait_is_invalid() -> None:
    t, acc, gyr, mag, _pos, _ = walk(n_strides=4, length=1.2)
    _poses, strides = run_walk(t, acc, gyr, mag, config=EstimatorConfig(max_speed_mps=0.5))  # 1.2 m in 1.2 s
    assert strides and all(s.reason == "implausible_length" for s in strides)


def test_invalid_strides_are_not_counted_by_the_pipeline() -> None:
    """Through the pipeline: the summary counts valid strides only and reports the others."""
    from limbd.commands.process import process_file
    from limbd.config import Config

    cfg = Config()
    cfg = replace(cfg, estimator=replace(cfg.estimator, max_speed_mps=0.5))
    s = process_file(REPO / "fixtures" / "straight.mtb", cfg)
    assert s["n_strides"] == 0 and s["distance_m"] == 0.0 and s["n_strides_invalid"] == 20
    assert all(st["valid"] is False and st["reason"] == "implausible_length" for st in s["strides"])


RUNNING = [*range(24, 39), *range(42, 47)]


def test_real_running_never_counts_a_runaway_stride() -> None:
    """Running trials, MTx ranges: the strides that drift through a missed stance (up to 88 m in
    limbd 0.1) are flagged, and what is still counted is a human stride: at most 1.3 × the
    trial's longest measured stride (issue 22's bar) on 18 of the 20 trials (measured: 18; v27
    and v33 count a merged stride of 1.67 and 1.81 ×), never 2 ×, and never faster than a run."""
    sys.path.insert(0, str(REPO / "bench"))
    import realdata

    sio = pytest.importorskip("scipy.io")
    files = sorted((WALKS / "vicon").glob("*.mat"))
    within, worst = 0, 0.0
    for trial in RUNNING:
        acc, gyr = _vicon(trial)
        _est, strides = _run(acc, gyr)
        truth, _ = realdata.vicon_truth(sio.loadmat(str(files[trial - 1]))["gt"])
        longest = max(t["length_m"] for t in truth)
        ratio = max((s.length_m for s in strides if s.valid), default=0.0) / longest
        within += ratio <= 1.3
        worst = max(worst, ratio)
        assert all(s.speed_mps < 6.0 for s in strides if s.valid)
    assert within >= 18 and worst < 2.0


def _pipeline_events(data: bytes) -> tuple[list[tuple[str, dict]], object]:
    from limbd.config import Config
    from limbd.pipeline import Pipeline, Sink

    class Keep(Sink):
        wants_payload = wants_poses = wants_raw = False

        def __init__(self) -> None:
            self.events: list[tuple[str, dict]] = []

        def event(self, kind: str, detail: dict) -> None:
            self.events.append((kind, detail))

    sink = Keep()
    p = Pipeline(Config(), sink)
    p.feed(data)
    p.finish()
    return [e for e in sink.events if e[0] in ("aligned", "not_aligned")], p.stats


def test_pipeline_reports_alignment_once() -> None:
    events, stats = _pipeline_events((REPO / "fixtures" / "straight.mtb").read_bytes())
    assert [k for k, _ in events] == ["aligned"] and 0.4 < events[0][1]["t"] < 1.0
    assert stats.aligned and stats.t_aligned_s == events[0][1]["t"]


def test_pipeline_reports_a_session_that_does_not_align() -> None:
    from limbd.sim.mtb import mtb_frames

    events, stats = _pipeline_events(b"".join(mtb_frames(_spinning_recording(seconds=12.0))))  # type: ignore[arg-type]
    assert [k for k, _ in events] == ["not_aligned"] and events[0][1]["t"] >= 10.0
    assert "standstill" in events[0][1]["hint"] and not stats.aligned and stats.t_aligned_s is None


def test_a_recording_counts_its_invalid_strides_apart(tmp_path: Path) -> None:
    """Recorded strides keep their verdict; ``limbd info`` counts valid ones only and says how
    many were not counted."""
    from limbd.commands.process import process_file
    from limbd.config import Config
    from limbd.sinks.mcap_reader import read_summary

    cfg = Config()
    cfg = replace(cfg, estimator=replace(cfg.estimator, max_speed_mps=1.05))  # some strides only
    out = tmp_path / "r.mcap"
    s = process_file(REPO / "fixtures" / "straight.mtb", cfg, out=str(out), imu=False)
    assert s["n_strides"] > 0 and s["n_strides_invalid"] > 0
    info = read_summary(out)
    assert info["strides"] == s["n_strides"] and info["strides_invalid"] == s["n_strides_invalid"]
    assert info["distance_m"] == pytest.approx(s["distance_m"], abs=1e-3)
    r = subprocess.run([sys.executable, "-m", "limbd", "info", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and f"{s['n_strides_invalid']} invalid (not counted)" in r.stdout
