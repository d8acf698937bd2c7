"""The emulated Xbus Master through a real pty, opened by path with pyserial."""

from __future__ import annotations

import itertools
import math
import os
import select
import struct
import threading
import time

import numpy as np
import pytest
import serial
from _emulator import Client, bring_up, fake_recording

from limbd.sim.device import DeviceState
from limbd.sim.emulator import XbusMasterEmulator
from limbd.sim.faults import FaultSpec
from limbd.sim.sources import SyntheticSource
from limbd.xbus.calibration import DEFAULT_ACC_GAIN, DEFAULT_GYR_GAIN, DEFAULT_MAG_GAIN, raw_to_si
from limbd.xbus.config import DeviceSetup, block_length
from limbd.xbus.frame import Frame, encode_frame
from limbd.xbus.mid import MID
from limbd.xbus.mtdata import decode_mtdata


def test_pyserial_opens_pty_and_wakeup_handshake(make, ports) -> None:
    emu = make()
    c = Client(ports(emu.path))
    emu.power_cycle()  # the port is open now, so the WakeUp is seen
    c.wait(lambda f: f.mid == MID.WakeUp)
    c.port.write(encode_frame(0xFF, MID.WakeUpAck))
    assert emu.wait_for(lambda: emu.device.state is DeviceState.CONFIG, 1.0)
    f = c.request(MID.ReqDID)
    assert f.mid == MID.DeviceID and struct.unpack(">I", f.data)[0] & 0x00F00000 == 0x00100000
    time.sleep(0.6)
    assert emu.device.state is DeviceState.CONFIG  # acked: stays in Config


def test_unacked_wakeup_streams_by_itself(make, ports) -> None:
    emu = make()
    c = Client(ports(emu.path))
    emu.power_cycle()
    c.wait(lambda f: f.mid == MID.WakeUp)
    cfg = c.wait(lambda f: f.mid == MID.Configuration, 1.5)
    assert len(cfg.data) == 98 + 3 * 20
    assert len(c.mtdata(20)) >= 20


def _expected_quant(settings: int) -> float:
    fmt = settings & 0x0300
    return {0x0000: 1e-5, 0x0100: 2.0**-20, 0x0200: 2.0**-32}[fmt]


MODES = [
    (0x0002, 0x0000),  # calibrated, float
    (0x0006, 0x0000),  # calibrated + quaternion
    (0x0006, 0x0104),  # calib + Euler, fixed 12.20
    (0x0005, 0x0208),  # temp + matrix, fixed 16.32
    (0x0006, 0x0260),  # acc + quaternion (gyr, mag disabled), fixed 16.32
    (0x0003, 0x0050),  # temp + calib with acc and mag disabled (gyr only)
    (0x0004, 0x0100),  # quaternion only, 12.20
    (0x4000, 0x0000),  # raw 10 x u16
]


