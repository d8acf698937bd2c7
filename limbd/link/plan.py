"""What each MTx is asked to output: ``[device]`` config -> output mode + output settings words.

Kept apart from the session so the link budget can be computed (and a bad plan refused) without a
device. The bit values (xbus-protocol.md §4.1, §4.2) and the block length come from
``limbd.xbus.config``, so the encoder, the decoder and the budget can never disagree about sizes.

Per-sensor sample counters are always **off** (timestamp bits 1-0 cleared): on an Xbus Master the
XM puts one counter in front of all blocks, and a sensor that adds its own makes its block 2 bytes
longer than the decoders expect (MTComm example ``doMtSettings``; CMT3 ``setDeviceMode2``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from limbd.xbus.config import MODE_CALIB as MODE_CALIBRATED
from limbd.xbus.config import MODE_ORIENT as MODE_ORIENTATION
from limbd.xbus.config import (
    MODE_RAW,
    SET_FORMAT_FLOAT,
    SET_FORMAT_FP1220,
    SET_FORMAT_FP1632,
    SET_ORIENT_QUAT,
    block_length,
)
from limbd.xbus.config import MODE_TEMP as MODE_TEMPERATURE
from limbd.xbus.config import SET_TIMESTAMP_MASK as SETTINGS_TIMESTAMP_MASK

__all__ = ["MODE_CALIBRATED", "MODE_ORIENTATION", "MODE_RAW", "MODE_TEMPERATURE", "SETTINGS_TIMESTAMP_MASK",
           "OutputPlan", "clear_timestamp", "describe_output"]

#: ``[device] data_format`` -> output settings format bits (§4.2)
FORMAT_BITS = {"float": SET_FORMAT_FLOAT, "fixed12.20": SET_FORMAT_FP1220, "fixed16.32": SET_FORMAT_FP1632}


def clear_timestamp(settings: int) -> int:
    """Output settings with the sensor's own sample-counter / timestamp bits removed."""
    return settings & ~SETTINGS_TIMESTAMP_MASK & 0xFFFFFFFF


@dataclass(frozen=True)
class OutputPlan:
    """The same output for every MTx on the bus (their blocks may differ in principle; ours don't).

    ``output`` is ``"calibrated"`` (acc + gyr + mag from the firmware's temperature-compensated
    calibration; optional quaternion and temperature) or ``"raw"`` (the 16-bit ADC words incl.
    temperature, calibrated on the host; cannot be combined with other outputs, device rule).
    """

    output: str = "calibrated"
    data_format: str = "float"
    orientation: bool = False
    temperature: bool = False

    def __post_init__(self) -> None:
        if self.output not in ("calibrated", "raw"):
            raise ValueError(f"output must be 'calibrated' or 'raw', not {self.output!r}")
        if self.data_format not in FORMAT_BITS:
            raise ValueError(f"data_format must be one of {', '.join(FORMAT_BITS)}, not {self.data_format!r}")
        if self.output == "raw" and (self.orientation or self.temperature):
            raise ValueError("output 'raw' cannot be combined with orientation or temperature (device rule)")

    @classmethod
    def from_device_config(cls, device: Any) -> OutputPlan:
        """From a ``limbd.config.DeviceConfig`` (duck-typed: anything with the four fields)."""
        return cls(output=device.output, data_format=device.data_format,
                   orientation=bool(device.orientation), temperature=bool(device.temperature))

    @property
    def mode(self) -> int:
        """The SetOutputMode word."""
        if self.output == "raw":
            return MODE_RAW
        mode = MODE_CALIBRATED
        if self.orientation:
            mode |= MODE_ORIENTATION
        if self.temperature:
            mode |= MODE_TEMPERATURE
        return mode

    @property
    def settings(self) -> int:
        """The SetOutputSettings word: chosen format, quaternion, all of acc/gyr/mag, no counter."""
        if self.output == "raw":
            return 0
        return clear_timestamp(FORMAT_BITS[self.data_format] | SET_ORIENT_QUAT)

    @property
    def block_length(self) -> int:
        """Bytes of one sensor's block in MTData (the protocol module's own arithmetic)."""
        return int(block_length(self.mode, self.settings))

    def describe(self) -> str:
        """Short human form, e.g. ``calibrated+orientation float``."""
        if self.output == "raw":
            return "raw"
        parts = ["calibrated"]
        if self.orientation:
            parts.append("orientation")
        if self.temperature:
            parts.append("temperature")
        return f"{'+'.join(parts)} {self.data_format}"

    def to_dict(self) -> dict[str, Any]:
        return {"output": self.output, "data_format": self.data_format, "orientation": self.orientation,
                "temperature": self.temperature, "mode": self.mode, "settings": self.settings}


def describe_output(mode: int, settings: int) -> str:
    """A device's mode/settings words in words, e.g. ``calibrated+orientation(quaternion) float``.

    For ``limbd probe``: flags a per-sensor sample counter, which must be off on an Xbus Master.
    """
    if mode == 0:
        return "none"
    parts = []
    if mode & MODE_RAW:
        parts.append("raw")
    if mode & MODE_TEMPERATURE:
        parts.append("temperature")
    if mode & MODE_CALIBRATED:
        off = [n for n, bit in (("acc", 0x10), ("gyr", 0x20), ("mag", 0x40)) if settings & bit]
        parts.append("calibrated" + (f"(no {','.join(off)})" if off else ""))
    if mode & MODE_ORIENTATION:
        kind = {0x0: "quaternion", 0x4: "euler", 0x8: "matrix"}.get(settings & 0xC, "reserved")
        parts.append(f"orientation({kind})")
    other = mode & ~(MODE_RAW | MODE_TEMPERATURE | MODE_CALIBRATED | MODE_ORIENTATION)
    if other:
        parts.append(f"other 0x{other:04X}")
    text = "+".join(parts)
    if not mode & MODE_RAW:
        fmt = {v: k for k, v in FORMAT_BITS.items()}.get(settings & 0x300, "double")
        text += f" {fmt}"
    ts = settings & SETTINGS_TIMESTAMP_MASK
    if ts:
        text += " +own sample counter" if ts == 1 else f" +timestamp mode {ts}"
    return text
