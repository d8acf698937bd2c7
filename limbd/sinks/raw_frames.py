"""``/xbus/raw`` in an encoding every MCAP viewer decodes: a one-field protobuf message.

Why: until 0.1 each ``/xbus/raw`` message was the bare frame on a schema-less channel with
message encoding ``xbus``, which Foxglove (and Lichtblick) list as a Problem ("Unsupported
encoding xbus"). Now each message is ``limbd.XbusFrame { bytes frame = 1; }`` (message encoding
``protobuf``, schema encoding ``protobuf``, the schema a serialized ``FileDescriptorSet``), so the
channel opens in Foxglove's Raw Messages panel like any other, and any protobuf runtime decodes
it from the file alone. The frame bytes are unchanged inside the field.

Why by hand and not with the ``protobuf`` package: the wire form of one ``bytes`` field is a tag
byte, a varint length and the bytes (2–3 bytes of overhead on a 115-byte frame), and the
descriptor is fixed; a runtime dependency for that is not worth it. ``tests/test_foxglove_compat.py``
checks both against the ``protobuf`` package (a test dependency): the descriptor parses into the
same ``FileDescriptorProto`` that ``descriptor_pb2`` builds, and a frame round-trips through the
generated message class. The ``.proto`` text is ``protocol/schemas/XbusFrame.proto``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

SCHEMA_NAME = "limbd.XbusFrame"
SCHEMA_ENCODING = "protobuf"
MESSAGE_ENCODING = "protobuf"
#: the 0.1 layout: a schema-less channel, each message the bare frame
LEGACY_ENCODING = "xbus"
PROTO_FILE = "limbd/XbusFrame.proto"

_TAG_FRAME = 0x0A  # field 1, wire type 2 (length-delimited)


def _varint(n: int) -> bytes:
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


def _field(number: int, payload: bytes) -> bytes:
    """A length-delimited field (string, bytes, nested message)."""
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _varint_field(number: int, value: int) -> bytes:
    return _varint(number << 3) + _varint(value)


def _file_descriptor_set() -> bytes:
    """``FileDescriptorSet { file: [FileDescriptorProto for XbusFrame.proto] }``, serialized."""
    frame_field = (  # FieldDescriptorProto
        _field(1, b"frame")  # name
        + _varint_field(3, 1)  # number
        + _varint_field(4, 1)  # label: LABEL_OPTIONAL
        + _varint_field(5, 12)  # type: TYPE_BYTES
        + _field(10, b"frame")  # json_name
    )
    message = _field(1, b"XbusFrame") + _field(2, frame_field)  # DescriptorProto
    file = (  # FileDescriptorProto
        _field(1, PROTO_FILE.encode())  # name
        + _field(2, b"limbd")  # package
        + _field(4, message)  # message_type
        + _field(12, b"proto3")  # syntax
    )
    return _field(1, file)


#: the schema record's data: a serialized ``google.protobuf.FileDescriptorSet``
DESCRIPTOR_SET: bytes = _file_descriptor_set()
#: length prefix -> the tag and varint header, for every length a frame can have (<= 65535 + 7)
_HEADERS: dict[int, bytes] = {}


def encode(frame: bytes) -> bytes:
    """One ``limbd.XbusFrame`` message holding ``frame``."""
    n = len(frame)
    head = _HEADERS.get(n)
    if head is None:
        head = bytes((_TAG_FRAME,)) + _varint(n)
        if len(_HEADERS) < 1024:
            _HEADERS[n] = head
    return head + frame


class DirectRawWriter:
    """``/xbus/raw`` frames straight into the compiled MCAP writer's channel (``process --out``).

    Why: offline, the raw frames are most of a recording's messages (one per sample), and passing
    each through the recorder's ``write_encoded`` cost one more Python call per frame, about a
    tenth of the processing loop (issue 25). While its compiled writer is open, the recorder
    hands out one of these; what it wrote is reported back every ``BATCH`` frames, when the
    recorder also checks the writer's health (the compiled writer does not raise at ``log``).
    """

    #: frames between two reports to the recorder (its count, its health check)
    BATCH: Final = 1024

    def __init__(self, log: Callable[..., object], on_batch: Callable[[int], None]) -> None:
        self._log = log
        self._on_batch = on_batch
        self.unreported = 0

    def write(self, frame: bytes, log_time: int) -> None:
        """One frame as received, logged at ``log_time`` (ns) as a ``limbd.XbusFrame``."""
        self._log(encode(frame), log_time=log_time)
        self.unreported += 1
        if self.unreported >= self.BATCH:
            self.report()

    def report(self) -> None:
        """Hand the count of frames written since the last report to the recorder."""
        n, self.unreported = self.unreported, 0
        if n:
            self._on_batch(n)


def decode(data: bytes) -> bytes:
    """The frame inside one ``limbd.XbusFrame`` message (unknown fields skipped, the last
    ``frame`` wins, as protobuf parsers do); ``ValueError`` on malformed bytes."""
    frame = b""
    i, end = 0, len(data)
    while i < end:
        key, i = _read_varint(data, i)
        wire = key & 7
        if wire == 2:
            n, i = _read_varint(data, i)
            if i + n > end:
                raise ValueError("limbd.XbusFrame: field runs past the end of the message")
            if key >> 3 == 1:
                frame = bytes(data[i : i + n])
            i += n
        elif wire == 0:
            _, i = _read_varint(data, i)
        elif wire == 1:
            i += 8
        elif wire == 5:
            i += 4
        else:
            raise ValueError(f"limbd.XbusFrame: unsupported wire type {wire}")
    if i > end:
        raise ValueError("limbd.XbusFrame: truncated message")
    return frame


def _read_varint(data: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        if i >= len(data) or shift > 63:
            raise ValueError("limbd.XbusFrame: truncated varint")
        b = data[i]
        i += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, i
        shift += 7


def frame_of(message_encoding: str, data: bytes) -> bytes:
    """The Xbus frame of one recorded ``/xbus/raw`` message, in either layout."""
    if message_encoding == MESSAGE_ENCODING:
        return decode(data)
    return bytes(data)  # LEGACY_ENCODING: the bare frame
