"""``.mtb`` logs written from a SimRecording decode, through limbd.xbus, back to the recording."""

from __future__ import annotations

import numpy as np
import pytest

from limbd.sim.gait import generate
from limbd.sim.mtb import BUS_ORDER, mtb_frames, write_mtb
from limbd.xbus.calibration import raw_to_si
from limbd.xbus.frame import Frame, FrameReader
from limbd.xbus.messages import parse_configuration
from limbd.xbus.mid import MID
from limbd.xbus.stream import Sample, XbusStream


@pytest.fixture(scope="module")
def rec():
    return generate("stairs_up", 100.0, seed=2)


def _decode(data: bytes) -> tuple[list[Frame], list[Sample]]:
    reader = FrameReader()
    items = reader.feed(data) + reader.close()
    frames = [f for f in items if isinstance(f, Frame)]
    assert len(frames) == len(items)  # no anomalies at all
    stream = XbusStream()
    samples = [ev for f in frames for ev in stream.feed(f) if isinstance(ev, Sample)]
    return frames, samples


def test_configuration_first_then_one_mtdata_per_sample(rec, tmp_path) -> None:
    path = tmp_path / "x.mtb"
    size = write_mtb(rec, path)
    data = path.read_bytes()
    assert size == len(data)
    frames, samples = _decode(data)
    conf = frames[0]
    assert (conf.bid, conf.mid, len(conf.data)) == (0xFF, MID.Configuration, 98 + 20 * 3)
    cfg = parse_configuration(conf)
    assert cfg.xbus and len(cfg.devices) == 3 and cfg.period == 1152
    assert all(d.data_length == 36 for d in cfg.devices)
    assert all((f.bid, f.mid) == (0xFF, MID.MTData) for f in frames[1:])
    assert len(samples) == rec.n
    assert [s.counter for s in samples] == list(range(rec.n))
    for bid, seg in enumerate(BUS_ORDER, start=1):
        acc = np.array([s.sensors[bid].acc for s in samples])
        gyr = np.array([s.sensors[bid].gyr for s in samples])
        mag = np.array([s.sensors[bid].mag for s in samples])
        assert np.array_equal(acc, rec.acc[seg].astype(np.float32).astype(float))
        assert np.array_equal(gyr, rec.gyr[seg].astype(np.float32).astype(float))
        assert np.array_equal(mag, rec.mag[seg].astype(np.float32).astype(float))
    assert write_mtb(rec, tmp_path / "y.mtb") == size and (tmp_path / "y.mtb").read_bytes() == data


def test_orientation_world_or_mtx_earth_frame(rec) -> None:
    _, plain = _decode(b"".join(mtb_frames(rec, orientation="quat")))
    for bid, seg in enumerate(BUS_ORDER, start=1):  # default: q_sensor as is (like the emulator)
        assert np.abs(np.array([s.sensors[bid].quat for s in plain]) - rec.q_sensor[seg]).max() < 1e-6
    _, samples = _decode(b"".join(mtb_frames(rec, orientation="quat", earth_frame=True)))
    qe = rec.q_earth_from_world
    for bid, seg in enumerate(BUS_ORDER, start=1):
        got = np.array([s.sensors[bid].quat for s in samples])
        w1, x1, y1, z1 = qe
        w2, x2, y2, z2 = rec.q_sensor[seg].T
        want = np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=1)
        assert np.abs(got - want).max() < 1e-6
    # the earth frame's X is magnetic north: the field's horizontal part points along +X there
    m_e = rec.info["spec"].mag_world()
    yaw = np.radians(rec.info["spec"].mag_north_deg)
    assert np.allclose([m_e[0] * np.cos(yaw) + m_e[1] * np.sin(yaw), -m_e[0] * np.sin(yaw) + m_e[1] * np.cos(yaw)],
                       [np.hypot(m_e[0], m_e[1]), 0.0])


@pytest.mark.parametrize(
    "kw",
    [{"orientation": "euler"}, {"orientation": "matrix"}, {"data_format": "fp1220"}, {"data_format": "fp1632"},
     {"data_format": "double", "orientation": "quat", "temperature": True}],
)
def test_other_modes_decode(rec, kw) -> None:
    _, samples = _decode(b"".join(mtb_frames(rec, **kw)))
    assert len(samples) == rec.n
    tol = {"fp1220": 2.0**-19, "fp1632": 1e-9, "double": 1e-12}.get(kw.get("data_format", "float"), 1e-5)
    got = np.array([s.sensors[3].acc for s in samples])
    assert np.abs(got - rec.acc["foot"]).max() <= max(tol, 1e-5 * 50)
    if kw.get("orientation") == "euler":
        assert np.array([s.sensors[1].euler for s in samples]).shape == (rec.n, 3)
    if kw.get("orientation") == "matrix":
        m = np.array([s.sensors[2].matrix for s in samples]).reshape(-1, 3, 3)
        assert np.abs(m @ m.transpose(0, 2, 1) - np.eye(3)).max() < 1e-5
        # rows on the wire are the columns of R_GS: row 2 = the sensor z axis in world
        w, x, y, z = rec.q_sensor["shank"].T
        z_axis = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)
        assert np.abs(m[:, 2] - z_axis).max() < 1e-5


def test_raw_mode_round_trips_through_the_default_calibration(rec) -> None:
    _, samples = _decode(b"".join(mtb_frames(rec, output="raw")))
    raw = np.array([s.sensors[3].raw for s in samples])
    acc, gyr, _mag, temp = raw_to_si(raw)
    assert np.abs(acc - rec.acc["foot"]).max() < 0.01
    assert np.abs(gyr - rec.gyr["foot"]).max() < 0.01
    assert np.abs(temp - 25.0).max() < 0.01


def test_counter_wraps(rec) -> None:
    short = generate("standstill", 100.0)
    _, samples = _decode(b"".join(mtb_frames(short, counter_start=65530)))
    wire = [s.wire_counter for s in samples[:10]]
    assert wire == [65530, 65531, 65532, 65533, 65534, 65535, 0, 1, 2, 3]
    assert [s.counter for s in samples[:10]] == list(range(65530, 65540))
