"""Long reliability runs of the emulator with every fault at once (``pytest -m soak``, minutes).

Not part of the default run. Each test reads through limbd's own ``FrameReader`` and
``XbusStream`` and compares their counters with ``emulator.stats`` at the end.
"""

from __future__ import annotations

import contextlib
import os
import time

import pytest
import serial
from _emulator import Client, bring_up

from limbd.sim.faults import FaultSpec
from limbd.sim.sources import scenario_source
from limbd.xbus.frame import Frame
from limbd.xbus.messages import parse_configuration
from limbd.xbus.mid import MID
from limbd.xbus.stream import Sample, XbusStream

pytestmark = pytest.mark.soak

SOAK_S = float(os.environ.get("LIMBD_SOAK_S", "60"))


def test_soak_all_stream_faults_counted_exactly(make, ports) -> None:
    spec = "garbage=0.01,bad_checksum=0.005,skip=0.005,bus_error=0.002,burst=4,wrap_at=60000,seed=5"
    emu = make(scenario_source("mixed"), faults=FaultSpec.parse(spec), realtime=True, speed=10.0,
               baudrate=921600)
    c = Client(ports(emu.path))
    assert c.request(MID.GoToConfig).mid == MID.GoToConfigAck
    assert c.request(MID.InitBus).mid == MID.InitBusResults
    for bid in (1, 2, 3):
        c.request(MID.SetOutputMode, b"\x00\x06", bid)
    stream = XbusStream(configuration=parse_configuration(c.request(MID.ReqConfiguration).data))
    before = emu.stats.as_dict()
    c.port.write(bytes.fromhex("FAFF1000F1"))
    samples, last, errors = 0, None, 0
    end = time.monotonic() + SOAK_S
    done = False
    while not done:
        if end is not None and time.monotonic() >= end:
            c.port.write(bytes.fromhex("FAFF3000D1"))
            end = None
        for item in c.reader.feed(c.port.read(c.port.in_waiting or 1)):
            for ev in stream.feed(item):
                if isinstance(ev, Sample):
                    samples += 1
                    last = ev.wire_counter
                elif getattr(ev, "kind", "") == "device_error":
                    errors += 1
            done = done or (isinstance(item, Frame) and item.mid == MID.GoToConfigAck)
    after = emu.stats
    lost = after.samples_lost - before["samples_lost"]
    trailing = (after.last_counter - last) & 0xFFFF
    assert samples > 0.9 * SOAK_S * 100 * 10
    assert stream.stats.missing + trailing == lost
    assert stream.stats.length_mismatches == 0
    assert errors == after.bus_errors - before["bus_errors"]
    assert after.backpressure_dropped == before["backpressure_dropped"]
    assert emu.error is None


def test_soak_link_drops_survived(make, tmp_path) -> None:
    link = tmp_path / "rfcomm0"
    drops = max(2, int(SOAK_S // 6))
    emu = make(scenario_source("mixed"), link=link, realtime=True, speed=5.0, baudrate=921600,
               faults=FaultSpec.parse(f"drop_after=4,drop_for=1,drops={drops},garbage=0.01,skip=0.01"))
    sessions, samples = 0, 0
    end = time.monotonic() + SOAK_S
    while time.monotonic() < end and (sessions <= drops):
        if not os.path.exists(link):
            time.sleep(0.05)
            continue
        try:
            port = serial.Serial(str(link), 460800, timeout=0.05)
        except (serial.SerialException, OSError):
            time.sleep(0.05)
            continue
        sessions += 1
        with contextlib.suppress(serial.SerialException, OSError), port:
            c = Client(port)
            bring_up(c, 3, [(0x0002, 0)] * 3)
            while time.monotonic() < end:
                for item in c.reader.feed(port.read(port.in_waiting or 1)):
                    samples += isinstance(item, Frame) and item.mid == MID.MTData
    assert emu.stats.drops >= min(drops, sessions - 1)
    assert sessions >= 2 and samples > 0 and emu.error is None