@pytest.mark.parametrize(("mode", "settings"), MODES, ids=[f"{m:04x}-{s:04x}" for m, s in MODES])
def test_streaming_decodes_and_matches_source(make, ports, mode: int, settings: int) -> None:
    rec = fake_recording()
    emu = make(SyntheticSource(rec), 3, baudrate=921600)
    c = Client(ports(emu.path))
    # all three devices in this mode, except BID 2 stays calibrated float: blocks may differ
    setups = [(mode, settings), (0x0002, 0x0000), (mode, settings)]
    bring_up(c, 3, setups)
    frames = c.mtdata(60)[:60]
    devices = [DeviceSetup(0, block_length(m, s), m, s) for m, s in setups]
    tol = _expected_quant(settings)
    from limbd.sim.device import quat_to_euler_deg, quat_to_matrix

    for f in frames:
        md = decode_mtdata(f.data, devices)
        k = md.counter % len(rec.t)  # counter and source restart on entering Measurement
        for bid, seg in ((1, "thigh"), (3, "foot")):
            sd = md.sensors[bid]
            acc, gyr, mag, q = rec.acc[seg][k], rec.gyr[seg][k], rec.mag[seg][k], rec.q_sensor[seg][k]
            if mode & 0x4000:  # raw ADC words through the documented default calibration
                assert sd.raw is not None and len(sd.raw) == 10 and sd.acc is None
                r_acc, r_gyr, r_mag, r_temp = raw_to_si(sd.raw)
                np.testing.assert_allclose(r_acc, acc, atol=0.5 / DEFAULT_ACC_GAIN + 1e-9)
                np.testing.assert_allclose(r_gyr, gyr, atol=0.5 / DEFAULT_GYR_GAIN + 1e-9)
                np.testing.assert_allclose(r_mag, mag, atol=0.5 / DEFAULT_MAG_GAIN + 1e-9)
                assert r_temp == pytest.approx(25.0, abs=1 / 256)
                continue
            if mode & 0x0002:
                for name, ref, bit in (("acc", acc, 0x10), ("gyr", gyr, 0x20), ("mag", mag, 0x40)):
                    got = getattr(sd, name)
                    if settings & bit:
                        assert got is None
                    else:
                        np.testing.assert_allclose(got, ref, atol=max(tol * 2, 1e-6 * 10), rtol=1e-6)
            if mode & 0x0001:
                assert sd.temp == pytest.approx(25.0, abs=1e-5)
            if mode & 0x0004:
                orient = settings & 0x000C
                if orient == 0:
                    np.testing.assert_allclose(sd.quat, q, atol=max(tol * 2, 1e-6))
                elif orient == 4:
                    np.testing.assert_allclose(sd.euler, quat_to_euler_deg(q), atol=max(tol * 2, 1e-4))
                else:
                    np.testing.assert_allclose(sd.matrix, quat_to_matrix(q), atol=max(tol * 2, 1e-6))
        np.testing.assert_allclose(md.sensors[2].acc, rec.acc["shank"][k], rtol=1e-6)


def _arrivals(c: Client, seconds: float) -> list[tuple[float, int]]:
    """(arrival time, wire counter) of every MTData read during ``seconds``."""
    out: list[tuple[float, int]] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        data = c.port.read(c.port.in_waiting or 1)
        now = time.monotonic()
        for f in c.reader.feed(data):
            if isinstance(f, Frame) and f.mid == MID.MTData:
                out.append((now, struct.unpack_from(">H", f.data)[0]))
    return out


def _check_pacing(arrivals: list[tuple[float, int]], rate_hz: float) -> None:
    """Roughly the right count, and no drift: a frame is never early, so the smallest lateness
    (arrival - counter/rate) of the first and of the last third must agree (CPU load only ever
    adds lateness to some frames, never to all of them)."""
    span = arrivals[-1][0] - arrivals[0][0]
    n = len(arrivals)
    assert 0.85 * rate_hz * span <= n <= 1.15 * rate_hz * span + 5, (n, span)
    counters = [k for _, k in arrivals]
    assert counters == list(range(counters[0], counters[0] + n))  # none lost on the way
    late = [t - k / rate_hz for t, k in arrivals]
    third = n // 3
    drift = min(late[-third:]) - min(late[:third])
    assert abs(drift) < 0.05 * span, drift


def test_realtime_pacing_roughly_right_and_no_drift(make, ports) -> None:
    emu = make(realtime=True, baudrate=921600)
    c = Client(ports(emu.path))
    bring_up(c, 3, [(0x0006, 0)] * 3)
    c.pump(0.2)
    _check_pacing(_arrivals(c, 1.5), 100.0)


def test_speed_factor(make, ports) -> None:
    emu = make(realtime=True, speed=2.0, baudrate=921600)
    c = Client(ports(emu.path))
    bring_up(c, 3, [(0x0002, 0)] * 3, period=2304)  # 50 Hz x 2 = 100 frames/s
    c.pump(0.2)
    _check_pacing(_arrivals(c, 1.0), 100.0)


def test_counter_wraps_on_the_wire(make, ports) -> None:
    emu = make(faults=FaultSpec.parse("wrap_at=65530"), baudrate=921600)
    c = Client(ports(emu.path))
    bring_up(c, 3, [(0x0002, 0)] * 3)
    counters = [struct.unpack_from(">H", f.data)[0] for f in c.mtdata(12)[:12]]
    assert counters == [(65530 + i) % 65536 for i in range(12)]


def test_link_symlink_replaced_and_removed(make, ports, tmp_path) -> None:
    link = tmp_path / "rfcomm0"
    link.symlink_to("/nonexistent")  # a stale link from a previous run is replaced
    emu = make(link=link)
    assert os.readlink(link) == emu.path
    Client(ports(str(link))).request(MID.GoToConfig)
    emu.stop()
    assert not os.path.lexists(link)


