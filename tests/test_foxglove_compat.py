"""Every channel of a limbd recording is one Foxglove can decode, and old recordings still read.

Why: Foxglove Studio (and Lichtblick, the same parser) turns a ``jsonschema`` schema into message
definitions with a reader much narrower than JSON Schema (``parseJsonSchema`` in
``@foxglove/studio-base`` 1.48.0): no ``$ref``/``$defs``, no enum without a ``type``, no type
arrays, no ``oneOf`` but numeric constants, every object with ``properties``, array items of one
scalar or object type. A schema outside that subset drops the whole channel with a Problem
("Unsupported type undefined for ..."), which is what limbd 0.1 recordings gave (8 Problems).
:func:`foxglove_fields` below is that reader ported to Python line by line, so the check runs
without a browser; ``tests/test_foxglove_browser.py`` runs the real one.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from limbd.sinks import raw_frames
from limbd.sinks.mcap_reader import iter_raw_frames
from limbd.xbus.frame import Frame, FrameReader

REPO = Path(__file__).resolve().parents[1]
SCHEMAS = REPO / "protocol" / "schemas"
LEGACY = REPO / "fixtures" / "recordings" / "limbd-0.1.0-process.mcap"
#: the bytes of fixtures/straight.mtb that limbd 0.1.0 processed into LEGACY
LEGACY_SOURCE_BYTES = 40000
SHIPPED = sorted(SCHEMAS.rglob("*.json"))


def _js(value: Any) -> str:
    """``JSON.stringify(value)`` as a template literal prints it (a missing key: ``undefined``)."""
    return "undefined" if value is None else json.dumps(value)


class Unsupported(ValueError):
    """What Foxglove would list as a Problem for this schema."""


def foxglove_fields(schema: dict[str, Any], path: tuple[str, ...] = ()) -> dict[str, str]:
    """``{field path: Foxglove type}`` as Foxglove's JSON-schema reader builds it; raises
    :class:`Unsupported` with Foxglove's own wording where it would fail."""
    if schema.get("type") != "object":
        where = ".".join(path) or "root"
        raise Unsupported(f'Expected "type": "object" for schema {where}, got {schema.get("type")!r}')
    if not isinstance(schema.get("properties"), dict):  # Object.entries(undefined) throws
        raise Unsupported(f"object {'.'.join(path) or 'root'} without properties")
    out: dict[str, str] = {}
    for name, field in schema["properties"].items():
        where = ".".join((*path, name))
        if isinstance(field.get("oneOf"), list):
            if all(isinstance(alt.get("const"), (int, float)) and not isinstance(alt.get("const"), bool)
                   for alt in field["oneOf"]):
                out[where] = "uint32 enum"
                continue
            raise Unsupported(f"Unsupported type for {where}: oneOf alternatives must have number values")
        t = field.get("type")
        if t == "boolean":
            out[where] = "bool"
        elif t == "string":
            if field.get("contentEncoding") not in (None, "base64"):
                raise Unsupported(f"Unsupported contentEncoding {field['contentEncoding']!r} in {where}")
            out[where] = "uint8[]" if field.get("contentEncoding") == "base64" else "string"
        elif t in ("number", "integer"):
            out[where] = "float64"
        elif t == "object":
            out.update(foxglove_fields(field, (*path, name)))
        elif t == "array":
            items = field.get("items") or {}
            it = items.get("type")
            if it == "string" and items.get("contentEncoding") is not None:
                raise Unsupported(f"Unsupported contentEncoding for array item {where}")
            if it in ("boolean", "string", "number", "integer"):
                out[where] = f"{it}[]"
            elif it == "object":
                out.update({k + "[]": v for k, v in foxglove_fields(items, (*path, name)).items()})
            else:
                raise Unsupported(f"Unsupported type {_js(it)} for array item {where}")
        else:
            raise Unsupported(f"Unsupported type {_js(t)} for {where}")
    return out


