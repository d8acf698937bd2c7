"""Decode a raw XBus byte stream or an .mtb log into one JSON object per line, in stream order.

FILE is a raw capture of the serial line or an Xsens .mtb log (concatenated messages, the
Configuration before the data); "-" reads stdin. MTData lines carry "counter" (as on the wire)
and "sensors" keyed by bus id ("1", "2", ...) with acc, gyr, mag, quat, euler, matrix, temp,
raw as the devices send them. Other messages: "mid", "bid", "name" and their decoded fields.
Anomalies: {"anomaly": garbage|checksum|truncated|length_mismatch|gap|device_error, "offset":
byte offset, ...details}. --summary prints counts instead (one or the other: both is a usage
error). Exit 0 once the file was read,
whatever it held; 2 if it cannot be opened.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from typing import IO, Any

from limbd.errors import UsageError
from limbd.xbus.frame import Anomaly, FrameReader
from limbd.xbus.mtdata import SensorData
from limbd.xbus.stream import Message, Sample, XbusStream

CHUNK = 64 * 1024
_FIELDS = SensorData._fields


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help='raw XBus stream or .mtb log; "-" for stdin')
    # one output or the other: --summary replaces the lines, so asking for both is a usage error
    # (exit 2) rather than one of them silently dropped
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--jsonl", action="store_true", help="one JSON object per line (the default)")
    what.add_argument("--summary", action="store_true", help="print counts instead of every message "
                                                                "(not with --jsonl)")


def sensor_json(sd: SensorData) -> dict[str, Any]:
    """The present fields of one sensor block, tuples as lists."""
    out: dict[str, Any] = {}
    for name, value in zip(_FIELDS, sd, strict=True):
        if value is not None:
            out[name] = value if name == "temp" else list(value)
    return out


def event_json(ev: Sample | Message | Anomaly) -> dict[str, Any]:
    """The ``limbd decode`` line of one ``XbusStream`` event."""
    if isinstance(ev, Sample):
        return {
            "counter": ev.wire_counter,
            "sensors": {str(bid): sensor_json(sd) for bid, sd in ev.sensors.items()},
            "offset": ev.offset,
        }
    if isinstance(ev, Message):
        return {**ev.fields, "offset": ev.frame.offset}
    return {"anomaly": ev.kind, "offset": ev.offset, **ev.detail}


def _finite(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    return obj


def _dumps(obj: dict[str, Any]) -> str:
    try:
        return json.dumps(obj, allow_nan=False, separators=(",", ":"))
    except ValueError:  # NaN/inf in device data: strict JSON has no such numbers
        return json.dumps(_finite(obj), separators=(",", ":"))


def _open(path: str) -> IO[bytes]:
    if path == "-":
        return sys.stdin.buffer
    try:
        return open(path, "rb")
    except OSError as exc:
        raise UsageError(f"cannot open {path}: {exc.strerror or exc}") from None


def _chunks(f: IO[bytes]):
    read = getattr(f, "read1", f.read)  # read1: a pipe's data as soon as it is there
    while True:
        chunk = read(CHUNK)
        if not chunk:
            return
        yield chunk


class _Tally:
    """What ``--summary`` counts."""

    def __init__(self) -> None:
        self.names: Counter[str] = Counter()
        self.anomalies: Counter[str] = Counter()
        self.samples = 0
        self.first: int | None = None
        self.last: int | None = None

    def add(self, ev: Sample | Message | Anomaly) -> None:
        if isinstance(ev, Sample):
            self.samples += 1
            if self.first is None:
                self.first = ev.wire_counter
            self.last = ev.wire_counter
        elif isinstance(ev, Message):
            self.names[ev.fields["name"]] += 1
        else:
            self.anomalies[ev.kind] += 1


def run(args: argparse.Namespace) -> int:
    f = _open(args.file)
    reader = FrameReader(patient=True)  # a file or a pipe: the bytes that settle a doubt will come
    stream = XbusStream()
    tally = _Tally() if args.summary else None
    out = sys.stdout

    def emit(items: list) -> None:
        if tally is not None:
            for item in items:
                for ev in stream.feed(item):
                    tally.add(ev)
            return
        lines = [_dumps(event_json(ev)) for item in items for ev in stream.feed(item)]
        if lines:
            out.write("\n".join(lines) + "\n")

    try:
        for chunk in _chunks(f):
            emit(reader.feed(chunk))
        emit(reader.close())
    finally:
        if f is not sys.stdin.buffer:
            f.close()
    if tally is not None:
        cfg = stream.configuration
        report = {
            "file": args.file,
            "bytes": reader.stats.bytes,
            "frames": reader.stats.frames,
            "samples": tally.samples,
            "missing_samples": stream.stats.missing,
            "first_counter": tally.first,
            "last_counter": tally.last,
            "messages": dict(sorted(tally.names.items())),
            "anomalies": dict(sorted(tally.anomalies.items())),
            "undecoded": stream.stats.undecoded,
            "devices": len(cfg.devices) if cfg else None,
            "sample_rate_hz": stream.sample_rate_hz,
            "reader": reader.stats.as_dict(),
            "stream": stream.stats.as_dict(),
        }
        out.write(json.dumps(_finite(report), indent=2) + "\n")
    out.flush()
    return 0
