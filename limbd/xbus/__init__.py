"""The legacy Xsens MT / Xbus Master binary protocol, sans-IO: bytes in, frames and messages out.

``FrameReader`` (bytes → ``Frame``/``Anomaly``) → ``XbusStream`` (frames → ``Sample``/``Message``/
``Anomaly``); ``messages`` builds every command and parses every reply. No I/O, no clocks, no
threads anywhere in this package (see docs/architecture.md).
"""

from limbd.xbus.config import Configuration, DeviceSetup, block_length, period_for_rate, rate_for_period
from limbd.xbus.frame import Anomaly, Frame, FrameReader, encode_frame
from limbd.xbus.mid import MID
from limbd.xbus.mtdata import LengthMismatch, MTData, SensorData, decode_mtdata, encode_mtdata
from limbd.xbus.stream import Message, Sample, XbusStream

__all__ = [
    "MID",
    "Anomaly",
    "Configuration",
    "DeviceSetup",
    "Frame",
    "FrameReader",
    "LengthMismatch",
    "MTData",
    "Message",
    "Sample",
    "SensorData",
    "XbusStream",
    "block_length",
    "decode_mtdata",
    "encode_frame",
    "encode_mtdata",
    "period_for_rate",
    "rate_for_period",
]