def constructs(node: Any, where: str = "") -> list[str]:
    """JSON Schema constructs outside Foxglove's subset anywhere in the schema (also where the
    reader would not look, e.g. ``$defs`` nobody references): one line each."""
    bad: list[str] = []
    if isinstance(node, dict):
        for key in ("$ref", "$defs", "definitions", "anyOf", "allOf", "not", "if", "patternProperties"):
            if key in node:
                bad.append(f"{where or '/'}: {key}")
        t = node.get("type")
        if isinstance(t, list) or t == "null":
            bad.append(f"{where or '/'}: type {t!r}")
        if "enum" in node and t != "string":
            bad.append(f"{where or '/'}: enum without \"type\": \"string\"")
        if "enum" in node and any(not isinstance(v, str) for v in node["enum"]):
            bad.append(f"{where or '/'}: enum with a non-string value")
        if "const" in node and "title" not in node:
            bad.append(f"{where or '/'}: const outside a titled oneOf")
        for key, value in node.items():
            if key in ("enum", "const", "default", "examples"):
                continue
            bad += constructs(value, f"{where}/{key}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            bad += constructs(value, f"{where}/{i}")
    return bad


@pytest.mark.parametrize("path", SHIPPED, ids=[str(p.relative_to(SCHEMAS)) for p in SHIPPED])
def test_every_shipped_schema_is_in_foxglove_subset(path: Path) -> None:
    schema = json.loads(path.read_text())
    assert constructs(schema) == []
    fields = foxglove_fields(schema)
    assert fields  # something Foxglove can plot and show
    jsonschema.Draft202012Validator.check_schema(schema)


def test_the_check_rejects_what_foxglove_rejected_in_0_1_recordings() -> None:
    """The 0.1 schemas gave these Problems in Studio 1.48 (tools/foxglove_check, issue 15):
    the port must find the same field first, and the construct scan must flag each file."""
    with open(LEGACY, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    by_topic = {c.topic: summary.schemas.get(c.schema_id) for c in summary.channels.values()}
    seen = {}
    for topic, sch in by_topic.items():
        if sch is None or topic == "/log":  # /log's 0.1 schema was within the subset (no Problem)
            continue
        old = json.loads(sch.data)
        assert constructs(old), topic
        with pytest.raises(Unsupported) as exc:
            foxglove_fields(old)
        seen[topic] = str(exc.value)
    # Studio 1.48's words for these channels on this very file (its Problems panel)
    assert seen["/tf"] == "Unsupported type undefined for transforms.timestamp"
    assert seen["/leg/scene"] == "Unsupported type undefined for deletions.timestamp"
    assert seen["/limb/pose"] == "Unsupported type undefined for segments.thigh"
    assert seen["/limb/stride"] == "Unsupported type undefined for start"
    assert foxglove_fields(json.loads(by_topic["/log"].data))
    assert by_topic["/xbus/raw"] is None  # schema-less, message encoding "xbus": "Unsupported encoding xbus"


@pytest.mark.parametrize(
    "fragment",
    [
        {"type": ["number", "null"]},
        {"enum": ["a", "b"]},
        {"oneOf": [{"type": "object", "properties": {}}, {"type": "null"}]},
        {"$ref": "#/$defs/x"},
        {"type": "object"},
        {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
        {"type": "null"},
    ],
)
def test_each_unsupported_construct_is_caught(fragment: dict[str, Any]) -> None:
    schema = {"type": "object", "properties": {"f": fragment}}
    with pytest.raises(Unsupported):
        foxglove_fields(schema)
    if fragment != {"type": "object"} and "items" not in fragment:
        assert constructs(schema)


def test_foxglove_schemas_are_the_official_text() -> None:
    """Written by tools/foxglove_check/export_schemas.mjs from @foxglove/schemas (its --check,
    run by tests/test_foxglove_browser.py, compares byte for byte)."""
    for name in ("FrameTransforms", "SceneUpdate", "Log"):
        s = json.loads((SCHEMAS / "foxglove" / f"{name}.json").read_text())
        assert s["title"] == f"foxglove.{name}"
        assert s["$comment"] == "Generated by https://github.com/foxglove/foxglove-sdk"


def _recorded(path: Path) -> list[tuple[Any, Any, Any]]:
    with open(path, "rb") as f:
        return list(make_reader(f).iter_messages())


def _xbus_frames(data: bytes) -> list[bytes]:
    """The complete frames of a raw XBus byte stream, parsed by the protocol core."""
    return [fr.to_bytes() for fr in FrameReader().feed(data) if isinstance(fr, Frame)]


def _check_recording(path: Path) -> dict[str, int]:
    """Every message of every channel decodes with what the file itself carries: JSON against its
    embedded schema text (Draft 2020-12), /xbus/raw through the protobuf runtime built from the
    embedded FileDescriptorSet. Returns messages per topic."""
    validators: dict[int, Any] = {}
    classes: dict[int, Any] = {}
    counts: dict[str, int] = {}
    for schema, channel, msg in _recorded(path):
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        assert channel.message_encoding in ("json", "protobuf"), channel
        if channel.message_encoding == "json":
            assert schema.encoding == "jsonschema"
            v = validators.get(schema.id)
            if v is None:
                s = json.loads(schema.data)
                assert constructs(s) == [], schema.name
                foxglove_fields(s)
                v = validators[schema.id] = jsonschema.Draft202012Validator(s)
            v.validate(json.loads(msg.data))
        else:
            assert (schema.name, schema.encoding) == ("limbd.XbusFrame", "protobuf")
            cls = classes.get(schema.id)
            if cls is None:
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fd)
                cls = classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            frame = cls.FromString(msg.data).frame
            assert frame[:1] == b"\xfa" and len(frame) >= 5
    return counts


def test_process_out_recording_decodes_with_its_embedded_schemas(tmp_path: Path) -> None:
    out = tmp_path / "straight.mcap"
    mtb = REPO / "fixtures" / "straight.mtb"
    r = subprocess.run([sys.executable, "-m", "limbd", "process", str(mtb), "--out", str(out),
                        "--summary", str(tmp_path / "s.json")], capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr
    counts = _check_recording(out)
    assert {"/xbus/raw", "/limb/pose", "/limb/stride", "/tf", "/leg/scene"} <= set(counts)
    assert "/limb/imu" not in counts  # the default layout: rebuilt from /xbus/raw (docs/recording-layout.md)
    assert counts["/limb/stride"] == json.loads((tmp_path / "s.json").read_text())["n_strides"]
    # and the frames inside the protobuf are the .mtb's, byte for byte
    assert list(iter_raw_frames(out)) == _xbus_frames(mtb.read_bytes())


def test_raw_frame_descriptor_matches_protobuf_runtime() -> None:
    """The hand-written FileDescriptorSet is what descriptor_pb2 builds for XbusFrame.proto, and
    the hand-written wire form is what the generated class reads and writes."""
    built = descriptor_pb2.FileDescriptorProto(name="limbd/XbusFrame.proto", package="limbd", syntax="proto3")
    msg = built.message_type.add(name="XbusFrame")
    msg.field.add(name="frame", number=1, label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL,
                  type=descriptor_pb2.FieldDescriptorProto.TYPE_BYTES, json_name="frame")
    shipped = descriptor_pb2.FileDescriptorSet.FromString(raw_frames.DESCRIPTOR_SET)
    assert list(shipped.file) == [built]
    proto = (SCHEMAS / "XbusFrame.proto").read_text()
    assert re.search(r"message XbusFrame \{\s*bytes frame = 1;\s*\}", proto) and "package limbd;" in proto
    pool = descriptor_pool.DescriptorPool()
    pool.Add(built)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("limbd.XbusFrame"))
    for n in (0, 5, 115, 127, 128, 300, 2000, 70000):
        frame = bytes(i % 251 for i in range(n))
        assert cls.FromString(raw_frames.encode(frame)).frame == frame
        assert raw_frames.decode(cls(frame=frame).SerializeToString()) == frame
    with pytest.raises(ValueError):
        raw_frames.decode(b"\x0a\x05abc")  # the field runs past the end


def test_legacy_recording_still_reads_in_info_process_and_replay(tmp_path: Path) -> None:
    """A file written by limbd 0.1.0 (/xbus/raw schema-less, encoding "xbus"): the reader gives the
    same frames the .mtb holds, and the CLI verbs work on it."""
    with open(LEGACY, "rb") as f:
        channels = {c.topic: c for c in make_reader(f).get_summary().channels.values()}
    assert channels["/xbus/raw"].message_encoding == "xbus" and channels["/xbus/raw"].schema_id == 0
    source = (REPO / "fixtures" / "straight.mtb").read_bytes()[:LEGACY_SOURCE_BYTES]
    expected = _xbus_frames(source)
    assert list(iter_raw_frames(LEGACY)) == expected

    info = subprocess.run([sys.executable, "-m", "limbd", "info", str(LEGACY)], capture_output=True, text=True,
                          timeout=60)
    assert info.returncode == 0, info.stderr
    assert f"{len(expected)} raw Xbus frames" in info.stdout

    out = tmp_path / "again.mcap"
    p = subprocess.run([sys.executable, "-m", "limbd", "process", str(LEGACY), "--out", str(out), "--full",
                        "--summary", str(tmp_path / "s.json")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert list(iter_raw_frames(out)) == expected  # re-recorded, now as limbd.XbusFrame
    legacy_poses = sum(1 for _s, c, _m in _recorded(LEGACY) if c.topic == "/limb/pose")
    assert _check_recording(out)["/limb/pose"] == legacy_poses

    rep = subprocess.run([sys.executable, "-m", "limbd", "replay", str(LEGACY), "--speed", "50", "--listen",
                          "tcp/127.0.0.1:0"], capture_output=True, text=True, timeout=60)
    assert rep.returncode == 0, rep.stderr
    assert f"limbd replay: {legacy_poses} messages" in rep.stderr
