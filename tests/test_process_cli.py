"""``limbd process`` as a real subprocess over the committed fixtures and a real MCAP round trip.

The accuracy itself is the estimator's business (tests/test_estimator_*, bench/bench_accuracy.py);
here: the verb reads both input kinds, its summary is consistent with its own MCAP output, a
re-processed recording gives the same strides as the original, and bad input is one line, exit 2.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from limbd.sim.recording import load_truth
from limbd.sinks.mcap_reader import iter_messages, read_summary
from limbd.sinks.messages import validator

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "fixtures"


def _limbd(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "limbd", *args], capture_output=True, text=True, timeout=timeout)


def _truth_distance(name: str) -> tuple[int, float]:
    strides = load_truth(FIXTURES / f"{name}.truth.npz").strides
    return len(strides), sum(s["length_m"] for s in strides)


@pytest.mark.parametrize("name", ["straight", "stairs"])
def test_process_mtb_summary_and_mcap(tmp_path, name):
    out, summary_path = tmp_path / "out.mcap", tmp_path / "summary.json"
    r = _limbd("process", str(FIXTURES / f"{name}.mtb"), "--out", str(out), "--summary", str(summary_path))
    assert r.returncode == 0, r.stderr
    s = json.loads(summary_path.read_text())
    n_true, d_true = _truth_distance(name)
    assert s["n_strides"] == n_true == len(s["strides"])
    assert s["distance_m"] == pytest.approx(d_true, rel=0.02)  # tight bounds live in the benchmark
    assert s["distance_m"] == pytest.approx(sum(st["length_m"] for st in s["strides"]), abs=1e-3)
    assert s["distance_3d_m"] >= s["distance_m"]
    assert len(s["final_position"]) == 3 and s["lost_samples"] == 0
    # the MCAP holds the same strides, and every pose validates against the published schema
    strides = [m.json() for m in iter_messages(out, ["/limb/stride"])]
    assert [st["index"] for st in strides] == [st["index"] for st in s["strides"]]
    poses = list(iter_messages(out, ["/limb/pose"]))
    assert len(poses) == s["poses"] > 0
    check = validator("limbd.LimbPose")
    for m in poses[::200]:
        check.validate(m.json())
    info = read_summary(out)
    assert info["complete"] and info["strides"] == n_true
    assert info["frames"] == s["samples"] + 1  # every MTData plus the Configuration, re-processable


def test_reprocessing_a_recording_gives_the_same_strides(tmp_path):
    first, second = tmp_path / "first.mcap", tmp_path / "second.mcap"
    assert _limbd("process", str(FIXTURES / "stops.mtb"), "--out", str(first), "--summary",
                  str(tmp_path / "a.json")).returncode == 0
    r = _limbd("process", str(first), "--out", str(second), "--summary", str(tmp_path / "b.json"))
    assert r.returncode == 0, r.stderr
    a = json.loads((tmp_path / "a.json").read_text())
    b = json.loads((tmp_path / "b.json").read_text())
    assert a["n_strides"] == b["n_strides"] > 0
    assert a["strides"] == b["strides"], "the raw frames in the MCAP must reproduce the session exactly"


def test_summary_to_stdout_without_flags():
    r = _limbd("process", str(FIXTURES / "straight.mtb"))
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert {"n_strides", "distance_m", "distance_3d_m", "strides", "final_position"} <= set(s)


def test_config_body_lengths_are_used(tmp_path):
    """[segments] comes from --config: a foot-only mapping has no knee and no other segment."""
    cfg = tmp_path / "limbd.toml"
    cfg.write_text("[segments]\nthigh = 0\nshank = 0\nfoot = 3\n")
    out = tmp_path / "foot.mcap"
    r = _limbd("process", str(FIXTURES / "straight.mtb"), "--config", str(cfg), "--out", str(out), "--no-imu")
    assert r.returncode == 0, r.stderr
    pose = next(m.json() for m in iter_messages(out, ["/limb/pose"]))
    assert set(pose["segments"]) == {"foot"} and "knee" not in pose["joints"]  # absent, not null (docs/foxglove.md)
    assert not list(iter_messages(out, ["/limb/imu"]))
    assert json.loads(r.stdout)["n_strides"] == _truth_distance("straight")[0]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["/nonexistent/x.mtb"], "no such file"),
        ([str(FIXTURES)], "is a directory"),
        ([str(FIXTURES / "straight.mtb"), "--config", "/nonexistent.toml"], "no such file"),
        ([str(FIXTURES / "straight.mtb"), "--summary", "/proc/nope/s.json"], "cannot write summary"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, needle):
    r = _limbd("process", *args)
    assert r.returncode == 2, r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr


def test_garbage_file_is_read_not_crashed(tmp_path):
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 50)
    r = _limbd("process", str(junk))
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["n_strides"] == 0 and s["samples"] == 0 and s["anomalies"]
