"""Xbus framing (reference §1.2): ``FA BID MID LEN [LENH LENL] DATA CS``, sans-IO.

Why this module is more than ``read(4)``: the link is a Bluetooth serial port that drops and
mangles bytes, and logs are cut anywhere. ``FrameReader`` therefore

* accepts any chunking (one byte at a time works) and any BID, short and extended lengths
  up to 65535 (real MTw logs carry 15410-byte messages);
* after a bad checksum rescans from the byte *after* the bad preamble, never from the claimed
  end, so a garbage ``0xFA`` whose length covers real frames cannot swallow them;
* does not wait for a huge bogus length when the buffer already holds a chain of valid frames
  after the pending header (look-ahead), so one bad byte cannot stall a live stream for 64 KiB;
* rejects a checksum-valid candidate (1 in 256 for garbage) whose span is evidently cut
  through real frames (see ``FrameReader._judge``);
* counts every anomaly in ``stats`` (plain ints) and reports it in-band, in stream order.

Hot path: ``bytearray.find`` for the preamble, one C-level pass over the frame for the checksum
(``_cs_bad``), no per-byte Python loops.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, NamedTuple
from zlib import adler32

PREAMBLE = 0xFA
BID_MASTER = 0xFF
BID_BROADCAST = 0x00
BID_FIRST_MT = 0x01
EXT_LEN = 0xFF
MAX_SHORT_LEN = 254
MAX_LEN = 0xFFFF

ANOMALY_KINDS = ("garbage", "checksum", "truncated", "length_mismatch", "gap", "device_error")

_PRE = b"\xfa"
_tuple_new = tuple.__new__


def _cs_bad(body: bytes | bytearray) -> int:
    """Non-zero unless BID..CS sums to 0 mod 256. Adler-32's A = 1 + Σbytes mod 65521 is that
    sum exactly for up to 256 bytes (256·255 < 65521) and ~6x faster than ``sum`` in CPython."""
    if len(body) <= 256:
        return (adler32(body) - 1) & 0xFF
    return sum(body) & 0xFF

# Chain length (contiguous valid frames) that outweighs a checksum-valid candidate whose span
# they cut through; random payload bytes form such a chain with p ~ 2**-40.
LOOKAHEAD_CHAIN = 3
# A recovering reader waits at most this many bytes past a candidate's end for the evidence.
MAX_DEFER = 2048
ACCEPT, REJECT, WAIT = 0, 1, 2
_DEAD, _FOUND, _OPEN = 0, 1, 2


def _plausible_bid(bid: int) -> bool:
    """0xFF (master), 0 (broadcast) or 1..63: every BID a real bus uses (an Awinda master has
    up to 32 trackers). Only a tie-breaker between two checksum-valid readings of the bytes."""
    return bid == BID_MASTER or bid < 64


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

    def __init__(self, patient: bool = False) -> None:
        """``patient``: when recovering from corruption, hold a checksum-valid candidate until
        the bytes that would show it is bogus have arrived (at most ``MAX_DEFER`` more bytes).
        Right for files and continuous streams (``limbd decode``); wrong for request/reply
        exchanges, where the bytes may never come — hence off by default."""
        self._buf = bytearray()
        self._base = 0  # stream offset of _buf[0]
        self._g_start = -1  # pending garbage run (stream offsets), -1 = none
        self._g_len = 0
        # look-ahead behind a pending (incomplete) header, incremental so that a long genuine
        # frame fed one byte at a time costs O(its length): the header it belongs to, where the
        # scan for preambles has got to, and the preambles not yet settled (stream offsets)
        self._la_head = -1
        self._la_scan = 0
        self._la_open: list[int] = []
        self._patient = patient
        self._anchor = -1  # stream offset just after the last frame (a frame there is trusted more)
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
        if end < 0 or end > n or _cs_bad(buf[j + 1 : end]):
            return -1
        return end

    def _chain(self, buf: bytearray, j: int, n: int, want: int) -> bool:
        """True if ``want`` contiguous valid frames start at ``j``."""
        for _ in range(want):
            if j >= n:
                return False
            j = self._valid_at(buf, j, n)
            if j < 0:
                return False
        return True

    def _judge(self, buf: bytearray, i: int, start: int, end: int, n: int, patient: bool) -> int:
        """Verdict on a checksum-valid candidate ending at ``end``: ACCEPT, REJECT or WAIT.

        Two claims compete: the candidate, and a chain of valid frames starting at a preamble
        inside it (``start`` .. ``end - 1``) whose first frame to reach ``end`` is S. The
        candidate loses when S ends exactly where it ends (its span is made of real frames);
        or when S runs past ``end``, no preamble follows the candidate but a valid frame
        follows S (or S ends where the received bytes end); or when the chain is
        ``LOOKAHEAD_CHAIN`` frames long. That is the signature of a truncated frame (a
        Bluetooth drop) or a garbage header whose span covers real frames and whose checksum
        passed by chance (1/256). A genuine frame loses only on two independent 1/256
        coincidences per stray 0xFA in its payload. Tie-breaker: a candidate whose BID no
        device uses (see ``_plausible_bid``) loses to a straddling frame with a plausible one.

        ``patient`` (a patient reader, and a candidate not directly after the previous frame,
        i.e. while recovering): WAIT for the bytes that would settle it, at most ``MAX_DEFER``
        bytes past ``end``.
        """
        cand_plausible = _plausible_bid(buf[i + 1])
        j = buf.find(_PRE, start, end - 1)
        while j >= 0:
            verdict = self._judge_chain(buf, j, end, n, patient, cand_plausible)
            if verdict != ACCEPT:
                return verdict
            j = buf.find(_PRE, j + 1, end - 1)
        return ACCEPT

    def _judge_chain(
        self, buf: bytearray, p: int, end: int, n: int, patient: bool, cand_plausible: bool
    ) -> int:
        count = 0
        crossed = False
        after_candidate_is_pre = buf[end] == PREAMBLE if end < n else False
        while True:
            if p >= n:
                # S ended exactly where the received bytes end
                if crossed and not after_candidate_is_pre:
                    return REJECT
                return WAIT if patient else ACCEPT
            if buf[p] != PREAMBLE:
                return ACCEPT
            _, fe = self._frame_end(buf, p, n)
            if fe < 0 or fe > n:  # incomplete: the evidence is not here yet
                if patient and (fe < 0 or fe - end <= MAX_DEFER):
                    return WAIT
                return ACCEPT
            if _cs_bad(buf[p + 1 : fe]):
                return ACCEPT
            count += 1
            if not cand_plausible and _plausible_bid(buf[p + 1]):
                return REJECT  # a real-looking frame inside beats a candidate with an impossible BID
            if not crossed and fe >= end:
                # S: the BID decides between a plausible and an impossible reading
                s_plausible = _plausible_bid(buf[p + 1])
                if s_plausible != cand_plausible:
                    return REJECT if s_plausible else ACCEPT
                if fe == end:
                    return REJECT
                crossed = True
            elif crossed and not after_candidate_is_pre:
                return REJECT  # a valid frame follows S, none follows the candidate
            if crossed and count >= LOOKAHEAD_CHAIN:
                return REJECT
            p = fe

    def _lookahead(self, buf: bytearray, i: int, n: int, anchored: bool) -> int:
        """Position of evidence that the pending (incomplete) header at ``i`` is bogus, else -1.

        Anchored header (directly after the previous frame: most likely a genuine long frame
        still arriving): two chained valid frames (p ~ 2**-24 per stray 0xFA of a genuine
        payload). Unanchored (after garbage, or the first bytes a fresh reader sees, e.g. the
        tail of a frame cut by a GoToConfig flush followed by the ack): also one valid frame
        ending exactly where the received bytes end — so that a lone ack is not held back
        behind a partial frame that will never complete. Only evidence: the caller rescans
        from ``i + 1`` so that frames before the chain (separated by garbage) are not skipped.
        """
        base = self._base
        if self._la_head != base + i:
            self._la_head, self._la_scan, self._la_open = base + i, base + i + 1, []
        p = self._la_scan - base
        find = buf.find
        opened = self._la_open
        while True:
            q = find(_PRE, p)
            if q < 0:
                break
            opened.append(base + q)
            p = q + 1
        self._la_scan = base + n
        keep = []
        for k, sj in enumerate(opened):
            state = self._evidence(buf, sj - base, n, anchored)
            if state == _FOUND:
                self._la_open = keep + opened[k + 1 :]
                return sj - base
            if state == _OPEN:
                keep.append(sj)
        self._la_open = keep
        return -1

    def _evidence(self, buf: bytearray, j: int, n: int, anchored: bool) -> int:
        """Is the preamble at ``j`` the start of real frames? _FOUND, _DEAD or _OPEN (need bytes)."""
        _, fe = self._frame_end(buf, j, n)
        if fe < 0 or fe > n:
            return _OPEN
        if _cs_bad(buf[j + 1 : fe]):
            return _DEAD
        if fe == n:
            return _OPEN if anchored else _FOUND
        if buf[fe] != PREAMBLE:
            return _DEAD
        _, fe2 = self._frame_end(buf, fe, n)
        if fe2 < 0 or fe2 > n:
            return _OPEN
        return _DEAD if _cs_bad(buf[fe + 1 : fe2]) else _FOUND

    def _parse(self, out: list, final: bool) -> None:
        buf = self._buf
        n = len(buf)
        pos = 0
        stats = self.stats
        base = self._base
        find = buf.find
        append = out.append
        anchor = self._anchor
        frames = 0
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
            # header (inlined _frame_end: this loop runs once per frame)
            if n - i < 4:
                hdr, end = 0, -1
            else:
                ln = buf[i + 3]
                if ln != EXT_LEN:
                    hdr, end = 4, i + 5 + ln
                elif n - i < 6:
                    hdr, end = 0, -1
                else:
                    hdr, end = 6, i + 7 + (buf[i + 4] << 8 | buf[i + 5])
            if end < 0 or end > n:
                if final:
                    if truncated_reported:
                        # a preamble inside the tail of an already-reported truncated frame
                        self._garbage(i, i + 1)
                    else:
                        self._flush_garbage(out)
                        stats.truncated += 1
                        claimed = (end - i - hdr - 1) if end >= 0 else None
                        append(Anomaly("truncated", base + i, {"claimed_length": claimed, "available": n - i}))
                        truncated_reported = True
                    pos = i + 1
                    continue
                # wait for more bytes, unless real frames already follow
                j = self._lookahead(buf, i, n, base + i == anchor)
                if j >= 0:
                    self._flush_garbage(out)
                    stats.truncated += 1
                    claimed = (end - i - hdr - 1) if end >= 0 else None
                    append(Anomaly("truncated", base + i, {"claimed_length": claimed, "available": n - i}))
                    # rescan from the next byte: frames between here and the evidence count too
                    pos = i + 1
                    continue
                break
            bad_cs = (adler32(buf[i + 1 : end]) - 1) & 0xFF if end - i <= 257 else sum(buf[i + 1 : end]) & 0xFF
            verdict = ACCEPT
            if not bad_cs and find(_PRE, i + hdr, end - 1) >= 0:
                patient = self._patient and not final and base + i != anchor
                verdict = self._judge(buf, i, i + hdr, end, n, patient)
                if verdict == WAIT:
                    break
            if not bad_cs and verdict == ACCEPT:
                if self._g_start >= 0:
                    self._flush_garbage(out)
                append(_tuple_new(Frame, (buf[i + 1], buf[i + 2], bytes(buf[i + hdr : end - 1]), base + i)))
                frames += 1
                pos = end
                anchor = base + end
            else:
                self._flush_garbage(out)
                stats.checksum_errors += 1
                detail: dict[str, Any] = {"length": end - i - hdr - 1}
                if not bad_cs:
                    detail["reason"] = "span cuts through a valid frame"
                append(Anomaly("checksum", base + i, detail))
                pos = i + 1
        stats.frames += frames
        self._anchor = anchor
        if pos:
            del buf[:pos]
            self._base += pos