def test_backpressure_drops_samples_in_realtime(make) -> None:
    # nobody reads: the kernel buffer fills (~22 KB), then samples are dropped, never blocking
    emu = make(realtime=True, speed=20.0, baudrate=921600)
    assert emu.wait_for(lambda: emu.stats.backpressure_dropped > 10, 6.0)
    assert emu.running and math.isfinite(emu.stats.samples_lost)


@pytest.mark.parametrize("earth_frame", [False, True])
def test_real_scenario_streams_the_walkers_signals(make, ports, earth_frame: bool) -> None:
    from limbd.estimator.quat import qmul
    from limbd.sim.sources import scenario_source

    src = scenario_source("straight", rate_hz=100.0, earth_frame=earth_frame)
    rec = src.recording
    emu = make(src, 3, baudrate=921600)
    c = Client(ports(emu.path))
    bring_up(c, 3, [(0x0006, 0)] * 3)
    devices = [DeviceSetup(0, 52, 0x0006, 0)] * 3
    for f in c.mtdata(200)[:200:10]:
        md = decode_mtdata(f.data, devices)
        k = md.counter
        for bid, seg in enumerate(rec.segments, 1):
            np.testing.assert_allclose(md.sensors[bid].acc, rec.acc[seg][k], rtol=1e-6, atol=1e-5)
            np.testing.assert_allclose(md.sensors[bid].gyr, rec.gyr[seg][k], rtol=1e-6, atol=1e-6)
            q = rec.q_sensor[seg][k]
            if earth_frame:  # X magnetic north, as a real MTx
                q = qmul(rec.q_earth_from_world, q)
            np.testing.assert_allclose(md.sensors[bid].quat, q, atol=1e-6)


def test_host_period_resamples_the_walk_by_time(make, ports) -> None:
    rec = fake_recording()
    emu = make(SyntheticSource(rec), 3, baudrate=921600)
    c = Client(ports(emu.path))
    bring_up(c, 3, [(0x0002, 0)] * 3, period=2304)  # 50 Hz from a 100 Hz walk: every 2nd sample
    devices = [DeviceSetup(0, 36, 0x0002, 0)] * 3
    for f in c.mtdata(50)[:50]:
        md = decode_mtdata(f.data, devices)
        k = (2 * md.counter) % len(rec.t)
        np.testing.assert_allclose(md.sensors[1].acc, rec.acc["thigh"][k], rtol=1e-6)


def test_stop_closes_every_fd_and_joins_the_thread(tmp_path) -> None:
    import threading

    def fds() -> int:
        return len(os.listdir("/proc/self/fd"))

    before, threads = fds(), threading.active_count()
    for i in range(5):
        emu = XbusMasterEmulator(SyntheticSource(fake_recording()), link=tmp_path / f"l{i}").start()
        with serial.Serial(emu.path, 460800, timeout=0.05) as s:
            s.write(encode_frame(0xFF, MID.GoToConfig))
            s.read(16)
        emu.stop()
        emu.stop()  # idempotent
        assert not emu.running and emu.path is None
    assert fds() == before and threading.active_count() == threads
    assert not list(tmp_path.iterdir())


def _read_until_hangup(c: Client, timeout: float = 5.0, pause_s: float = 0.0) -> list[int]:
    """Read until the emulator hangs up; the counters of every MTData the client got.

    On the port's fd directly, as limbd's reader does: pyserial's ``read(n)`` raises at the
    hang-up and throws away what it had read of ``n`` so far, which would look like a loss here.
    ``pause_s``: stop reading that long after the first read, as a reader descheduled on a busy
    machine does.
    """
    end = time.monotonic() + timeout
    reads = 0
    while time.monotonic() < end:
        if reads == 1 and pause_s:
            time.sleep(pause_s)
        reads += 1
        ready, _, _ = select.select([c.port.fd], [], [], 0.05)
        try:
            data = os.read(c.port.fd, 4096) if ready else None
        except OSError:  # EIO: hung up
            break
        if data == b"":  # readable and empty: hung up
            break
        for item in c.reader.feed(data or b""):
            if isinstance(item, Frame):
                c.frames.append(item)
    else:
        raise AssertionError(f"the emulator did not hang up within {timeout} s")
    return [struct.unpack_from(">H", f.data)[0] for f in c.frames if f.mid == MID.MTData]


