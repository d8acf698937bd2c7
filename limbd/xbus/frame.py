"""Xbus framing (reference §1.2): ``FA BID MID LEN [LENH LENL] DATA CS``, sans-IO.

Why this module is more than ``read(4)``: the link is a Bluetooth serial port that drops and
mangles bytes, and logs are cut anywhere. ``FrameReader`` therefore

* accepts any chunking (one byte at a time works) and any BID, short and extended lengths
  up to 65535 (real MTw logs carry 15410-byte messages);
* after a bad checksum rescans from the byte *after* the bad preamble, never from the claimed
  end, so a garbage ``0xFA`` whose length covers real frames cannot swallow them;
* does not wait for a huge bogus length when the buffer already holds a chain of valid frames
  after the pending header (look-ahead), so one bad byte cannot stall a live stream for 64 KiB;
* rejects a checksum-valid candidate (1 in 256 for garbage) whose span cuts through a complete,
  valid frame that straddles its end and is followed by another preamble;
* counts every anomaly in ``stats`` (plain ints) and reports it in-band, in stream order.

Hot path: ``bytearray.find`` for the preamble, one ``sum`` over the frame for the checksum, no
per-byte Python loops.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, NamedTuple

PREAMBLE = 0xFA
BID_MASTER = 0xFF
BID_BROADCAST = 0x00
BID_FIRST_MT = 0x01
EXT_LEN = 0xFF
MAX_SHORT_LEN = 254
MAX_LEN = 0xFFFF

ANOMALY_KINDS = ("garbage", "checksum", "truncated", "length_mismatch", "gap", "device_error")

_PRE = b"\xfa"
# A pending (incomplete) header is abandoned when this many contiguous valid frames follow it
# inside the buffer: by chance, random payload bytes form such a chain with p ~ 2**-40.
LOOKAHEAD_CHAIN = 3
# How many new bytes must arrive before the look-ahead runs again (bounds the cost of waiting
# for a genuinely long frame fed one byte at a time).
LOOKAHEAD_STEP = 64


class Frame(NamedTuple):
    """One checksum-valid message. ``offset`` = stream offset of its preamble (0 if built).

    A NamedTuple (immutable, like a frozen dataclass) because the reader builds ~10^5 per
    second and tuple construction is several times cheaper.
    """

    bid: int
    mid: int
    data: bytes
    offset: int = 0

    def to_bytes(self) -> bytes:
        """The frame on the wire (short length below 255, extended above)."""
        return encode_frame(self.bid, self.mid, self.data)

    @property
    def size(self) -> int:
        """Bytes this frame occupies on the wire."""
        return len(self.data) + (5 if len(self.data) <= MAX_SHORT_LEN else 7)


class Anomaly(NamedTuple):
    """Something wrong in the stream, reported in-band and in order.

    ``kind`` is one of ``ANOMALY_KINDS``; ``offset`` the stream byte offset it refers to;
    ``detail`` kind-specific facts (``length``, ``claimed_length``, ``missing``, ``code`` ...).
    """

    kind: str
    offset: int
    detail: dict[str, Any]


def checksum(body: bytes | bytearray | memoryview) -> int:
    """The CS byte for ``body`` = BID..last data byte (incl. 0xFF LENH LENL when extended)."""
    return -sum(body) & 0xFF


def encode_frame(bid: int, mid: int, data: bytes = b"") -> bytes:
    """Frame bytes for one message; short LEN below 255, extended (0xFF LENH LENL) above.

    Raises ``ValueError`` for out-of-range BID/MID or data longer than 65535 bytes.
    """
    n = len(data)
    if not (0 <= bid <= 0xFF and 0 <= mid <= 0xFF):
        raise ValueError(f"bid/mid out of range: {bid!r}/{mid!r}")
    if n <= MAX_SHORT_LEN:
        head = bytes((bid, mid, n))
    elif n <= MAX_LEN:
        head = bytes((bid, mid, EXT_LEN, n >> 8, n & 0xFF))
    else:
        raise ValueError(f"payload of {n} bytes exceeds the 65535-byte extended length")
    cs = -(sum(head) + sum(data)) & 0xFF
    return b"\xfa" + head + bytes(data) + bytes((cs,))


@dataclass
class ReaderStats:
    """Plain counters of a ``FrameReader`` (monotonic; copy with ``as_dict``).

    ``resyncs`` = number of garbage runs skipped while hunting for a preamble.
    """

    frames: int = 0
    bytes: int = 0
    garbage_bytes: int = 0
    checksum_errors: int = 0
    truncated: int = 0
    resyncs: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class FrameReader:
    """Incremental frame parser: ``feed(chunk)`` returns the frames and anomalies it completed.

    Never raises on input; call ``close()`` at end of stream to flush what is pending.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]
        self._g_start = -1  # pending garbage run (stream offsets), -1 = none
        self._g_len = 0
        self._la_next = 0  # stream offset (end of buffer) at which the look-ahead runs again
        self._la_head = -1  # stream offset of the header the look-ahead state belongs to
        self.stats = ReaderStats()

    # -- public -------------------------------------------------------------------------
    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame | Anomaly]:
        """Append ``data`` and return every frame/anomaly now decidable, in stream order."""
        if not data:
            return []
        self.stats.bytes += len(data)
        self._buf += data
        out: list[Frame | Anomaly] = []
        self._parse(out, final=False)
        return out

    def close(self) -> list[Frame | Anomaly]:
        """End of stream: a partial frame left over is ``truncated``; frames after it still come out.

        Returns anomalies and, when a truncated header hid complete frames, those frames too.
        """
        out: list[Frame | Anomaly] = []
        self._parse(out, final=True)
        self._flush_garbage(out)
        self._base += len(self._buf)
        self._buf.clear()
        return out

    @property
    def pending(self) -> int:
        """Bytes buffered but not yet decided."""
        return len(self._buf)

    # -- internals ----------------------------------------------------------------------
    def _garbage(self, start: int, stop: int) -> None:
        n = stop - start
        if n <= 0:
            return
        off = self._base + start
        if self._g_start >= 0 and self._g_start + self._g_len == off:
            self._g_len += n
        else:
            # a new run while one is pending cannot happen (runs are flushed before any event)
            self._g_start, self._g_len = off, n
        self.stats.garbage_bytes += n

    def _flush_garbage(self, out: list) -> None:
        if self._g_start >= 0:
            out.append(Anomaly("garbage", self._g_start, {"length": self._g_len}))
            self.stats.resyncs += 1
            self._g_start, self._g_len = -1, 0

    def _frame_end(self, buf: bytearray, i: int, n: int) -> tuple[int, int]:
        """(header length, end) of the candidate at ``i``; end = -1 if the header is incomplete."""
        if n - i < 4:
            return 0, -1
        ln = buf[i + 3]
        if ln != EXT_LEN:
            return 4, i + 5 + ln
        if n - i < 6:
            return 0, -1
        return 6, i + 7 + (buf[i + 4] << 8 | buf[i + 5])

    def _valid_at(self, buf: bytearray, j: int, n: int) -> int:
        """End of a complete checksum-valid frame at ``j``, else -1."""
        if buf[j] != PREAMBLE:
            return -1
        _, end = self._frame_end(buf, j, n)
        if end < 0 or end > n or sum(buf[j + 1 : end]) & 0xFF:
            return -1
        return end

    def _chain(self, buf: bytearray, j: int, n: int, want: int) -> bool:
        """True if ``want`` contiguous valid frames start at ``j``."""
        for _ in range(want):
            end = self._valid_at(buf, j, n)
            if end < 0:
                return False
            j = end
            if j >= n:
                return False
        return True

    def _straddled(self, buf: bytearray, start: int, end: int, n: int) -> bool:
        """Does a valid frame start inside [start, end) and run past ``end``, followed by 0xFA?"""
        j = buf.find(_PRE, start, end)
        while j >= 0:
            fend = self._valid_at(buf, j, n)
            if fend > end and (fend == n or buf[fend] == PREAMBLE):
                return True
            j = buf.find(_PRE, j + 1, end)
        return False

    def _lookahead(self, buf: bytearray, i: int, n: int) -> int:
        """Position of a chain of valid frames after the pending header at ``i``, else -1."""
        j = buf.find(_PRE, i + 1)
        while j >= 0:
            if self._chain(buf, j, n, LOOKAHEAD_CHAIN):
                return j
            j = buf.find(_PRE, j + 1)
        return -1

    def _parse(self, out: list, final: bool) -> None:
        buf = self._buf
        n = len(buf)
        pos = 0
        stats = self.stats
        base = self._base
        find = buf.find
        truncated_reported = False
        while True:
            i = find(_PRE, pos)
            if i < 0:
                self._garbage(pos, n)
                pos = n
                break
            if i > pos:
                self._garbage(pos, i)
            pos = i
            hdr, end = self._frame_end(buf, i, n)
            if end < 0 or end > n:
                if final:
                    if truncated_reported:
                        # a preamble inside the tail of an already-reported truncated frame
                        self._garbage(i, i + 1)
                    else:
                        self._flush_garbage(out)
                        stats.truncated += 1
                        claimed = (end - i - hdr - 1) if end >= 0 else None
                        out.append(
                            Anomaly("truncated", base + i, {"claimed_length": claimed, "available": n - i})
                        )
                        truncated_reported = True
                    pos = i + 1
                    continue
                # wait for more bytes, unless a chain of real frames already follows
                if self._la_head != base + i:
                    self._la_head, self._la_next = base + i, 0
                if base + n >= self._la_next:
                    self._la_next = base + n + LOOKAHEAD_STEP
                    j = self._lookahead(buf, i, n)
                    if j >= 0:
                        self._flush_garbage(out)
                        stats.truncated += 1
                        claimed = end - i - hdr - 1
                        out.append(
                            Anomaly("truncated", base + i, {"claimed_length": claimed, "available": j - i})
                        )
                        self._garbage(i + 1, j)
                        pos = j
                        continue
                break
            bad_cs = sum(buf[i + 1 : end]) & 0xFF
            if not bad_cs and (
                find(_PRE, i + hdr, end - 1) < 0 or not self._straddled(buf, i + hdr, end - 1, n)
            ):
                if self._g_start >= 0:
                    self._flush_garbage(out)
                out.append(Frame(buf[i + 1], buf[i + 2], bytes(buf[i + hdr : end - 1]), base + i))
                stats.frames += 1
                pos = end
            else:
                self._flush_garbage(out)
                stats.checksum_errors += 1
                detail: dict[str, Any] = {"length": end - i - hdr - 1}
                if not bad_cs:
                    detail["reason"] = "span cuts through a valid frame"
                out.append(Anomaly("checksum", base + i, detail))
                pos = i + 1
        if pos:
            del buf[:pos]
            self._base += pos
