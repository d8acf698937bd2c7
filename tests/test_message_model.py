"""The typed message model (limbd/sinks/model.py) against the schema text in protocol/schemas/,
and against what the pipeline really sends.

The comparison is structural — field names, JSON types, required fields, recursively through
nested objects and array items — so it holds whatever construct the schema text uses for the
same structure (``$ref``/``$defs`` or inlined, ``["number", "null"]`` or an optional field,
``oneOf`` with null or an omitted field, enums with or without ``type``).
"""

from __future__ import annotations

import copy
import json
import math
import re
from pathlib import Path
from typing import Any

import msgspec
import pytest

from limbd.config import Config
from limbd.pipeline import Pipeline, Sink
from limbd.sinks import foxglove as fx
from limbd.sinks import messages as m
from limbd.sinks import model

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"


# --------------------------------------------------------------------------- structural shape


def _resolve(s: dict[str, Any], root: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in s:
        ref = s["$ref"]
        assert ref.startswith("#/"), f"only local $ref are expected, got {ref}"
        target: Any = root
        for part in ref[2:].split("/"):
            target = target[part]
        s = {**{k: v for k, v in s.items() if k != "$ref"}, **target}
    return s


def _json_type(v: Any) -> str:
    return {bool: "boolean", int: "integer", float: "number", str: "string"}.get(type(v), "null")


def shape(s: dict[str, Any], root: dict[str, Any]) -> dict[str, Any]:
    """``{"type", "props", "required", "items"}`` of a schema node, nulls and refs taken out."""
    s = _resolve(s, root)
    alts = s.get("oneOf") or s.get("anyOf")
    if alts:
        alts = [_resolve(a, root) for a in alts]
        alts = [a for a in alts if a.get("type") != "null"]
        if all("const" in a for a in alts):  # an enum written as oneOf consts (foxglove text)
            return {"type": "|".join(sorted({_json_type(a["const"]) for a in alts}))}
        if len(alts) == 1:
            return shape({**{k: v for k, v in s.items() if k not in ("oneOf", "anyOf")}, **alts[0]}, root)
        return {"type": "|".join(sorted(shape(a, root)["type"] for a in alts))}
    t = s.get("type")
    if isinstance(t, list):
        rest = [x for x in t if x != "null"]
        t = rest[0] if len(rest) == 1 else "|".join(sorted(rest))
    if t is None and "enum" in s:
        t = "|".join(sorted({_json_type(v) for v in s["enum"] if v is not None}))
    if t is None and "const" in s:
        t = _json_type(s["const"])
    out: dict[str, Any] = {"type": t}
    if t == "object" and s.get("properties"):
        out["props"] = {k: shape(v, root) for k, v in s["properties"].items()}
        out["required"] = sorted(s.get("required", []))
    if t == "array" and isinstance(s.get("items"), dict):
        out["items"] = shape(s["items"], root)
    return out


def differences(a: dict[str, Any], b: dict[str, Any], where: str = "") -> list[str]:
    """What differs between two shapes (a: the Struct's, b: the schema text's)."""
    out = []
    if a["type"] != b["type"]:
        return [f"{where or '/'}: type {a['type']} (model) != {b['type']} (schema)"]
    pa, pb = a.get("props"), b.get("props")
    if pa is not None and pb is not None:
        for k in sorted(set(pa) - set(pb)):
            out.append(f"{where}/{k}: in the model, not in the schema")
        for k in sorted(set(pb) - set(pa)):
            out.append(f"{where}/{k}: in the schema, not in the model")
        if a["required"] != b["required"]:
            out.append(f"{where or '/'}: required {a['required']} (model) != {b['required']} (schema)")
        for k in sorted(set(pa) & set(pb)):
            out += differences(pa[k], pb[k], f"{where}/{k}")
    elif (pa is None) != (pb is None) and (pa or pb):
        out.append(f"{where or '/'}: fields {sorted(pa or pb)} declared only in the "
                   f"{'model' if pa else 'schema'}")
    ia, ib = a.get("items"), b.get("items")
    if ia is not None and ib is not None:
        out += differences(ia, ib, f"{where}[]")
    return out


def model_shape(cls: type[msgspec.Struct]) -> dict[str, Any]:
    (ref,), defs = msgspec.json.schema_components([cls], ref_template="#/$defs/{name}")
    root = {"$defs": defs}
    return shape(ref, root)


def schema_shape(name: str) -> dict[str, Any]:
    root = m.schema(name)
    return shape(root, root)


@pytest.mark.parametrize("name", sorted(model.MODEL))
def test_model_matches_the_schema_text(name: str) -> None:
    diff = differences(model_shape(model.MODEL[name]), schema_shape(name))
    assert not diff, f"{name}: the Struct in limbd/sinks/model.py and protocol/schemas/ disagree:\n" + "\n".join(diff)


def test_every_published_schema_has_a_model() -> None:
    assert set(model.MODEL) == set(m.SCHEMA_FILES)


def test_the_check_sees_a_drift() -> None:
    """A renamed, a retyped and a newly required field in the schema text are each reported."""
    root = copy.deepcopy(m.schema(m.STRIDE))
    props = root["properties"]
    props["length_cm"] = props.pop("length_m")
    props["index"] = {"type": "string"}
    root["required"] = [*root["required"], "speed_mps"]
    diff = "\n".join(differences(model_shape(model.Stride), shape(root, root)))
    assert "/length_m: in the model, not in the schema" in diff
    assert "/length_cm: in the schema, not in the model" in diff
    assert "/index: type integer (model) != string (schema)" in diff
    assert "required" in diff


# --------------------------------------------------------------------------- the real messages


class _Capture(Sink):
    def __init__(self) -> None:
        self.out: list[tuple[str, dict[str, Any], bytes]] = []

    def pose(self, msg: dict[str, Any], payload: bytes) -> None:
        self.out.append((m.LIMB_POSE, msg, payload))

    def imu(self, segment: str, msg: dict[str, Any], payload: bytes) -> None:
        self.out.append((m.IMU_SAMPLE, msg, payload))

    def stride(self, msg: dict[str, Any], payload: bytes) -> None:
        self.out.append((m.STRIDE, msg, payload))


@pytest.fixture(scope="module")
def pipeline_output() -> list[tuple[str, dict[str, Any], bytes]]:
    sink = _Capture()
    p = Pipeline(Config(), sink)
    p.feed((FIXTURES / "straight.mtb").read_bytes())
    p.finish()
    kinds = {k for k, _msg, _p in sink.out}
    assert kinds == {m.LIMB_POSE, m.IMU_SAMPLE, m.STRIDE}
    return sink.out


def _no_null(o: Any) -> bool:
    if o is None:
        return False
    if isinstance(o, dict):
        return all(_no_null(v) for v in o.values())
    if isinstance(o, list):
        return all(_no_null(v) for v in o)
    return True


def test_pipeline_messages_are_exactly_the_model(pipeline_output: list[tuple[str, dict[str, Any], bytes]]) -> None:
    """Every payload decodes into its Struct, and the Struct re-encoded gives the same JSON:
    no field the model does not declare (it would be dropped), none with another type."""
    for schema, _msg, payload in pipeline_output[::7]:
        typed = model.decode(payload, schema)
        assert json.loads(model.ENCODER.encode(typed)) == json.loads(payload), schema


def test_payload_is_the_message(pipeline_output: list[tuple[str, dict[str, Any], bytes]]) -> None:
    for _schema, msg, payload in pipeline_output[::11]:
        assert json.loads(payload) == msg


def test_optional_fields_are_omitted_not_null(pipeline_output: list[tuple[str, dict[str, Any], bytes]]) -> None:
    for _schema, _msg, payload in pipeline_output:
        assert _no_null(json.loads(payload)), payload


def test_foot_only_pose_omits_what_needs_other_segments() -> None:
    sink = _Capture()
    cfg = Config()
    p = Pipeline(cfg, sink)
    p.feed((FIXTURES / "straight.mtb").read_bytes())
    p.finish()
    pose = next(msg for k, msg, _ in sink.out if k == m.LIMB_POSE)
    assert set(pose["segments"]) == {"thigh", "shank", "foot"}
    from limbd.estimator.types import LimbPose

    foot_only = LimbPose(
        t=1.0, seq=0, stamp_ns=1, segments={"foot": (1.0, 0.0, 0.0, 0.0)}, foot_position=(0.1, 0.2, 0.0),
        foot_velocity=None, joints=(None, None, None), angles_deg=(None, float("nan"), None), phase=None,
        stance=True, stride=0, missing=0, mag_used=(True,), frame_provisional=True,
    ).to_message()
    assert foot_only["joints"] == {} and foot_only["angles_deg"] == {}
    assert "phase" not in foot_only and foot_only["foot"] == {"position": [0.1, 0.2, 0.0]}
    typed = model.decode(m.encode_rounded(foot_only), m.LIMB_POSE)
    assert typed.phase is None and typed.foot.velocity is None


_FLOAT = re.compile(rb"-?\d+\.(\d+)(?:e-?\d+)?")


def test_floats_carry_at_most_6_decimals(pipeline_output: list[tuple[str, dict[str, Any], bytes]]) -> None:
    poses = [p for k, _msg, p in pipeline_output if k == m.LIMB_POSE]
    tf = [fx.frame_transforms_json(json.loads(p), 0) for p in poses[::50]]
    for payload in [p for _k, _msg, p in pipeline_output[::5]] + [t for t in tf if t]:
        for mt in _FLOAT.finditer(payload):
            text = mt.group(0)
            if b"e" in text:  # 1.2e-05: exponent form of a small value
                assert abs(float(text)) < 1e-4 and round(float(text), 6) == float(text), text
            else:
                assert len(mt.group(1)) <= 6, text


def test_legacy_null_fields_still_decode() -> None:
    """A limbd 0.1 pose wrote null where a quantity was unknown: the model reads it as absent."""
    old = (b'{"t":1.0,"seq":3,"stamp_ns":5,"segments":{"foot":{"q":[1.0,0.0,0.0,0.0]}},"foot":null,'
           b'"joints":{"ankle":null,"knee":null,"hip":null},"angles_deg":{"hip_flexion":null,'
           b'"knee_flexion":null,"ankle_dorsiflexion":null},"phase":null,"stance":true,"stride":0,'
           b'"missing":0,"mag_used":{"foot":true},"frame_provisional":true}')
    pose = model.decode(old, m.LIMB_POSE)
    assert pose.foot is None and pose.joints is not None and pose.joints.knee is None and pose.phase is None
    assert b"null" not in model.ENCODER.encode(pose)


def test_encoder_writes_non_finite_as_null_and_rejects_unknown_types() -> None:
    # a value without a value is left out (one type per field: docs/foxglove.md); inside a list, null
    assert m.encode({"a": math.nan, "b": [math.inf, 1.0000004]}) == b'{"b":[null,1.0]}'
    assert m.encode_rounded({"a": math.nan}) == b'{"a":null}'
    with pytest.raises(TypeError):
        m.encode({"a": object()})
