"""A real limbd recording replayed on Zenoh: every replayed message validates and is marked.

fixture .mtb --limbd process--> .mcap --limbd replay--> plain zenoh subscriber (another process).
"""

from __future__ import annotations

import json
import select
import subprocess
import sys
from pathlib import Path

from conftest import listening_port

from limbd.sinks.mcap_reader import iter_messages
from limbd.sinks.messages import validator

REPO = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve().parent

SCHEMAS = {"pose": "limbd.LimbPose", "stride": "limbd.Stride", "status": "limbd.Status", "imu": "limbd.ImuSample"}


def test_replayed_messages_validate_and_are_marked(tmp_path):
    rec = tmp_path / "stops.mcap"
    # --full: every pose and IMU sample (the default layout keeps 25 poses a second and no IMU)
    r = subprocess.run([sys.executable, "-m", "limbd", "process", str(REPO / "fixtures" / "stops.mtb"), "--out",
                        str(rec), "--full", "--summary", str(tmp_path / "s.json")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    recorded_strides = [m.json() for m in iter_messages(rec, ["/limb/stride"])]

    # The replay listens on a port the OS picks (read back from /proc) and waits for a pose
    # subscriber before it starts, so the subscriber can come second.
    replay = subprocess.Popen([sys.executable, "-m", "limbd", "replay", str(rec), "--speed", "8", "--listen",
                               "tcp/127.0.0.1:0", "--wait", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    out = tmp_path / "sub.jsonl"
    sub = None
    try:
        endpoint = f"tcp/127.0.0.1:{listening_port(replay.pid)}"
        sub = subprocess.Popen([sys.executable, str(HERE / "e2e_subscriber.py"), endpoint, "9", str(out)],
                               stdout=subprocess.PIPE, text=True)
        assert select.select([sub.stdout], [], [], 20)[0] and sub.stdout.readline().strip() == "ready"
        _, err = replay.communicate(timeout=120)
        assert replay.returncode == 0, err
        assert sub.wait(timeout=30) == 0
    finally:
        for proc in (replay, sub):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    kinds: dict[str, list[dict]] = {}
    for row in rows:
        kind = "imu" if "/imu/" in row["key"] else row["key"].rsplit("/", 1)[-1]
        kinds.setdefault(kind, []).append(row["payload"])
    assert len(kinds.get("pose", [])) > 1000, {k: len(v) for k, v in kinds.items()}
    for kind, payloads in kinds.items():
        check = validator(SCHEMAS[kind])
        for p in payloads:
            check.validate(p)
            assert p.get("replay") is True, kind
    assert [s["index"] for s in kinds["stride"]] == [s["index"] for s in recorded_strides]
