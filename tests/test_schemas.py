"""The language-neutral contract: schemas are valid, shipped, and every message we emit matches.

Why: a C++/Rust subscriber trusts ``protocol/`` alone; a field renamed in Python but not in the
schema would break it silently.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jsonschema
import pytest
from _samples import sample_imu, sample_info, sample_pose, sample_status, sample_stride

from limbd.config import ZenohConfig
from limbd.estimator.quat import qmul, qrot
from limbd.sinks import foxglove as fx
from limbd.sinks import messages as m
from limbd.sinks.mcap_recorder import JSON_TOPICS

ROOT = Path(__file__).resolve().parents[1]
SCHEMAS = ROOT / "protocol" / "schemas"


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


def test_status_before_the_device_is_up_validates() -> None:
    """A daemon waiting for its port (or still connecting) has no device yet: ``device`` absent
    on the wire (a None value is left out by the encoder, as every field without a value is)."""
    wire = json.loads(m.encode({**sample_status(), "device": None}))
    assert "device" not in wire
    m.validator(m.STATUS).validate(wire)


def test_schemas_reject_wrong_shapes() -> None:
    bad_pose = {**sample_pose(), "phase": "running"}
    assert list(m.validator(m.LIMB_POSE).iter_errors(bad_pose))
    assert list(m.validator(m.LIMB_POSE).iter_errors({**sample_pose(), "segments": {"foot": {"q": [1, 0, 0]}}}))
    assert list(m.validator(m.STATUS).iter_errors({**sample_status(), "link": {"state": "up"}}))
    assert list(m.validator(m.STATUS).iter_errors(sample_status({"state": "full"})))


def test_estimator_to_message_validates() -> None:
    """The estimator's own poses and strides (a real run over a synthetic walk) match the schemas.

    Was: hand-built LimbPose/Stride objects, and a skip whenever their constructors changed, so
    the check vanished exactly when the message shape moved. Now no constructor is called here.
    """
    from _walks import run, walk

    t, acc, gyr, mag, _pos, _ = walk(rate=100.0, n_strides=3)
    poses, strides = run(t, acc, gyr, mag)
    assert len(poses) > 100 and len(strides) >= 2
    check_pose, check_stride = m.validator(m.LIMB_POSE), m.validator(m.STRIDE)
    for pose in poses[::25]:
        check_pose.validate(json.loads(m.encode(pose.to_message())))
    for stride in strides:
        check_stride.validate(json.loads(m.encode(stride.to_message())))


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


@pytest.mark.parametrize("worn", [("thigh", "shank", "foot"), ("foot",)])
def test_tf_walker_frame_is_at_the_root_joint_and_never_turns(worn: tuple[str, ...]) -> None:
    """``world → walker`` (the default layout's camera follows it): at the hip, or the ankle on
    a foot-only setup, never turned; the same in both /tf encoders."""
    for i in (0, 40, 77):
        pose = sample_pose(i, worn=worn)
        if "thigh" in worn:  # the hip off the ankle's vertical, so the test tells them apart
            pose["joints"]["hip"] = [pose["joints"]["hip"][0] + 0.3, 0.05, 1.04]
        root = pose["joints"]["hip" if "thigh" in worn else "ankle"]
        for tf in (fx.frame_transforms(pose, 5), json.loads(fx.frame_transforms_json(pose, 5) or b"{}")):
            walker = [x for x in tf["transforms"] if x["child_frame_id"] == "walker"]
            assert len(walker) == 1 and walker[0]["parent_frame_id"] == "world"
            tr = walker[0]["translation"]
            assert [tr["x"], tr["y"], tr["z"]] == pytest.approx(root, abs=1e-6)
            assert walker[0]["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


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
