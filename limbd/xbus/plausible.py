"""Could this header be a real frame on this bus?  BID, MID and length judged together, sans-IO.

Why: an 8-bit checksum passes for 1 in 256 random spans, so a stray ``0xFA`` inside a genuine
payload now and then reads as a checksum-valid "frame". ``FrameReader`` must never let such an
inner reading overrule the real frame around it (issue 16: a real 200 Hz recording lost one
frame in ~5000 that way: an inner ``FA 3F BD 20`` — BID 0x3F, MID 0xBD, 32 bytes — that no Xbus
Master ever sends). An inner reading counts as evidence only if it is as plausible as a real
frame: a BID this bus uses, a MID of the catalogue, and a length that MID can have — for
MTData, exactly the length the last Configuration implies.

The length table follows the payload column of ``protocol/xbus-messages.json`` (reference §2):
``req`` forms are empty, ``set``/``reqack`` forms carry the value. It is deliberately generous
where sources disagree (eMTS 61/66/1056/1320 bytes, Error 1/2/5 bytes).
"""

from __future__ import annotations

from collections.abc import Collection

from limbd.xbus.config import CONF_DEVICE_LEN, CONF_HEADER_LEN, UnsupportedLayout, block_length, is_xm_id

BID_MASTER = 0xFF
BID_BROADCAST = 0x00
#: BIDs before any Configuration is seen: master, broadcast and up to 63 trackers (an Awinda
#: master has up to 32; CMT's limit is 11 per port).
MAX_BID_UNKNOWN_BUS = 63
#: Short-form maximum (reference §1.2); the XM refuses more with Error 0x1A (§4.4).
MAX_MTDATA = 254
#: Largest device count a Configuration can plausibly list (Awinda: 32 trackers).
MAX_DEVICES = 32
#: MTComm's MAXDATALEN: bound for messages whose length the catalogue leaves open.
MAX_OPEN = 2048

_0 = frozenset({0})
_U8 = frozenset({0, 1})
_U16 = frozenset({0, 2})
_U32 = frozenset({0, 4})

#: MID -> the payload lengths that MID can have (MTData and Configuration are handled apart).
LENGTHS: dict[int, Collection[int]] = {
    0x00: _0, 0x01: frozenset({4}),
    0x02: _0, 0x03: range(0, 4 * MAX_DEVICES + 1, 4),
    0x04: _U16, 0x05: _U16,
    0x06: frozenset({0, 5}), 0x07: frozenset({0, 5}),
    0x08: _U16, 0x09: _U16,
    0x0A: _0, 0x0B: frozenset({2}),
    0x0C: _0,
    0x0E: _0, 0x0F: _0,
    0x10: _0, 0x11: _0,
    0x12: _0, 0x13: frozenset({3}),
    0x14: _U8, 0x15: _U8, 0x16: _U8, 0x17: _U8, 0x18: _U8, 0x19: _U8, 0x1A: _U8, 0x1B: _U8,
    0x1C: _0, 0x1D: range(0, 21),
    0x30: _0, 0x31: _0,
    0x34: _0, 0x35: _0,
    0x36: range(0, MAX_OPEN + 1),
    0x3E: _0, 0x3F: _0, 0x40: _0, 0x41: _0,
    0x42: frozenset({1, 2, 5}),
    0x44: _0, 0x45: _0,
    0x82: frozenset({0, 2, 4}), 0x83: frozenset({0, 2, 4}),
    0x84: _U16, 0x85: _U16, 0x86: _U16, 0x87: _U16,
    0x88: frozenset({0, 2}), 0x89: frozenset({0, 1, 2}),
    0x90: frozenset({0, 1, 2, 3}), 0x91: frozenset({61, 66, 1056, 1320}),
    0xA0: range(0, 9), 0xA1: range(0, 9), 0xA2: _U16, 0xA3: _U16, 0xA4: _U16, 0xA5: _0,
    0xD0: _U16, 0xD1: _U16, 0xD2: _U32, 0xD3: _U32, 0xD4: _U16, 0xD5: _U16,
    0xD6: frozenset({0, 1, 3, 5}), 0xD7: frozenset({0, 1, 3, 5}),
    0xD8: frozenset({0, 1, 3, 5}), 0xD9: frozenset({0, 1, 3, 5}),
    0xDA: _U16, 0xDB: _U16, 0xDC: _U16, 0xDD: _U16,
    0xE0: frozenset({0, 36}), 0xE1: frozenset({0, 36}),
}
_MTDATA = 0x32
_CONFIGURATION = 0x0D


class BusRules:
    """What a frame on this bus can look like; learns the bus from the Configurations it sees.

    Before any Configuration: BIDs 0, 1..63 and 0xFF, MTData of up to 254 bytes. After one:
    BIDs 0, 1..N and 0xFF, MTData of exactly ``2 + Σ blocks`` (no counter for a lone MT), the
    blocks computed from each device's output mode and settings (real devices may report a
    data length of 0, so the reported one is not used here).
    """

    __slots__ = ("mtdata_length", "n_devices")

    def __init__(self) -> None:
        self.n_devices: int | None = None
        self.mtdata_length: int | None = None

    def plausible(self, bid: int, mid: int, length: int) -> bool:
        """True when a frame with this BID, MID and payload length could come from the bus."""
        if bid != BID_MASTER and bid > (MAX_BID_UNKNOWN_BUS if self.n_devices is None else self.n_devices):
            return False
        if mid == _MTDATA:
            want = self.mtdata_length
            return length <= MAX_MTDATA if want is None else length == want
        if mid == _CONFIGURATION:
            k, r = divmod(length - CONF_HEADER_LEN, CONF_DEVICE_LEN)
            return r == 0 and 0 <= k <= MAX_DEVICES
        allowed = LENGTHS.get(mid)
        return allowed is not None and length in allowed

    def learn(self, mid: int, data: bytes | bytearray) -> None:
        """Update from an accepted frame (only a well-formed Configuration changes anything)."""
        if mid != _CONFIGURATION or len(data) < CONF_HEADER_LEN:
            return
        n = data[96] << 8 | data[97]
        if len(data) != CONF_HEADER_LEN + CONF_DEVICE_LEN * n or n > MAX_DEVICES:
            return
        total = 0
        ids = []
        try:
            for k in range(n):
                o = CONF_HEADER_LEN + CONF_DEVICE_LEN * k
                ids.append(int.from_bytes(data[o : o + 4], "big"))
                mode = data[o + 6] << 8 | data[o + 7]
                settings = int.from_bytes(data[o + 8 : o + 12], "big")
                total += block_length(mode, settings)
        except (UnsupportedLayout, KeyError):
            self.n_devices, self.mtdata_length = n, None
            return
        master = int.from_bytes(data[0:4], "big")
        xbus = is_xm_id(master) or n != 1 or master != ids[0]
        self.n_devices = n
        self.mtdata_length = total + (2 if xbus else 0)
