"""The language-neutral contract: schemas are valid, shipped, and every message we emit matches.

Why: a C++/Rust subscriber trusts ``protocol/`` alone; a field renamed in Python but not in the
schema would break it silently.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import jsonschema
import pytest

from limbd.config import ZenohConfig
from limbd.estimator.quat import qmul, qrot
from limbd.sinks import foxglove as fx
from limbd.sinks import messages as m
from limbd.sinks.mcap_recorder import JSON_TOPICS

ROOT = Path(__file__).resolve().parents[1]
SCHEMAS = ROOT / "protocol" / "schemas"


def sample_pose(i: int = 0, *, worn: tuple[str, ...] = ("thigh", "shank", "foot")) -> dict:
    """A pose shaped like ``limbd.estimator.types.LimbPose.to_message()``."""
    a = 0.4 * math.sin(i / 15.0)
    q = [math.cos(a / 2), 0.0, math.sin(a / 2), 0.0]
    x = 0.01 * i
    return {
        "t": i / 100.0,
        "seq": i,
        "stamp_ns": 1_765_000_000_000_000_000 + i * 10_000_000,
        "segments": {s: {"q": list(q)} for s in worn},
        "foot": {"position": [x + 0.12, 0.0, 0.06], "velocity": [1.0, 0.0, 0.0]} if "foot" in worn else None,
        "joints": {
            "ankle": [x, 0.0, 0.09] if "shank" in worn or "foot" in worn else None,
            "knee": [x + 0.43 * math.sin(a), 0.0, 0.09 + 0.43 * math.cos(a)] if "shank" in worn else None,
            "hip": [x, 0.0, 1.04] if "thigh" in worn else None,
        },
        "angles_deg": {
            "hip_flexion": 12.5,
            "knee_flexion": 30.0 if "thigh" in worn else None,
            "ankle_dorsiflexion": 2.0,
        },
        "phase": ("heel_strike", "foot_flat", "heel_off", "swing")[i % 4] if "foot" in worn else None,
        "stance": i % 4 == 1,
        "stride": i // 100,
        "missing": 0,
        "mag_used": {s: False for s in worn},
        "frame_provisional": False,
    }


def sample_stride(k: int = 0) -> dict:
    return {
        "index": k,
        "t_start": k * 1.1,
        "t_end": k * 1.1 + 1.1,
        "length_m": 1.3,
        "length_3d_m": 1.31,
        "height_change_m": 0.0,
        "duration_s": 1.1,
        "speed_mps": 1.3 / 1.1,
        "phases_s": {"heel_strike": 0.1, "foot_flat": 0.3, "heel_off": 0.2, "swing": 0.5},
        "start": [1.3 * k, 0.0, 0.0],
        "end": [1.3 * (k + 1), 0.0, 0.0],
        "clearance_m": 0.12,
    }


def sample_imu(segment: str = "foot", i: int = 0) -> dict:
    return {
        "segment": segment,
        "t": i / 100,
        "seq": i,
        "stamp_ns": time.time_ns(),
        "bid": 3,
        "acc": [0.1, 0.2, 9.81],
        "gyr": [0.01, -0.02, 0.0],
        "mag": [0.3, 0.0, -0.9],
    }


def sample_status(recording: dict | None = None) -> dict:
    return {
        "stamp_ns": time.time_ns(),
        "t": 12.0,
        "uptime_s": 13.2,
        "version": "0.1.0",
        "link": {"state": "connected", "port": "/dev/rfcomm0", "since_s": 12.0, "reconnects": 0},
        "device": {"master_id": "0x00030001", "sensors": 3, "battery_pct": None},
        "rate_hz": 100.0,
        "measured_rate_hz": 99.8,
        "frames": 1200,
        "samples": 1200,
        "lost_samples": 2,
        "checksum_errors": 0,
        "garbage_bytes": 0,
        "reconnects": 0,
        "recording": recording
        or {
            "state": "ok",
            "file": "/x/limbd.mcap.part",
            "bytes": 1,
            "messages": 3,
            "files": 0,
            "gaps": 0,
            "error": None,
        },
        "replay": False,
    }


def sample_info() -> dict:
    return {
        "version": "0.1.0",
        "prefix": "limbd/host/right_leg",
        "started_ns": time.time_ns(),
        "port": "/dev/rfcomm0",
        "bus": {
            "master_id": "0x00030001",
            "firmware": "2.5.1",
            "product_code": "XM-B-XB3",
            "rate_hz": 100.0,
            "devices": [{"bid": 1, "device_id": "0x00321F07", "output": "calibrated float", "data_length": 36}],
        },
        "devices": [
            {"bid": 1, "device_id": "0x00321F07", "segment": "thigh"},
            {"bid": 2, "device_id": "0x00321F08", "segment": "shank"},
            {"bid": 3, "device_id": "0x00321F09", "segment": "foot"},
        ],
        "segments": {"thigh": 1, "shank": 2, "foot": 3},
        "rate_hz": 100.0,
        "config": {"body": {"side": "right"}},
        "keys": {"pose": "limbd/host/right_leg/pose"},
        "commands": [],
    }


@pytest.mark.parametrize("name", list(m.SCHEMA_FILES))
def test_schema_is_valid_2020_12_and_shipped_as_resource(name: str) -> None:
    text = m.schema_text(name)  # through importlib.resources ("limbd.protocol")
    assert text == (SCHEMAS / m.SCHEMA_FILES[name]).read_bytes()
    doc = json.loads(text)
    jsonschema.Draft202012Validator.check_schema(doc)
    assert doc["title"] == name


def test_limbd_messages_validate() -> None:
    cases = {
        m.LIMB_POSE: [sample_pose(i) for i in range(8)]
        + [sample_pose(3, worn=("foot",)), sample_pose(5, worn=("thigh", "shank"))],
        m.STRIDE: [sample_stride(0), sample_stride(4)],
        m.IMU_SAMPLE: [sample_imu("thigh"), {**sample_imu("foot"), "mag": None}],
        m.STATUS: [sample_status(), sample_status({"state": "stopped_disk_full", "file": None, "error": "ENOSPC"})],
        m.DEVICE_INFO: [sample_info()],
    }
    for name, msgs in cases.items():
        v = m.validator(name)
        for msg in msgs:
            # what goes on the wire is the encoded form, so validate that
            v.validate(json.loads(m.encode(msg)))


def test_schemas_reject_wrong_shapes() -> None:
    bad_pose = {**sample_pose(), "phase": "running"}
    assert list(m.validator(m.LIMB_POSE).iter_errors(bad_pose))
    assert list(m.validator(m.LIMB_POSE).iter_errors({**sample_pose(), "segments": {"foot": {"q": [1, 0, 0]}}}))
    assert list(m.validator(m.STATUS).iter_errors({**sample_status(), "link": {"state": "up"}}))
    assert list(m.validator(m.STATUS).iter_errors(sample_status({"state": "full"})))


def test_estimator_to_message_validates() -> None:
    """Align with the estimator's own output when its types are importable."""
    types = pytest.importorskip("limbd.estimator.types")
    try:
        pose = types.LimbPose(
            t=1.0,
            seq=3,
            stamp_ns=1_000_000_000,
            segments={"foot": (1.0, 0.0, 0.0, 0.0)},
            foot_position=(0.1, 0.0, 0.0),
            foot_velocity=(0.0, 0.0, 0.0),
            joints=(None, None, None),
            angles_deg=(None, None, float("nan")),
            phase="foot_flat",
            stance=True,
            stride=0,
            missing=0,
            mag_used=(False,),
            frame_provisional=True,
        )
        stride = types.Stride(
            index=0,
            t_start=0.0,
            t_end=1.1,
            start=(0.0, 0.0, 0.0),
            end=(1.2, 0.1, 0.0),
            phases_s=(0.1, 0.3, 0.2, 0.5),
            clearance_m=0.1,
        )
    except TypeError as exc:  # the estimator's constructor changed: the schema test above still holds
        pytest.skip(f"estimator types changed: {exc}")
    m.validator(m.LIMB_POSE).validate(json.loads(m.encode(pose.to_message())))
    m.validator(m.STRIDE).validate(json.loads(m.encode(stride.to_message())))


