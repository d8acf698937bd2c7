"""``limbd demo`` exactly as a newcomer runs it (a subprocess), only faster than real time."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
from pathlib import Path

from limbd.sinks.mcap_reader import read_summary


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_demo_walks_records_and_stops(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "limbd", "demo", "--duration", "12", "--speed", "3", "--record-dir", str(tmp_path),
         "--listen", f"tcp/127.0.0.1:{_free_port()}"],
        capture_output=True, text=True, timeout=90,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    out = r.stdout
    assert "emulated Xbus Master on /dev/pts/" in out
    lines = [line for line in out.splitlines() if line.startswith("t ")]
    assert len(lines) >= 5, out  # one summary line a second when stdout is not a terminal
    last = lines[-1]
    strides = int(re.search(r"strides\s+(\d+)", last).group(1))
    distance = float(re.search(r"distance\s+([\d.]+) m", last).group(1))
    assert strides >= 5 and distance > 4.0, last
    assert re.search(r"knee\s+-?\d+\.\d°", last), "the knee angle is shown once the chain is tracked"
    assert "link connected" in last
    recorded = re.search(r"recorded (\S+\.mcap)", out)
    assert recorded, out
    summary = read_summary(Path(recorded.group(1)))
    assert summary["complete"] and summary["strides"] == strides
    assert "WARNING" not in r.stderr and "Traceback" not in r.stderr, r.stderr
