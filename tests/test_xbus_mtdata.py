"""MTData layouts: every output mode × format round-trips; lengths are checked, never crash."""

from __future__ import annotations

import itertools
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from limbd.xbus import config as c
from limbd.xbus.mtdata import LengthMismatch, SensorData, decode_mtdata, encode_mtdata

FORMATS = [c.SET_FORMAT_FLOAT, c.SET_FORMAT_FP1220, c.SET_FORMAT_FP1632, c.SET_FORMAT_DOUBLE]
ORIENTS = [c.SET_ORIENT_QUAT, c.SET_ORIENT_EULER, c.SET_ORIENT_MATRIX]
DISABLES = [0, c.SET_NO_ACC, c.SET_NO_GYR, c.SET_NO_MAG, c.SET_NO_ACC | c.SET_NO_MAG,
            c.SET_NO_GYR | c.SET_NO_MAG]
MODES = [c.MODE_TEMP, c.MODE_CALIB, c.MODE_ORIENT, c.MODE_TEMP | c.MODE_CALIB, c.MODE_CALIB | c.MODE_ORIENT,
         c.MODE_TEMP | c.MODE_CALIB | c.MODE_ORIENT, c.MODE_TEMP | c.MODE_ORIENT, c.MODE_RAW]


def _sample(mode: int, settings: int, k: float = 1.0) -> SensorData:
    """Values exactly representable in every format (multiples of 1/16, small)."""
    calib = mode & c.MODE_CALIB
    orient = mode & c.MODE_ORIENT and settings & c.SET_ORIENT_MASK
    raw = (100, 200, 300, 400, 500, 600, 700, 800, 900, 0xE6F0) if mode & c.MODE_RAW else None
    return SensorData(
        acc=(0.5 * k, -9.8125, 2.0) if calib and not settings & c.SET_NO_ACC else None,
        gyr=(0.0625, -0.125, 1.5 * k) if calib and not settings & c.SET_NO_GYR else None,
        mag=(0.25, 0.5, -0.75) if calib and not settings & c.SET_NO_MAG else None,
        quat=(1.0, 0.0, -0.5, 0.25) if mode & c.MODE_ORIENT and orient == c.SET_ORIENT_QUAT else None,
        euler=(10.5, -20.25, 179.0) if orient == c.SET_ORIENT_EULER else None,
        matrix=tuple(float(i) / 8 - 0.5 for i in range(9)) if orient == c.SET_ORIENT_MATRIX else None,
        temp=21.5 if mode & c.MODE_TEMP else (-25.0625 if raw else None),
        raw=raw,
    )


@pytest.mark.parametrize(
    ("mode", "fmt", "orient", "disable"), list(itertools.product(MODES, FORMATS, ORIENTS, DISABLES))
)
def test_every_mode_format_round_trips(mode: int, fmt: int, orient: int, disable: int) -> None:
    settings = fmt | orient | disable
    length = c.block_length(mode, settings)
    vsize = c.VALUE_SIZE[fmt]
    nvals = 0
    if mode & c.MODE_TEMP:
        nvals += 1
    if mode & c.MODE_CALIB:
        nvals += 3 * sum(not disable & b for b in (c.SET_NO_ACC, c.SET_NO_GYR, c.SET_NO_MAG))
    if mode & c.MODE_ORIENT:
        nvals += {c.SET_ORIENT_QUAT: 4, c.SET_ORIENT_EULER: 3, c.SET_ORIENT_MATRIX: 9}[orient]
    assert length == nvals * vsize + (20 if mode & c.MODE_RAW else 0)
    devs = [c.DeviceSetup.for_output(0x00320000 + i, mode, settings) for i in range(3)]
    sensors = [_sample(mode, settings, k) for k in (1.0, 2.0, -1.0)]
    payload = encode_mtdata(0xBEEF, sensors, devs)
    assert len(payload) == 2 + 3 * length
    got = decode_mtdata(payload, devs)
    assert got.counter == 0xBEEF
    assert got.sensors == {1: sensors[0], 2: sensors[1], 3: sensors[2]}
    # lone MT with its own counter at the end of the block
    lone = [c.DeviceSetup.for_output(0x00300001, mode, settings | c.SET_TIMESTAMP_COUNTER)]
    payload = encode_mtdata(77, sensors[:1], lone, xbus=False)
    assert len(payload) == length + 2 and payload[-2:] == b"\x00\x4d"
    assert decode_mtdata(payload, lone, xbus=False) == (77, {1: sensors[0]})


def test_typical_block_sizes() -> None:
    f = c.SET_FORMAT_FLOAT
    assert c.block_length(c.MODE_CALIB, f) == 36
    assert c.block_length(c.MODE_ORIENT, c.SET_ORIENT_QUAT) == 16
    assert c.block_length(c.MODE_ORIENT, c.SET_ORIENT_EULER) == 12
    assert c.block_length(c.MODE_ORIENT, c.SET_ORIENT_MATRIX) == 36
    assert c.block_length(c.MODE_CALIB | c.MODE_ORIENT, 0) == 52
    assert c.block_length(c.MODE_CALIB | c.MODE_ORIENT, c.SET_ORIENT_EULER) == 48
    assert c.block_length(c.MODE_TEMP | c.MODE_CALIB | c.MODE_ORIENT, 0) == 56
    assert c.block_length(c.MODE_RAW, 0) == 20
    assert c.block_length(c.MODE_CALIB, c.SET_FORMAT_FP1632) == 54


