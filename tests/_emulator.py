"""Helpers for the emulator tests: a deterministic fake walk and a minimal pyserial host."""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np
import serial

from limbd.xbus.frame import Frame, FrameReader, encode_frame
from limbd.xbus.mid import MID


def fake_recording(n: int = 400, rate_hz: float = 100.0) -> SimpleNamespace:
    """A tiny deterministic 'walk': smooth signals that differ per segment and per axis."""
    t = np.arange(n) / rate_hz
    segs = ("thigh", "shank", "foot")
    acc, gyr, mag, q = {}, {}, {}, {}
    for k, seg in enumerate(segs):
        ph = 2 * math.pi * t * (1 + 0.3 * k)
        acc[seg] = np.stack([np.sin(ph), np.cos(ph) * 2, 9.81 + 0.5 * np.sin(2 * ph)], axis=1)
        gyr[seg] = np.stack([0.5 * np.cos(ph), -0.3 * np.sin(ph), 0.1 * k + 0 * ph], axis=1)
        mag[seg] = np.stack([0.4 + 0 * ph, 0.1 * np.sin(ph), -0.8 + 0 * ph], axis=1)
        half = 0.3 * np.sin(ph) / 2
        q[seg] = np.stack([np.cos(half), 0 * ph, np.sin(half) * 0.6, np.sin(half) * 0.8], axis=1)
    return SimpleNamespace(rate_hz=rate_hz, t=t, segments=segs, acc=acc, gyr=gyr, mag=mag, q_sensor=q)



class Client:
    """A minimal host: FrameReader over a pyserial port, request/ack by MID."""

    def __init__(self, port: serial.Serial) -> None:
        self.port = port
        self.reader = FrameReader()
        self.frames: list[Frame] = []
        self.anomalies: list = []

    def pump(self, seconds: float = 0.05) -> None:
        end = time.monotonic() + seconds
        while True:
            data = self.port.read(self.port.in_waiting or 1)
            for item in self.reader.feed(data):
                (self.frames if isinstance(item, Frame) else self.anomalies).append(item)
            if time.monotonic() >= end:
                return

    def wait(self, pred: Callable[[Frame], bool], timeout: float = 5.0) -> Frame:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for i, f in enumerate(self.frames):
                if pred(f):
                    del self.frames[: i + 1]
                    return f
            self.pump(0.01)
        raise AssertionError(f"no matching frame within {timeout} s; have {self.frames[-5:]}")

    def request(self, mid: int, data: bytes = b"", bid: int = 0xFF) -> Frame:
        self.frames = [f for f in self.frames if f.mid != MID.MTData]
        self.port.write(encode_frame(bid, mid, data))
        return self.wait(lambda f: f.mid in (mid + 1, MID.Error))

    def mtdata(self, n: int, timeout: float = 5.0) -> list[Frame]:
        out: list[Frame] = []
        end = time.monotonic() + timeout
        while len(out) < n and time.monotonic() < end:
            self.pump(0.01)
            out += [f for f in self.frames if f.mid == MID.MTData]
            self.frames = [f for f in self.frames if f.mid != MID.MTData]
        assert len(out) >= n, f"only {len(out)} MTData of {n}"
        return out


def bring_up(c: Client, n: int, setups: list[tuple[int, int]], period: int = 1152) -> None:
    """GoToConfig, InitBus, period, per-BID mode/settings, GoToMeasurement."""
    assert c.request(MID.GoToConfig).mid == MID.GoToConfigAck
    assert len(c.request(MID.InitBus).data) == 4 * n
    assert c.request(MID.SetPeriod, struct.pack(">H", period)).mid == MID.SetPeriodAck
    for bid, (mode, settings) in enumerate(setups, 1):
        assert c.request(MID.SetOutputMode, struct.pack(">H", mode), bid).mid == MID.SetOutputModeAck
        ack = c.request(MID.SetOutputSettings, struct.pack(">I", settings), bid)
        assert ack.mid == MID.SetOutputSettingsAck
    f = c.request(MID.GoToMeasurement)
    assert f.mid == MID.GoToMeasurementAck, f
