"""Xbus framing (reference §1.2): ``FA BID MID LEN [LENH LENL] DATA CS``, sans-IO.

Why this module is more than ``read(4)``: the link is a Bluetooth serial port that drops and
mangles bytes, and logs are cut anywhere. ``FrameReader`` therefore

* accepts any chunking (one byte at a time works) and any BID, short and extended lengths
  up to 65535 (real MTw logs carry 15410-byte messages);
* after a bad checksum rescans from the byte *after* the bad preamble, never from the claimed
  end, so a garbage ``0xFA`` whose length covers real frames cannot swallow them;
* does not wait for a huge bogus length when the buffer already holds a chain of plausible
  frames after the pending header (look-ahead), so one bad byte cannot stall a live stream for
  64 KiB;
* rejects a checksum-valid candidate (1 in 256 for garbage) whose span is evidently cut
  through real frames (see ``FrameReader._judge``) — but never a frame of a clean stream:
  evidence against a frame must be plausible on this bus (``limbd.xbus.plausible``), and a
  frame where the stream says one starts (anchored) loses only where the bytes after it break;
  so a stream of valid frames decodes completely for any chunking (issue 16);
* counts every anomaly in ``stats`` (plain ints) and reports it in-band, in stream order.

Hot path: ``bytearray.find`` for the preamble, one C-level pass over the frame for the checksum
(``_cs_bad``), no per-byte Python loops.
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple
from zlib import adler32

from limbd.xbus.mid import MID
from limbd.xbus.plausible import BusRules

PREAMBLE = 0xFA
BID_MASTER = 0xFF
BID_BROADCAST = 0x00
BID_FIRST_MT = 0x01
EXT_LEN = 0xFF
MAX_SHORT_LEN = 254
MAX_LEN = 0xFFFF

ANOMALY_KINDS = ("garbage", "checksum", "truncated", "length_mismatch", "gap", "device_error")

_PRE = b"\xfa"
_SHORT_HEAD = struct.Struct(">4B")  # FA BID MID LEN
_ONE_BYTE = tuple(bytes((i,)) for i in range(256))  # the checksum byte, made once
_CONFIGURATION = int(MID.Configuration)  # a plain int: compared once per frame
_tuple_new = tuple.__new__


def _cs_bad(body: bytes | bytearray) -> int:
    """Non-zero unless BID..CS sums to 0 mod 256. Adler-32's A = 1 + Σbytes mod 65521 is that
    sum exactly for up to 256 bytes (256·255 < 65521) and ~6x faster than ``sum`` in CPython."""
    if len(body) <= 256:
        return (adler32(body) - 1) & 0xFF
    return sum(body) & 0xFF

# A recovering reader waits at most this many bytes past a candidate's end for the evidence.
MAX_DEFER = 2048
# Frames walked past a candidate's end before two consistent readings count as a tie (bounds the
# work on crafted input; random bytes break a plausible chain within a frame or two).
MAX_WALK = 32
ACCEPT, REJECT, WAIT = 0, 1, 2
_DEAD, _FOUND, _OPEN = 0, 1, 2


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
    if n <= MAX_SHORT_LEN:  # every MTData frame: the data sum from Adler-32's A, as _cs_bad does
        # (``limbd process --out`` and the recorder re-encode each received frame: 2x cheaper),
        # the head packed and the checksum byte looked up (985 → 536 ns a frame)
        cs = (1 - bid - mid - n - adler32(data)) & 0xFF
        return _SHORT_HEAD.pack(0xFA, bid, mid, n) + data + _ONE_BYTE[cs]
    if n <= MAX_LEN:
        head = bytes((bid, mid, EXT_LEN, n >> 8, n & 0xFF))
    else:
        raise ValueError(f"payload of {n} bytes exceeds the 65535-byte extended length")
    cs = -(sum(head) + sum(data)) & 0xFF
    return b"\xfa" + head + bytes(data) + bytes((cs,))


class ReaderStats:
    """Plain counters of a ``FrameReader`` (monotonic; copy with ``as_dict``).

    ``resyncs`` = number of garbage runs skipped while hunting for a preamble.
    A plain class, not a dataclass: counted per frame, it is a native class in the compiled build,
    and a dataclass's generated methods cost about 1 ms of every verb's start-up (``exec`` at
    import; ``limbd/frozen.py``).
    """

    NAMES = ("frames", "bytes", "garbage_bytes", "checksum_errors", "truncated", "resyncs")

    def __init__(self) -> None:
        self.frames = self.bytes = self.garbage_bytes = self.checksum_errors = self.truncated = self.resyncs = 0

    def as_dict(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.NAMES}


class FrameReader:
    """Incremental frame parser: ``feed(chunk)`` returns the frames and anomalies it completed.

    Never raises on input; call ``close()`` at end of stream to flush what is pending.
    """

    def __init__(self, patient: bool = False, rules: BusRules | None = None) -> None:
        """``patient``: when recovering from corruption, hold a checksum-valid candidate until
        the bytes that would show it is bogus have arrived (at most ``MAX_DEFER`` more bytes).
        Right for files and continuous streams (``limbd decode``); wrong for request/reply
        exchanges, where the bytes may never come — hence off by default.

        ``rules``: what a plausible frame on this bus looks like (default: a fresh ``BusRules``,
        which learns the bus from every Configuration the reader passes)."""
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
        self._tail_truncated = False  # close(): a truncated candidate has been reported
        # stream offset where the stream says a frame starts: just after the last frame, or the
        # very first byte (a frame there is trusted more)
        self._anchor = 0
        self.rules = rules if rules is not None else BusRules()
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

    def _strict_at(self, buf: bytearray, j: int, n: int) -> int:
        """A frame at ``j`` that would count as evidence: its end; 0 = not all here yet; -1 = no.

        Evidence must be judged as strictly as the frame it would overrule: checksum-valid
        *and* plausible on this bus (BID, MID, length: ``BusRules``)."""
        if buf[j] != PREAMBLE:
            return -1
        hdr, end = self._frame_end(buf, j, n)
        if end < 0:
            return 0
        if not self.rules.plausible(buf[j + 1], buf[j + 2], end - j - hdr - 1):
            return -1
        if end > n:
            return 0
        return -1 if _cs_bad(buf[j + 1 : end]) else end

    def _valid_state(self, buf: bytearray, j: int, n: int) -> int:
        """A checksum-valid frame at ``j``: its end; 0 = not all here yet; -1 = no."""
        if buf[j] != PREAMBLE:
            return -1
        _, end = self._frame_end(buf, j, n)
        if end < 0 or end > n:
            return 0
        return -1 if _cs_bad(buf[j + 1 : end]) else end

    def _judge(self, buf: bytearray, i: int, start: int, end: int, n: int, patient: bool, anchored: bool) -> int:
        """Verdict on a checksum-valid candidate ``[i, end)``: ACCEPT, REJECT or WAIT.

        Two readings of the bytes compete. A: the candidate is a frame, and the stream goes on
        at ``end``. B: a chain of frames starts at a preamble inside it (``start .. end - 1``: its
        checksum byte too, which may be the preamble of a real frame the candidate's span cut)
        and the bytes before that chain are garbage. B's frames must be *plausible*
        (``_strict_at``), A's later frames only checksum-valid: the burden of proof is on the
        reading that would throw a checksum-valid frame away.

        * B's chain ends exactly at ``end``: B explains the candidate's span with real frames.
          The candidate wins only where the stream says a frame starts (``anchored``: directly
          after the previous frame, or at the start of the stream); otherwise it is the classic
          garbage header whose span covers real frames.
        * B's chain runs past ``end``: walk both readings forward. If they meet at one
          boundary, A explains more bytes with frames: ACCEPT. If A breaks (no preamble, or a
          complete frame with a bad checksum) at a byte that a complete frame of B covers:
          REJECT — the signature of a frame truncated by a Bluetooth drop whose span took in
          the head of the next real frame, or of a garbage header. If B breaks first, or both
          hold up for ``MAX_WALK`` frames (crafted input only): ACCEPT.
        * Bytes run out first: ``patient`` readers WAIT (at most ``MAX_DEFER`` bytes past
          ``end``), others ACCEPT.

        Consequence (the property ``tests/test_fuzz_protocol.py`` checks): in a clean stream
        every candidate is anchored and reading A never breaks, so no frame of a clean stream is
        ever rejected, whatever the chunking.
        """
        find = buf.find
        j = find(_PRE, start, end)
        while j >= 0:
            verdict = self._judge_chain(buf, j, end, n, patient, anchored)
            if verdict != ACCEPT:
                return verdict
            j = find(_PRE, j + 1, end)
        return ACCEPT

    def _judge_chain(self, buf: bytearray, p: int, end: int, n: int, patient: bool, anchored: bool) -> int:
        while True:  # reading B up to the first frame that reaches ``end``
            fe = self._strict_at(buf, p, n)
            if fe < 0:
                return ACCEPT
            if fe == 0:
                return WAIT if patient and self._defer_ok(buf, p, end, n) else ACCEPT
            if fe == end:
                return ACCEPT if anchored else REJECT
            if fe > end:
                break
            p = fe
        a, b = end, fe
        steps = 0
        while a != b:
            steps += 1
            if steps > MAX_WALK:  # both readings hold up for this long: keep the frame we have
                return ACCEPT
            x = a if a < b else b
            if x >= n:
                return WAIT if patient and n - end <= MAX_DEFER else ACCEPT
            if a < b:  # reading A: checksum-valid frames from ``end``
                r = self._valid_state(buf, a, n)
                if r < 0:
                    return REJECT
                a = r
            else:  # reading B: plausible frames
                r = self._strict_at(buf, b, n)
                if r < 0:
                    return ACCEPT
                b = r
            if r == 0:
                return WAIT if patient and self._defer_ok(buf, x, end, n) else ACCEPT
        return ACCEPT

    def _defer_ok(self, buf: bytearray, p: int, end: int, n: int) -> bool:
        """A patient reader waits for an incomplete inner frame only up to ``MAX_DEFER`` bytes."""
        _, fe = self._frame_end(buf, p, n)
        return fe < 0 or fe - end <= MAX_DEFER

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
        keep: list[int] = []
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
        """Is the preamble at ``j`` the start of real frames? _FOUND, _DEAD or _OPEN (need bytes).

        Only plausible frames count (``_strict_at``): a genuine long frame still arriving must
        not be given up for checksum-valid readings of its own payload."""
        fe = self._strict_at(buf, j, n)
        if fe <= 0:
            return _OPEN if fe == 0 else _DEAD
        if fe == n:
            return _OPEN if anchored else _FOUND
        fe2 = self._strict_at(buf, fe, n)
        if fe2 <= 0:
            return _OPEN if fe2 == 0 else _DEAD
        return _FOUND

    def _incomplete(self, out: list, i: int, hdr: int, end: int, n: int, final: bool, anchored: bool) -> int:
        """A candidate at ``i`` whose bytes are not all here: where to rescan from, or -1 = wait.

        At the end of the stream (``final``) the first one is ``truncated`` and a preamble inside
        its tail is garbage. Live, it waits for more bytes unless real frames already follow
        (``_lookahead``); then it is ``truncated`` and the scan resumes at the next byte, so that
        frames between here and the evidence count too."""
        if final:
            if self._tail_truncated:
                self._garbage(i, i + 1)
            else:
                self._truncated(out, i, hdr, end, n)
                self._tail_truncated = True
            return i + 1
        if self._lookahead(self._buf, i, n, anchored) < 0:
            return -1
        self._truncated(out, i, hdr, end, n)
        return i + 1

    def _truncated(self, out: list, i: int, hdr: int, end: int, n: int) -> None:
        """Report the incomplete candidate at ``i`` (``end`` = -1: even its header is cut)."""
        self._flush_garbage(out)
        self.stats.truncated += 1
        claimed = (end - i - hdr - 1) if end >= 0 else None
        out.append(Anomaly("truncated", self._base + i, {"claimed_length": claimed, "available": n - i}))

    def _rejected(self, out: list, i: int, hdr: int, end: int, bad_cs: int) -> None:
        """Report the candidate ``[i, end)`` that is not a frame: a bad checksum, or (``bad_cs`` 0)
        a valid one whose span ``_judge`` found cutting through real frames."""
        self._flush_garbage(out)
        self.stats.checksum_errors += 1
        detail: dict[str, Any] = {"length": end - i - hdr - 1}
        if not bad_cs:
            detail["reason"] = "span cuts through a valid frame"
        out.append(Anomaly("checksum", self._base + i, detail))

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
        self._tail_truncated = False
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
                nxt = self._incomplete(out, i, hdr, end, n, final, base + i == anchor)
                if nxt < 0:
                    break
                pos = nxt
                continue
            bad_cs = (adler32(buf[i + 1 : end]) - 1) & 0xFF if end - i <= 257 else sum(buf[i + 1 : end]) & 0xFF
            verdict = ACCEPT
            if not bad_cs and find(_PRE, i + hdr, end) >= 0:
                anchored = base + i == anchor
                # A patient reader (a file, ``limbd decode``) waits for the evidence even for an
                # anchored candidate: the verdict must not depend on how the bytes were chunked
                # (a bogus header at the very start of a stream, fed byte by byte, was accepted
                # where the whole buffer rejected it). A live reader cannot wait: the next frame
                # is 10 ms away, and an anchored frame of a clean stream never loses the walk.
                patient = self._patient and not final
                verdict = self._judge(buf, i, i + hdr, end, n, patient, anchored)
                if verdict == WAIT:
                    break
            if not bad_cs and verdict == ACCEPT:
                if self._g_start >= 0:
                    self._flush_garbage(out)
                mid = buf[i + 2]
                data = bytes(buf[i + hdr : end - 1])
                append(_tuple_new(Frame, (buf[i + 1], mid, data, base + i)))
                if mid == _CONFIGURATION:
                    self.rules.learn(mid, data)
                frames += 1
                pos = end
                anchor = base + end
            else:
                self._rejected(out, i, hdr, end, bad_cs)
                pos = i + 1
        stats.frames += frames
        self._anchor = anchor
        if pos:
            del buf[:pos]
            self._base += pos