def test_wire_encodings() -> None:
    """The formats of §4.3, checked against hand-packed bytes."""
    dev = [c.DeviceSetup.for_output(1, c.MODE_TEMP, c.SET_FORMAT_FLOAT)]
    assert decode_mtdata(b"\x00\x05" + bytes.fromhex("411CF5C3"), dev).sensors[1].temp == pytest.approx(9.81)
    dev = [c.DeviceSetup.for_output(1, c.MODE_TEMP, c.SET_FORMAT_FP1220)]
    assert decode_mtdata(b"\x00\x05" + struct.pack(">i", -3 * 2**19), dev).sensors[1].temp == -1.5
    dev = [c.DeviceSetup.for_output(1, c.MODE_TEMP, c.SET_FORMAT_FP1632)]
    # 4-byte fraction first, then the 2-byte signed integer part: -1.25 = -2 + 0.75
    assert decode_mtdata(b"\x00\x05" + struct.pack(">Ih", 3 * 2**30, -2), dev).sensors[1].temp == -1.25
    dev = [c.DeviceSetup.for_output(1, c.MODE_RAW, 0)]
    raw = decode_mtdata(b"\x00\x05" + struct.pack(">10H", *range(9), 0xE6F0), dev).sensors[1]
    assert raw.raw == (*range(9), 0xE6F0) and raw.temp == -25.0625


def test_length_mismatch_is_an_exception_with_numbers() -> None:
    devs = [c.DeviceSetup.for_output(1, c.MODE_CALIB, 0)] * 3
    with pytest.raises(LengthMismatch) as exc:
        decode_mtdata(bytes(100), devs)
    assert (exc.value.expected, exc.value.got) == (110, 100)


_f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
_v3 = st.tuples(_f32, _f32, _f32)


@settings(max_examples=150, deadline=None)
@given(
    counter=st.integers(0, 0xFFFF),
    acc=_v3, gyr=_v3, mag=_v3,
    quat=st.tuples(_f32, _f32, _f32, _f32),
    temp=_f32,
    n=st.integers(1, 4),
)
def test_hypothesis_float_round_trip(counter, acc, gyr, mag, quat, temp, n) -> None:
    mode = c.MODE_TEMP | c.MODE_CALIB | c.MODE_ORIENT
    devs = [c.DeviceSetup.for_output(i, mode, 0) for i in range(n)]
    sd = SensorData(acc=acc, gyr=gyr, mag=mag, quat=quat, temp=temp)
    got = decode_mtdata(encode_mtdata(counter, [sd] * n, devs), devs)
    assert got.counter == counter and all(v == sd for v in got.sensors.values())


@settings(max_examples=150, deadline=None)
@given(
    ints=st.lists(st.integers(-(2**31), 2**31 - 1), min_size=9, max_size=9),
    fixed=st.lists(st.integers(-(2**47), 2**47 - 1), min_size=9, max_size=9),
)
def test_hypothesis_fixed_point_round_trip(ints, fixed) -> None:
    d1220 = [c.DeviceSetup.for_output(1, c.MODE_CALIB, c.SET_FORMAT_FP1220)]
    sd = SensorData(acc=tuple(x / 2**20 for x in ints[:3]), gyr=tuple(x / 2**20 for x in ints[3:6]),
                    mag=tuple(x / 2**20 for x in ints[6:]))
    assert decode_mtdata(encode_mtdata(1, [sd], d1220), d1220).sensors[1] == sd
    d1632 = [c.DeviceSetup.for_output(1, c.MODE_CALIB, c.SET_FORMAT_FP1632)]
    sd = SensorData(acc=tuple(x / 2**32 for x in fixed[:3]), gyr=tuple(x / 2**32 for x in fixed[3:6]),
                    mag=tuple(x / 2**32 for x in fixed[6:]))
    got = decode_mtdata(encode_mtdata(1, [sd], d1632), d1632).sensors[1]
    for a, b in zip(got, sd, strict=True):
        if a is not None:
            assert a == pytest.approx(b, rel=1e-15, abs=2**-32)


@settings(max_examples=200, deadline=None)
@given(payload=st.binary(max_size=300), mode=st.sampled_from(MODES), fmt=st.sampled_from(FORMATS))
def test_hypothesis_arbitrary_payload_never_crashes(payload: bytes, mode: int, fmt: int) -> None:
    devs = [c.DeviceSetup.for_output(1, mode, fmt)] * 2
    try:
        decode_mtdata(payload, devs)
    except LengthMismatch:
        assert len(payload) != 2 + 2 * c.block_length(mode, fmt)