@pytest.mark.parametrize("drain_s", [1.0, 0.0])
def test_stop_lets_the_client_read_what_it_was_sent(make, ports, drain_s: float) -> None:
    """A stop is a device switched off, not a link drop: the client keeps every byte it was sent.

    In fast mode the emulator keeps ~4 KB ahead of the reader, so a client that paused has
    something unread in the pty at the stop, which the kernel flushes at the hang-up. With
    ``drain_s=0`` (an immediate hang-up) that loss happens and must be counted instead. That
    case hangs up while the client is still paused: a client reading during an immediate
    hang-up may take bytes between the emulator's count and its close, which no count can see.
    """
    emu = make()
    c = Client(ports(emu.path))
    bring_up(c, 3, [(0x0002, 0)] * 3)
    first = [struct.unpack_from(">H", f.data)[0] for f in c.mtdata(20)]
    time.sleep(0.1)  # the client falls behind: the emulator fills the pty meanwhile
    if drain_s:
        stopping = threading.Thread(target=emu.stop, args=(drain_s,), daemon=True)
        stopping.start()
        got = first + _read_until_hangup(c)
        stopping.join(5.0)
    else:
        emu.stop(drain_s)
        got = first + _read_until_hangup(c)
    assert got and all((b - a) & 0xFFFF == 1 for a, b in itertools.pairwise(got))
    unread = (emu.stats.last_counter - got[-1]) & 0xFFFF
    if drain_s:
        assert unread == 0, f"{unread} samples sent before the stop never reached the client"
        assert emu.stats.samples_lost_in_flight == 0
    else:
        # counted, from the slave's FIONREAD: a lower bound for a reader this far behind (the
        # kernel holds more than the line discipline's 4 KiB that FIONREAD shows)
        assert 0 < emu.stats.samples_lost_in_flight <= unread


def test_stop_waits_for_a_paused_client_that_still_has_the_port_open(make, ports) -> None:
    """A reader that reads nothing for longer than the stall window (the CI failure: a loaded
    2-core machine descheduled it) still gets every sample: it has the port open, so it is slow,
    not gone."""
    from limbd.sim.emulator import STOP_STALL_S

    emu = make()
    c = Client(ports(emu.path))
    bring_up(c, 3, [(0x0002, 0)] * 3)
    first = [struct.unpack_from(">H", f.data)[0] for f in c.mtdata(20)]
    time.sleep(0.1)  # the client falls behind: the emulator fills the pty meanwhile
    stopping = threading.Thread(target=emu.stop, args=(3.0,), daemon=True)
    stopping.start()
    got = first + _read_until_hangup(c, pause_s=3 * STOP_STALL_S)
    stopping.join(5.0)
    assert got and all((b - a) & 0xFFFF == 1 for a, b in itertools.pairwise(got))
    assert (emu.stats.last_counter - got[-1]) & 0xFFFF == 0
    assert emu.stats.samples_lost_in_flight == 0


def test_stop_does_not_wait_for_a_client_that_closed_the_port(make) -> None:
    """A client gone with bytes unread: the stop hangs up after the stall window, not after the
    whole drain, and counts what the client left as lost."""
    emu = make()
    with serial.Serial(emu.path, 460800, timeout=0.05) as s:
        c = Client(s)
        bring_up(c, 3, [(0x0002, 0)] * 3)
        c.mtdata(20)
        time.sleep(0.1)  # unread bytes pile up in the pty
    started = time.monotonic()
    emu.stop(30.0)
    assert time.monotonic() - started < 15.0, "the stop waited for a client that had gone"
    assert emu.stats.samples_lost_in_flight > 0


def test_link_never_replaces_a_real_file(tmp_path) -> None:
    import threading

    target = tmp_path / "rfcomm0"
    target.write_text("not a pty")
    threads = threading.active_count()
    fds = len(os.listdir("/proc/self/fd"))
    with pytest.raises(FileExistsError):
        XbusMasterEmulator(SyntheticSource(fake_recording()), link=target).start()
    assert target.read_text() == "not a pty"
    assert len(os.listdir("/proc/self/fd")) == fds and threading.active_count() == threads
