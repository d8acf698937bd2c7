"""``limbd sim`` as a real subprocess: it prints its pty path first, serves it, stops on SIGTERM."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import serial
from _emulator import Client, bring_up


def _start(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "limbd", "sim", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


@pytest.fixture
def sim() -> Iterator:
    procs: list[subprocess.Popen[str]] = []

    def run(*args: str) -> subprocess.Popen[str]:
        p = _start(*args)
        procs.append(p)
        return p

    yield run
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=5)


def _first_line(p: subprocess.Popen[str], timeout: float = 15.0) -> str:
    assert p.stdout is not None
    ready, _, _ = select.select([p.stdout], [], [], timeout)
    assert ready, "limbd sim printed nothing"
    return p.stdout.readline().strip()


def test_limbd_sim_prints_path_serves_it_and_stops_on_sigterm(sim, tmp_path: Path) -> None:
    link = tmp_path / "xbus"
    p = sim("--scenario", "straight", "--link", str(link), "--baudrate", "921600", "--faults", "skip=0.01")
    path = _first_line(p)
    assert path.startswith("/dev/pts/") and os.readlink(link) == path
    port = serial.Serial(str(link), 460800, timeout=0.05)
    try:
        c = Client(port)
        bring_up(c, 3, [(0x0006, 0)] * 3)
        assert len(c.mtdata(30)) >= 30
    finally:
        port.close()
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=10)
    assert p.returncode == 0, err
    stats = json.loads(out.strip().splitlines()[-1].removeprefix("stats: "))
    assert stats["samples_sent"] >= 30 and "samples_lost" in stats
    assert not link.exists()


def test_limbd_sim_duration(sim) -> None:
    t0 = time.monotonic()
    p = sim("--scenario", "standstill", "--duration", "0.5", "--sensors", "2")
    assert _first_line(p).startswith("/dev/pts/")
    out, _ = p.communicate(timeout=15)
    assert p.returncode == 0 and "stats: " in out
    assert time.monotonic() - t0 < 15


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (["--scenario", "moonwalk"], "moonwalk"),
        (["--replay", "/nonexistent/file.mtb"], "/nonexistent/file.mtb"),
        (["--scenario", "straight", "--faults", "garbage=2"], "garbage"),
        (["--scenario", "straight", "--faults", "frobnicate"], "frobnicate"),
        (["--scenario", "straight", "--speed", "0"], "--speed"),
        (["--scenario", "straight", "--sensors", "0"], "--sensors"),
        ([], "required"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args: list[str], word: str) -> None:
    r = subprocess.run([sys.executable, "-m", "limbd", "sim", *args], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2, r
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0], r.stderr
    assert r.stdout == ""


def test_limbd_sim_data_length_zero_and_limbd_brings_it_up(sim) -> None:
    """``limbd sim --data-length-zero`` (a real subprocess) against limbd's own bring-up on the
    pty (pyserial): the Configuration says 0 per device, bring-up computes the blocks."""
    from limbd.link.plan import OutputPlan
    from limbd.link.port import open_port
    from limbd.link.session import DeviceSession

    p = sim("--scenario", "straight", "--data-length-zero")
    path = _first_line(p)
    with DeviceSession(open_port(path), timeout=0.5) as s:
        info = s.bring_up(100.0, OutputPlan())
        assert [d.data_length for d in info.configuration.devices] == [0, 0, 0]
        assert [d.data_length for d in info.devices] == [36, 36, 36]
    p.send_signal(signal.SIGTERM)
    _out, err = p.communicate(timeout=10)
    assert p.returncode == 0, err
