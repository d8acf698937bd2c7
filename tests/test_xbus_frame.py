"""Framing (reference §1.2): worked frames byte for byte, extended lengths, resynchronisation."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from limbd.xbus import messages as m
from limbd.xbus.frame import Anomaly, Frame, FrameReader, checksum, encode_frame
from limbd.xbus.mid import MID

WORKED = [
    ("FA FF 00 00 01", m.req_device_id()),
    ("FA FF 30 00 D1", m.go_to_config()),
    ("FA FF 10 00 F1", m.go_to_measurement()),
    ("FA FF 04 02 04 80 77", m.set_period(1152)),
    ("FA FF D0 00 31", m.req_output_mode(0xFF)),
    ("FA FF 02 00 FF", m.init_bus()),
    ("FA FF 0C 00 F5", m.req_configuration()),
    ("FA FF 40 00 C1", m.reset()),
    ("FA FF 3F 00 C2", m.wake_up_ack()),
    ("FA 01 D0 02 00 06 27", m.set_output_mode(0x0006, 1)),
    ("FA 01 D2 04 00 00 00 00 29", m.set_output_settings(0, 1)),
    ("FA FF 88 00 79", m.req_bat_level()),
    ("FA FF 44 00 BD", m.xm_power_off()),
]


@pytest.mark.parametrize(("text", "built"), WORKED)
def test_worked_frames_byte_for_byte(text: str, built: bytes) -> None:
    raw = bytes.fromhex(text)
    assert built == raw
    frames = FrameReader().feed(raw)
    assert len(frames) == 1 and isinstance(frames[0], Frame)
    assert frames[0].to_bytes() == raw
    assert sum(raw[1:]) & 0xFF == 0


def test_short_and_extended_length_boundary() -> None:
    for n in (0, 1, 253, 254, 255, 256, 511, 512, 1320, 15410, 65535):
        data = bytes(random.Random(n).randbytes(n))
        raw = encode_frame(0x01, MID.EMTSData, data)
        if n <= 254:
            assert raw[3] == n and len(raw) == n + 5
        else:
            assert raw[3] == 0xFF and (raw[4] << 8 | raw[5]) == n and len(raw) == n + 7
        # checksum covers BID..CS including 0xFF LENH LENL
        assert sum(raw[1:]) & 0xFF == 0
        assert checksum(raw[1:-1]) == raw[-1]
        (f,) = FrameReader().feed(raw)
        assert f == Frame(0x01, MID.EMTSData, data, 0)
    with pytest.raises(ValueError):
        encode_frame(0xFF, MID.MTData, bytes(65536))


def test_one_byte_at_a_time() -> None:
    frames = [encode_frame(0xFF, MID.MTData, bytes([i]) * (i * 7 % 300)) for i in range(40)]
    stream = b"".join(frames)
    r = FrameReader()
    out = []
    for b in stream:
        out += r.feed(bytes([b]))
    out += r.close()
    assert [f.to_bytes() for f in out] == frames
    assert r.stats.frames == 40 and r.stats.bytes == len(stream)


def test_bad_checksum_rescans_after_the_bad_preamble() -> None:
    good = [encode_frame(0xFF, MID.MTData, bytes([i, i])) for i in range(5)]
    # a corrupted header whose length swallows the next frames
    bogus = bytes([0xFA, 0xFF, MID.MTData, 60, 1, 2, 3])
    stream = good[0] + bogus + b"".join(good[1:]) + bytes(60)
    r = FrameReader()
    out = r.feed(stream) + r.close()
    frames = [e for e in out if isinstance(e, Frame)]
    assert [f.to_bytes() for f in frames] == good
    assert r.stats.checksum_errors == 1
    kinds = [e.kind for e in out if isinstance(e, Anomaly)]
    assert kinds[0] == "checksum"


def test_huge_bogus_length_does_not_stall() -> None:
    """A header claiming 65535 bytes must not hold back the real frames that follow it."""
    good = [encode_frame(0xFF, MID.MTData, bytes([i]) * 110) for i in range(10)]
    r = FrameReader()
    out = r.feed(good[0] + bytes([0xFA, 0xFF, MID.MTData, 0xFF, 0xFF, 0xFF]))
    assert [e.to_bytes() for e in out if isinstance(e, Frame)] == good[:1]
    out = []
    for g in good[1:]:
        out += r.feed(g)
    frames = [e for e in out if isinstance(e, Frame)]
    # all but the last one are out before the stream ends
    assert len(frames) >= len(good) - 1 - 1
    out += r.close()
    assert [e.to_bytes() for e in out if isinstance(e, Frame)] == good[1:]
    assert r.stats.truncated == 1
    assert r.pending == 0


def test_truncated_at_end() -> None:
    raw = encode_frame(0xFF, MID.MTData, bytes(100))
    r = FrameReader()
    assert r.feed(raw[:50]) == []
    a, rest = r.close()
    assert a.kind == "truncated" and a.offset == 0 and a.detail["claimed_length"] == 100
    # failures mark the preamble; the bytes skipped after it are garbage
    assert rest == Anomaly("garbage", 1, {"length": 49})
    assert r.stats.truncated == 1


def test_garbage_counted_and_offsets() -> None:
    g1 = encode_frame(0xFF, MID.GoToMeasurement, b"")
    stream = b"\x00\x01\x02" + g1 + b"\x55" * 10 + g1
    r = FrameReader()
    out = r.feed(stream) + r.close()
    assert [type(e).__name__ for e in out] == ["Anomaly", "Frame", "Anomaly", "Frame"]
    assert out[0] == Anomaly("garbage", 0, {"length": 3})
    assert out[1].offset == 3
    assert out[2] == Anomaly("garbage", 3 + len(g1), {"length": 10})
    assert r.stats.garbage_bytes == 13 and r.stats.resyncs == 2


def test_lone_ack_after_a_cut_frame_is_not_held_back() -> None:
    """GoToConfig case: a fresh reader sees the tail of a frame cut by the flush (with a stray
    header claiming 110 bytes), then one ack and nothing more. The ack must come out now."""
    r = FrameReader()
    assert r.feed(b"\x13\x37" + bytes([0xFA, 0xFF, MID.MTData, 110]) + bytes(30)) == []
    ack = encode_frame(0xFF, MID.GoToConfigAck)
    out = r.feed(ack)
    assert [e.to_bytes() for e in out if isinstance(e, Frame)] == [ack]
    assert [e.kind for e in out if isinstance(e, Anomaly)][:2] == ["garbage", "truncated"]


def test_patient_reader_waits_only_while_recovering() -> None:
    # a stray header near the end of the payload claims bytes beyond the frame
    good = encode_frame(0xFF, MID.MTData, bytes(96) + bytes([0xFA, 0x01, MID.MTData, 0x40]) + bytes(4))
    for patient in (False, True):
        # at the start of the stream, or right after a frame, a frame is where the stream says
        # one starts: a live reader does not wait; a patient one (a file) waits for the bytes
        # that settle the doubt there too, so that its verdict cannot depend on the chunking
        r = FrameReader(patient=patient)
        first = r.feed(good)
        assert [f.to_bytes() for f in first if isinstance(f, Frame)] == ([] if patient else [good])
        out = first + r.feed(good) + r.close()
        assert [f.to_bytes() for f in out if isinstance(f, Frame)] == [good, good]
        # after garbage (recovering) the patient reader holds it until the next bytes settle it
        r = FrameReader(patient=patient)
        first = r.feed(b"\x00" + good)
        assert [f.to_bytes() for f in first if isinstance(f, Frame)] == ([] if patient else [good])
        out = first + r.feed(good) + r.close()
        assert [f.to_bytes() for f in out if isinstance(f, Frame)] == [good, good]


@settings(max_examples=200, deadline=None)
@given(
    frames=st.lists(
        st.tuples(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=700)), min_size=1, max_size=8
    ),
    chunks=st.lists(st.integers(1, 900), min_size=1, max_size=20),
)
def test_hypothesis_encode_then_read_back(frames, chunks) -> None:
    raw = [encode_frame(b, mid, d) for b, mid, d in frames]
    stream = b"".join(raw)
    r = FrameReader()
    out: list = []
    i = k = 0
    while i < len(stream):
        step = chunks[k % len(chunks)]
        out += r.feed(stream[i : i + step])
        i, k = i + step, k + 1
    out += r.close()
    got = [e for e in out if isinstance(e, Frame)]
    assert [(f.bid, f.mid, f.data) for f in got] == frames
    assert [f.offset for f in got] == [sum(map(len, raw[:j])) for j in range(len(raw))]


# Issue 16: seven valid MTData frames (one device, counters 0x0D98..0x0D9E) from a real 200 Hz
# foot recording. The third holds an inner "FA 3F BD 20 ..." (BID 0x3F, MID 0xBD, 32 bytes)
# whose checksum passes by chance; the old reader rejected the real frame for it.
ISSUE16 = bytes.fromhex(
    "faff321a0d98c10ce315408aa797c1350d663f5e89d340d7cbef3f97173ae9faff321a0d99c116993a40a1fce9c13b3e"
    "c43f85671940dcbfce3fadce28d2faff321a0d9ac11a7c0340b811b1c14202633fa3dea140e20ffa3fbd204aa0faff32"
    "1a0d9bc11f7bd040c8d35cc1460ba23fca82a840e723c03fccd36b71faff321a0d9cc11fde3e40c7fa74c149a1753ff0"
    "599240ea0d303fd893f15ffaff321a0d9dc123716840ba9978c14ef47b400d4b3a40eaf4853fe0cdb7adfaff321a0d9e"
    "c1269dd840a14647c1545337401cbda340eaa2c83fdf46e508"
)


def _chunked(stream: bytes, cuts: list[int], patient: bool = False) -> list:
    r = FrameReader(patient=patient)
    out: list = []
    prev = 0
    for c in [*sorted(set(cuts)), len(stream)]:
        out += r.feed(stream[prev:c])
        prev = c
    return out + r.close()


def _assert_issue16(out: list) -> None:
    assert [e for e in out if isinstance(e, Anomaly)] == []
    frames = [e for e in out if isinstance(e, Frame)]
    assert [int.from_bytes(f.data[:2], "big") for f in frames] == list(range(0x0D98, 0x0D9F))
    assert [f.offset for f in frames] == [31 * k for k in range(7)]
    assert b"".join(f.to_bytes() for f in frames) == ISSUE16


def test_issue16_bytes_are_seven_checksum_valid_frames() -> None:
    """The bytes themselves, checked without the reader: 7 x 31-byte frames, sums 0 mod 256,
    and the trap: a checksum-valid reading at offset 87 (inside frame 3) up to offset 124."""
    assert len(ISSUE16) == 217
    for k in range(7):
        f = ISSUE16[31 * k : 31 * (k + 1)]
        assert f[:4] == bytes([0xFA, 0xFF, MID.MTData, 26]) and sum(f[1:]) % 256 == 0
    assert ISSUE16[87:91] == bytes([0xFA, 0x3F, 0xBD, 0x20]) and sum(ISSUE16[88:124]) % 256 == 0


@pytest.mark.parametrize("patient", [False, True])
def test_issue16_whole_buffer_decodes_all_seven(patient: bool) -> None:
    _assert_issue16(_chunked(ISSUE16, [], patient))


@pytest.mark.parametrize("patient", [False, True])
def test_issue16_byte_by_byte_decodes_all_seven(patient: bool) -> None:
    _assert_issue16(_chunked(ISSUE16, list(range(1, len(ISSUE16))), patient))


@pytest.mark.parametrize("patient", [False, True])
def test_issue16_every_single_cut_decodes_all_seven(patient: bool) -> None:
    for cut in range(1, len(ISSUE16)):
        _assert_issue16(_chunked(ISSUE16, [cut], patient))


@settings(max_examples=300, deadline=None)
@given(cuts=st.lists(st.integers(1, len(ISSUE16) - 1), max_size=40), patient=st.booleans())
def test_issue16_random_chunkings_decode_all_seven(cuts: list[int], patient: bool) -> None:
    _assert_issue16(_chunked(ISSUE16, cuts, patient))


def test_inner_reading_must_be_plausible_to_count() -> None:
    """The fake-header trap stays caught: after garbage, a checksum-valid "FA FF 32 LEN" whose
    span is exactly two real (plausible) acks is rejected and both acks come out."""
    acks = encode_frame(0xFF, MID.GoToConfigAck) + encode_frame(0xFF, MID.GoToMeasurementAck)
    body = b"\x01\x02" + acks
    head = bytes([0xFA, 0xFF, MID.MTData, len(body) - 1])
    fake = head + body
    # make the fake span checksum-valid through its first junk byte
    junk = (-(sum(fake[1:]) - fake[4])) & 0xFF
    fake = head + bytes([junk]) + body[1:]
    assert sum(fake[1:]) % 256 == 0
    good = encode_frame(0xFF, MID.MTData, bytes(10))
    out = _chunked(good + b"\x00" + fake + good, [])
    frames = [e.to_bytes() for e in out if isinstance(e, Frame)]
    assert frames == [good, *(acks[:5], acks[5:]), good]


def test_bus_rules_judge_bid_mid_and_length() -> None:
    from limbd.xbus import messages as m
    from limbd.xbus.config import Configuration, DeviceSetup
    from limbd.xbus.plausible import BusRules

    rules = BusRules()
    assert rules.plausible(0xFF, MID.MTData, 26) and rules.plausible(0xFF, MID.GoToConfigAck, 0)
    assert not rules.plausible(0x3F, 0xBD, 32)  # issue 16's inner reading: unknown MID
    assert not rules.plausible(0xFF, MID.GoToConfigAck, 3)  # GoToConfigAck carries nothing
    assert not rules.plausible(0x80, MID.GoToConfigAck, 0)  # no bus has BID 0x80
    assert not rules.plausible(0xFF, MID.MTData, 300)  # over the XM's payload cap
    assert rules.plausible(0xFF, MID.Configuration, 98 + 20 * 3) and not rules.plausible(0xFF, MID.Configuration, 100)
    # a Configuration reporting data length 0 (real legacy devices do): lengths from the modes
    cfg = Configuration(0x00135A01, devices=tuple(DeviceSetup(0x00321F07 + k, 0, 0x0002, 0) for k in range(3)))
    r = FrameReader()
    r.feed(encode_frame(0xFF, MID.Configuration, m.configuration_payload(cfg)))
    assert r.rules.n_devices == 3 and r.rules.mtdata_length == 2 + 3 * 36
    assert r.rules.plausible(3, MID.SetOutputModeAck, 0) and not r.rules.plausible(4, MID.SetOutputModeAck, 0)
    assert r.rules.plausible(0xFF, MID.MTData, 110) and not r.rules.plausible(0xFF, MID.MTData, 26)


def test_the_reader_counters_dict_names_every_counter_it_keeps() -> None:
    """``ReaderStats`` and ``StreamStats`` are plain classes with their names listed for
    ``as_dict`` (the status and ``decode --summary`` read it): a counter added to ``__init__``
    but not to ``NAMES`` would vanish from both."""
    from limbd.xbus.frame import ReaderStats
    from limbd.xbus.stream import StreamStats

    for cls in (ReaderStats, StreamStats):
        stats = cls()
        assert sorted(vars(stats)) == sorted(cls.NAMES), cls.__name__
        assert stats.as_dict() == dict.fromkeys(vars(stats), 0)
    reader = FrameReader()
    list(reader.feed(b"\x00\x01" + encode_frame(0xFF, MID.WakeUp)))
    assert reader.stats.as_dict()["frames"] == 1 and reader.stats.as_dict()["garbage_bytes"] == 2