def test_foxglove_builders_validate_against_foxglove_schemas() -> None:
    for worn in (("thigh", "shank", "foot"), ("foot",), ("shank", "foot")):
        pose = sample_pose(7, worn=worn)
        tf = fx.frame_transforms(pose, pose["stamp_ns"])
        assert tf is not None
        m.validator(m.FRAME_TRANSFORMS).validate(json.loads(m.encode(tf)))
        fast = json.loads(fx.frame_transforms_json(pose, pose["stamp_ns"]))  # what the recorder writes
        m.validator(m.FRAME_TRANSFORMS).validate(fast)
        assert _close(fast, json.loads(m.encode(tf)))
        scene = fx.scene_update(pose, pose["stamp_ns"])
        m.validator(m.SCENE_UPDATE).validate(json.loads(m.encode(scene)))
    m.validator(m.LOG).validate(fx.log_message(time.time_ns(), "warning", "link lost"))


def _close(a: object, b: object) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        return abs(a - b) < 1e-5  # type: ignore[operator]
    return a == b


def test_tf_json_fast_path_falls_back_on_non_finite() -> None:
    pose = sample_pose(3)
    pose["joints"]["hip"] = [float("nan"), 0.0, 1.0]
    data = fx.frame_transforms_json(pose, 5)
    assert data is not None and b"nan" not in data.lower().replace(b'"nan', b"")
    json.loads(data)  # still valid JSON (NaN became null)


