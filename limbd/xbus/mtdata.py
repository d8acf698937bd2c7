"""MTData (0x32) payloads: ``[u16 XM counter][block of BID 1]…[block of BID N]`` (reference §4).

Why compiled codecs: every sample of every sensor goes through here (10^5 frames/s is the
target), so the per-device layout (output mode × settings × data format) is turned once into a
single precompiled ``struct.Struct`` for the whole payload plus a short list of slicing steps;
decoding a sample is then one ``unpack`` and a few tuple slices. ``MTDataCodec`` is that
compiled form; ``decode_mtdata``/``encode_mtdata`` are the convenience entry points and cache
codecs by layout.

A lone MT (no Xbus Master) has no leading counter; its own sample counter, if enabled, is the
last field of its block. On an Xbus a per-device counter should be off (§4.4); if one is there
anyway it is skipped. Payload length is checked against the layout: ``LengthMismatch``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import lru_cache
from typing import NamedTuple

from limbd.xbus.config import (
    SET_FORMAT_DOUBLE,
    SET_FORMAT_FLOAT,
    SET_FORMAT_FP1220,
    SET_FORMAT_FP1632,
    SET_FORMAT_MASK,
    DeviceSetup,
    block_layout,
)

_F1220 = float(1 << 20)
_F1632 = float(1 << 32)
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1
_I48_MIN, _I48_MAX = -(1 << 47), (1 << 47) - 1


class SensorData(NamedTuple):
    """One sensor's decoded block; a field is ``None`` when the device does not output it.

    ``acc`` m/s², ``gyr`` rad/s, ``mag`` a.u., ``quat`` [w,x,y,z], ``euler`` [roll,pitch,yaw] deg,
    ``matrix`` 9 values in wire order, ``temp`` °C, ``raw`` 10 ints as on the wire (acc, gyr,
    mag, temperature word). In raw mode ``temp`` is the temperature word as signed/256 °C.
    """

    acc: tuple[float, float, float] | None = None
    gyr: tuple[float, float, float] | None = None
    mag: tuple[float, float, float] | None = None
    quat: tuple[float, float, float, float] | None = None
    euler: tuple[float, float, float] | None = None
    matrix: tuple[float, ...] | None = None
    temp: float | None = None
    raw: tuple[int, ...] | None = None


class MTData(NamedTuple):
    """A decoded MTData payload: wire ``counter`` (None for a lone MT without counter) and
    ``sensors`` keyed by bus id (1..N)."""

    counter: int | None
    sensors: dict[int, SensorData]


class LengthMismatch(ValueError):
    """The payload length does not match what the Configuration says (an anomaly, not a crash)."""

    def __init__(self, expected: int, got: int) -> None:
        super().__init__(f"MTData payload is {got} bytes, the Configuration implies {expected}")
        self.expected = expected
        self.got = got


_SLOT = {"acc": 0, "gyr": 1, "mag": 2, "quat": 3, "euler": 4, "matrix": 5, "temp": 6, "raw": 7}
_VALUE_CODE = {SET_FORMAT_FLOAT: "f", SET_FORMAT_FP1220: "i", SET_FORMAT_FP1632: "Ih", SET_FORMAT_DOUBLE: "d"}


def _raw_temp(word: int) -> float:
    return (word - 0x10000 if word & 0x8000 else word) / 256.0


class MTDataCodec:
    """Compiled decoder/encoder for one bus layout (the devices' output modes and settings)."""

    def __init__(self, layouts: Sequence[tuple[int, int]], xbus: bool = True) -> None:
        self.xbus = xbus
        self.layouts = tuple(layouts)
        fmt = [">"]
        idx = 0
        if xbus:
            fmt.append("H")
            idx = 1
        # per device: list of (slot, start, count, conv) with conv 0 plain, 1 fp1220, 2 fp1632
        self._steps: list[tuple[tuple[int, int, int, int], ...]] = []
        self._counter_index = -1
        self._raw_temp: list[bool] = []
        # encoder plan per device: (field name, count, kind, conv)
        self._plan: list[tuple[tuple[str, int, str, int], ...]] = []
        for mode, settings in self.layouts:
            fcode = settings & SET_FORMAT_MASK
            conv = 1 if fcode == SET_FORMAT_FP1220 else 2 if fcode == SET_FORMAT_FP1632 else 0
            vcode = _VALUE_CODE[fcode]
            steps = []
            plan = []
            has_temp = False
            has_raw = False
            for name, count, kind in block_layout(mode, settings):
                plan.append((name, count, kind, conv if kind == "value" else 0))
                if kind == "value":
                    fmt.append(vcode * count if conv == 2 else f"{count}{vcode}")
                    width = count * (2 if conv == 2 else 1)
                elif kind == "u16":
                    fmt.append(f"{count}H")
                    width = count
                elif kind == "u8":
                    fmt.append(f"{count}B")
                    width = count
                else:
                    fmt.append(f"{count}s")
                    width = 1
                if name in _SLOT:
                    steps.append((_SLOT[name], idx, count, conv if kind == "value" else 0))
                    has_temp |= name == "temp"
                    has_raw |= name == "raw"
                elif name == "counter" and self._counter_index < 0:
                    self._counter_index = idx
                idx += width
            self._steps.append(tuple(steps))
            self._raw_temp.append(has_raw and not has_temp)
            self._plan.append(tuple(plan))
        pairs = zip(self._steps, self._raw_temp, strict=True)
        self._devices = tuple((bid, steps, raw_temp) for bid, (steps, raw_temp) in enumerate(pairs, 1))
        self._struct = struct.Struct("".join(fmt))
        self._nvalues = idx
        #: expected payload length in bytes
        self.expected = self._struct.size
        self.decode = self._compile()  # type: ignore[method-assign]

    def _compile(self):
        """A decode function specialised for this layout (what ``decode`` does, without loops).

        Generated source, like ``collections.namedtuple`` and ``dataclasses`` do: one unpack,
        then tuple slices in a single expression — about 3x faster than interpreting the steps.
        """
        def expr(slot: int, start: int, count: int, conv: int) -> str:
            if conv == 0:
                return f"v[{start}]" if slot == 6 else f"v[{start}:{start + count}]"
            if conv == 1:
                items = [f"v[{k}] / F1220" for k in range(start, start + count)]
            else:
                items = [f"(v[{k + 1}] + v[{k}] / F1632)" for k in range(start, start + 2 * count, 2)]
            return items[0] if slot == 6 else "(" + ", ".join(items) + ",)"

        parts = []
        for bid, steps, raw_temp in self._devices:
            slots = ["None"] * 8
            for slot, start, count, conv in steps:
                slots[slot] = expr(slot, start, count, conv)
                if slot == 7 and raw_temp:
                    slots[6] = f"raw_temp(v[{start + 9}])"
            parts.append(f"{bid}: tnew(SD, ({', '.join(slots)},))")
        counter = f"v[{self._counter_index}]" if self._counter_index >= 0 else "None"
        if self.xbus:
            counter = "v[0]"
        src = (
            "def decode(payload):\n"
            f"    if len(payload) != {self.expected}:\n"
            f"        raise LengthMismatch({self.expected}, len(payload))\n"
            "    v = unpack(payload)\n"
            f"    return tnew(MTData, ({counter}, {{{', '.join(parts)}}}))\n"
        )
        env = {
            "unpack": self._struct.unpack, "tnew": tuple.__new__, "SD": SensorData, "MTData": MTData,
            "LengthMismatch": LengthMismatch, "F1220": _F1220, "F1632": _F1632, "raw_temp": _raw_temp,
        }
        exec(src, env)  # only our own format strings and integers go into src
        fn = env["decode"]
        fn.__doc__ = MTDataCodec.decode.__doc__
        return fn

    def decode(self, payload: bytes | bytearray | memoryview) -> MTData:
        """Decode one payload; raises ``LengthMismatch`` if its length is not ``expected``."""
        if len(payload) != self.expected:
            raise LengthMismatch(self.expected, len(payload))
        v = self._struct.unpack(payload)
        if self.xbus:
            counter: int | None = v[0]
        else:
            counter = v[self._counter_index] if self._counter_index >= 0 else None
        sensors: dict[int, SensorData] = {}
        for bid, steps, raw_temp in self._devices:
            out: list = [None] * 8
            for slot, start, count, conv in steps:
                if conv == 0:
                    out[slot] = v[start] if slot == 6 else v[start : start + count]
                elif conv == 1:
                    vals = tuple(x / _F1220 for x in v[start : start + count])
                    out[slot] = vals[0] if slot == 6 else vals
                else:
                    vals = tuple(v[k + 1] + v[k] / _F1632 for k in range(start, start + 2 * count, 2))
                    out[slot] = vals[0] if slot == 6 else vals
            if raw_temp:
                out[6] = _raw_temp(out[7][9])
            sensors[bid] = SensorData._make(out)
        return MTData(counter, sensors)

    def encode(self, counter: int, sensors: Sequence[SensorData]) -> bytes:
        """The payload for ``counter`` and one ``SensorData`` per device (fields the layout needs).

        Fields the layout carries but ``SensorData`` has no slot for (aux, status, position ...)
        are sent as zeros. Fixed-point values are rounded and clamped to their range.
        """
        if len(sensors) != len(self._plan):
            raise ValueError(f"{len(sensors)} SensorData given for {len(self._plan)} devices")
        vals: list = []
        if self.xbus:
            vals.append(counter & 0xFFFF)
        for bid, (plan, sd) in enumerate(zip(self._plan, sensors, strict=True), start=1):
            for name, count, kind, conv in plan:
                if name == "counter":
                    vals.append(counter & 0xFFFF)
                    continue
                if name not in _SLOT:
                    vals.extend([b"\0" * count] if kind == "bytes" else [0] * count * (2 if conv == 2 else 1))
                    continue
                x = sd[_SLOT[name]]
                if x is None:
                    raise ValueError(f"device {bid}: its output mode needs {name!r}, which is None")
                seq: tuple[float, ...] = (x,) if name == "temp" else tuple(x)  # type: ignore[arg-type,assignment]
                if len(seq) != count:
                    raise ValueError(f"device {bid}: {name!r} needs {count} values, got {len(seq)}")
                if kind == "u16":
                    vals.extend(int(e) & 0xFFFF for e in seq)
                elif conv == 0:
                    vals.extend(float(e) for e in seq)
                elif conv == 1:
                    vals.extend(min(max(round(e * _F1220), _I32_MIN), _I32_MAX) for e in seq)
                else:
                    for e in seq:
                        t = min(max(round(e * _F1632), _I48_MIN), _I48_MAX)
                        vals.extend((t & 0xFFFFFFFF, t >> 32))
        return self._struct.pack(*vals)


@lru_cache(maxsize=128)
def _codec(layouts: tuple[tuple[int, int], ...], xbus: bool) -> MTDataCodec:
    return MTDataCodec(layouts, xbus)


def codec_for(devices: Sequence[DeviceSetup], xbus: bool = True) -> MTDataCodec:
    """The (cached) compiled codec for these devices. ``UnsupportedLayout`` if a mode is unknown."""
    return _codec(tuple((d.output_mode, d.output_settings) for d in devices), bool(xbus))


def decode_mtdata(payload: bytes, devices: Sequence[DeviceSetup], xbus: bool = True) -> MTData:
    """Decode an MTData payload for ``devices`` (Configuration order). Raises ``LengthMismatch``."""
    return codec_for(devices, xbus).decode(payload)


def encode_mtdata(
    counter: int, sensors: Sequence[SensorData], devices: Sequence[DeviceSetup], xbus: bool = True
) -> bytes:
    """The MTData payload (wrap it with ``encode_frame(0xFF, MID.MTData, ...)``)."""
    return codec_for(devices, xbus).encode(counter, sensors)
