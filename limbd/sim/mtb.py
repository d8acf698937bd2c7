"""Write a ``.mtb`` log from a ``SimRecording``: what Xsens software writes, byte for byte in form.

Why: ``limbd decode``/``process``/``info`` and the estimator benchmark need recordings that go
through the real protocol path. An ``.mtb`` is the raw concatenation of XBus messages
(CMT ``Cmt2f::writeMessage``): one Configuration (MID 0x0D, BID 0xFF, 98 + 20·N bytes) first,
then one MTData (0x32, BID 0xFF) per sample: the Xbus Master's u16 sample counter followed by
one block per sensor in bus order. No eMTS is written (the simulated MTx has no encrypted
calibration record), and no timestamps: the Configuration's date/time fields are fixed, so the
same recording always gives the same bytes.

Bus order follows the default ``[segments]`` config: BID 1 thigh, 2 shank, 3 foot.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from limbd.sim.recording import SimRecording
from limbd.xbus.calibration import si_to_raw
from limbd.xbus.config import (
    MODE_CALIB,
    MODE_ORIENT,
    MODE_RAW,
    MODE_TEMP,
    SET_FORMAT_DOUBLE,
    SET_FORMAT_FLOAT,
    SET_FORMAT_FP1220,
    SET_FORMAT_FP1632,
    SET_ORIENT_EULER,
    SET_ORIENT_MATRIX,
    SET_ORIENT_QUAT,
    Configuration,
    DeviceSetup,
    period_for_rate,
)
from limbd.xbus.frame import encode_frame
from limbd.xbus.messages import configuration_payload
from limbd.xbus.mid import MID
from limbd.xbus.mtdata import SensorData, codec_for

BUS_ORDER: tuple[str, str, str] = ("thigh", "shank", "foot")
MASTER_ID = 0x00135A01  # XM type nibble (bits 23..20 = 0x1)
DEVICE_IDS: tuple[int, int, int] = (0x00321F07, 0x00321F08, 0x00321F09)  # MTx on Xbus (0x0032xxxx)
DATE, TIME = b"20261212", b"12000000"  # fixed: the file must not depend on when it was written
TEMPERATURE_C = 25.0

_FORMATS = {"float": SET_FORMAT_FLOAT, "fp1220": SET_FORMAT_FP1220, "fp1632": SET_FORMAT_FP1632,
            "double": SET_FORMAT_DOUBLE}
_ORIENT = {"quat": SET_ORIENT_QUAT, "euler": SET_ORIENT_EULER, "matrix": SET_ORIENT_MATRIX}


def output_setup(
    output: str = "calibrated", data_format: str = "float", orientation: str | None = None,
    temperature: bool = False,
) -> tuple[int, int]:
    """(output mode, output settings) for every MTx; the per-sensor counter is off (Xbus rule)."""
    if output == "raw":
        if orientation or temperature:
            raise ValueError("raw output cannot be combined with orientation or temperature")
        return MODE_RAW, 0
    if output != "calibrated":
        raise ValueError(f"output must be 'calibrated' or 'raw', not {output!r}")
    if data_format not in _FORMATS:
        raise ValueError(f"data_format must be one of {', '.join(_FORMATS)}, not {data_format!r}")
    mode = MODE_CALIB | (MODE_ORIENT if orientation else 0) | (MODE_TEMP if temperature else 0)
    settings = _FORMATS[data_format]
    if orientation:
        if orientation not in _ORIENT:
            raise ValueError(f"orientation must be one of {', '.join(_ORIENT)}, not {orientation!r}")
        settings |= _ORIENT[orientation]
    return mode, settings


def configuration_for(rate_hz: float, mode: int, settings: int, n: int = 3) -> Configuration:
    """The Configuration an Xbus Master with ``n`` MTx in this mode would report."""
    devices = tuple(DeviceSetup.for_output(DEVICE_IDS[i] if i < 3 else 0x00321F07 + i, mode, settings)
                    for i in range(n))
    return Configuration(master_id=MASTER_ID, period=period_for_rate(rate_hz), date=DATE, time=TIME,
                         devices=devices)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ], axis=-1)


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Wire order a..i = R_GS column by column (the sensor x, y, z axes in G)."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
        2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x),
        2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1)


def _quat_to_euler_deg(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (Z-Y-X, degrees) as an MTx reports them."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.degrees(np.stack([roll, pitch, yaw], axis=-1))


def mtb_frames(
    rec: SimRecording, output: str = "calibrated", data_format: str = "float",
    orientation: str | None = None, temperature: bool = False, segments: Sequence[str] = BUS_ORDER,
    counter_start: int = 0, earth_frame: bool = False,
) -> list[bytes]:
    """The frames of the log: ``[Configuration, MTData, MTData, ...]``.

    Orientation outputs are the recording's ``q_sensor`` (sensor→world, as the emulator sends
    them); ``earth_frame=True`` rotates them into the Xsens earth frame (X magnetic north, Z up)
    with ``q_earth_from_world``, as a real MTx would report. Euler = roll, pitch, yaw in degrees
    (R = Rz·Ry·Rx); the matrix goes on the wire as R_GS column by column (MT0100P §4.3.3), the
    same convention as ``limbd.sim.device``.
    """
    mode, settings = output_setup(output, data_format, orientation, temperature)
    cfg = configuration_for(rec.rate_hz, mode, settings, len(segments))
    frames = [encode_frame(0xFF, MID.Configuration, configuration_payload(cfg))]
    codec = codec_for(cfg.devices, xbus=True)
    per_seg: list[list[SensorData]] = []
    for seg in segments:
        acc, gyr, mag = rec.acc[seg], rec.gyr[seg], rec.mag[seg]
        if output == "raw":
            rows = [SensorData(raw=si_to_raw(a, g, m, TEMPERATURE_C)) for a, g, m in zip(acc, gyr, mag, strict=True)]
            per_seg.append(rows)
            continue
        q_e = rec.q_sensor[seg]
        if earth_frame:
            q_e = _qmul(np.broadcast_to(rec.q_earth_from_world, q_e.shape), q_e)
        quat = euler = matrix = None
        if orientation == "quat":
            quat = q_e.tolist()
        elif orientation == "euler":
            euler = _quat_to_euler_deg(q_e).tolist()
        elif orientation == "matrix":
            matrix = _quat_to_matrix(q_e).tolist()
        a_l, g_l, m_l = acc.tolist(), gyr.tolist(), mag.tolist()
        rows = []
        for i in range(rec.n):
            rows.append(SensorData(
                acc=tuple(a_l[i]), gyr=tuple(g_l[i]), mag=tuple(m_l[i]),
                quat=tuple(quat[i]) if quat is not None else None,
                euler=tuple(euler[i]) if euler is not None else None,
                matrix=tuple(matrix[i]) if matrix is not None else None,
                temp=TEMPERATURE_C if temperature else None,
            ))
        per_seg.append(rows)
    for i in range(rec.n):
        payload = codec.encode((counter_start + i) & 0xFFFF, [rows[i] for rows in per_seg])
        frames.append(encode_frame(0xFF, MID.MTData, payload))
    return frames


def write_mtb(rec: SimRecording, path: str | Path, **kwargs: object) -> int:
    """Write ``rec`` as an ``.mtb`` log (see ``mtb_frames`` for options); returns the byte count."""
    data = b"".join(mtb_frames(rec, **kwargs))  # type: ignore[arg-type]
    Path(path).write_bytes(data)
    return len(data)


__all__ = ["BUS_ORDER", "DEVICE_IDS", "MASTER_ID", "configuration_for", "mtb_frames", "output_setup", "write_mtb"]
