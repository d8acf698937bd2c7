"""The MID enum must match the language-neutral catalogue protocol/xbus-messages.json."""

from __future__ import annotations

import json
from pathlib import Path

from limbd.xbus.mid import ACK, HOST_TO_DEVICE, MID, mid_name

CATALOGUE = Path(__file__).resolve().parents[1] / "protocol" / "xbus-messages.json"


def _messages() -> list[dict]:
    return json.loads(CATALOGUE.read_text())["messages"]


def test_enum_matches_catalogue() -> None:
    msgs = _messages()
    assert len({m["id"] for m in msgs}) == len(msgs), "duplicate ids in the catalogue"
    names: dict[str, int] = {}
    for msg in msgs:
        assert msg["hex"] == f"0x{msg['id']:02X}"
        assert MID(msg["id"]).name == msg["name"]  # canonical name
        for name in [msg["name"], *msg["aliases"]]:
            assert name not in names, name
            names[name] = msg["id"]
        assert msg["direction"] in ("host_to_device", "device_to_host")
        assert msg["scope"] in ("xm", "mt", "both")
        assert msg["payload"] and msg["sources"]
        if msg["ack"] is None:
            assert MID(msg["id"]) not in ACK
        else:
            assert ACK[MID(msg["id"])] == msg["ack"]
        assert (MID(msg["id"]) in HOST_TO_DEVICE) == (msg["direction"] == "host_to_device")
    assert {n: int(v) for n, v in MID.__members__.items()} == names


def test_reference_section2_ids_present() -> None:
    ids = {m["id"] for m in _messages()}
    for mid in (0x3E, 0x3F, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x08, 0x0A, 0x0B, 0x0C, 0x0D, 0x0E,
                0x10, 0x12, 0x13, 0x14, 0x16, 0x18, 0x1A, 0x1C, 0x1D, 0x30, 0x31, 0x32, 0x34, 0x40, 0x42,
                0x44, 0x82, 0x84, 0x86, 0x88, 0x89, 0x90, 0x91, 0xA0, 0xA2, 0xA4, 0xD0, 0xD2, 0xD4, 0xD6,
                0xD8, 0xDA, 0xDC, 0xE0, 0x36):
        assert mid in ids, hex(mid)


def test_names() -> None:
    assert MID.SetPeriod is MID.ReqPeriod and MID.SetOutputMode == 0xD0
    assert MID.MTData == 0x32 and MID.BusData == 0x32 and MID.Error == 0x42
    assert mid_name(0x0D) == "Configuration" and mid_name(0x98) == "Unknown_0x98"