def test_tf_chain_reproduces_joint_positions() -> None:
    """Composing the transforms must put each frame origin back on its joint (a real stick leg)."""
    pose = sample_pose(11)
    links = fx.chain(pose)
    assert [(p, c) for p, c, *_ in links] == [("world", "thigh"), ("thigh", "shank"), ("shank", "foot")]
    pos, q = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
    expected = {"thigh": pose["joints"]["hip"], "shank": pose["joints"]["knee"], "foot": pose["joints"]["ankle"]}
    for _parent, child, t, r, _ in links:
        d = qrot(q, t)
        pos = (pos[0] + d[0], pos[1] + d[1], pos[2] + d[2])
        q = qmul(q, r)
        assert pos == pytest.approx(expected[child], abs=1e-9)
        assert q == pytest.approx(tuple(pose["segments"][child]["q"]), abs=1e-9)


def test_encode_rounds_and_maps_non_finite_to_null() -> None:
    data = m.encode({"a": 1.23456789, "b": [float("nan"), float("inf"), 2], "c": (1e-9,), "s": "é", "t": True})
    assert data == '{"a":1.234568,"b":[null,null,2],"c":[0.0],"s":"é","t":true}'.encode()
    np = pytest.importorskip("numpy")
    assert (
        m.encode({"v": np.array([1.0, 2.5]), "x": np.float32(0.5), "i": np.int64(3)})
        == b'{"v":[1.0,2.5],"x":0.5,"i":3}'
    )


def test_encode_cost_is_small() -> None:
    """Measured, not asserted tightly (shared 2-core VM): a full pose encodes in well under 1 ms."""
    pose = sample_pose(5)
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        m.encode(pose)
    per = (time.perf_counter() - t0) / n
    print(f"encode LimbPose: {per * 1e6:.1f} us/msg, {len(m.encode(pose))} B")
    assert per < 1e-3


def test_attachment_layout() -> None:
    b = m.pack_attachment(42, 1_765_000_000_123_456_789, replay=True)
    assert len(b) == 17
    assert int.from_bytes(b[:8], "little") == 42
    assert int.from_bytes(b[8:16], "little") == 1_765_000_000_123_456_789
    assert b[16] == 1
    assert m.unpack_attachment(b) == m.Attachment(42, 1_765_000_000_123_456_789, True)
    assert m.unpack_attachment(b[:16] + b"\x00" + b"future") == m.Attachment(42, 1_765_000_000_123_456_789, False)
    assert m.unpack_attachment(b"short") is None


def test_keys_json_matches_publisher_and_recorder() -> None:
    contract = m.keys_contract()
    assert set(contract["keys"]) == {"pose", "stride", "imu/{segment}", "status", "info", "alive", "command"}
    assert contract["default_prefix"] == ZenohConfig().key_prefix
    assert contract["default_endpoint"] == ZenohConfig().listen[0]
    for spec in contract["keys"].values():
        if spec.get("schema"):
            assert spec["schema"] in m.SCHEMA_FILES
    readme = (ROOT / "protocol" / "README.md").read_text()
    for topic, schema_name in JSON_TOPICS.items():
        assert f"`{topic}`" in readme and schema_name in readme
