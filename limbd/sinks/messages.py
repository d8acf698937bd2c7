"""Message encoding against the language-neutral contract in ``protocol/``.

Why a module of its own: the same bytes go to Zenoh and into the MCAP recording, and the same
schema text is embedded in both (MCAP schema records, the Zenoh encoding's schema name), so a
C++ or Rust reader needs only ``protocol/``.

The messages are defined once, as typed ``msgspec.Struct`` classes in :mod:`limbd.sinks.model`;
one library encoder (``msgspec.json``, compiled) writes every message. Floats carry 6 decimals
(protocol/README.md): the hot messages (pose, IMU sample, /tf; 5 per sample at 100 Hz) are built
with their floats already rounded and go straight to the encoder (:func:`encode_rounded`, ~2 µs a
pose); anything else passes :func:`encode`, which rounds generically first (1 Hz messages: the
pass costs nothing that matters there).
"""

from __future__ import annotations

import functools
import json
import struct
from collections.abc import Mapping
from typing import Any

from limbd.frozen import Frozen
from limbd.sinks.model import DECIMALS as DECIMALS  # re-exported: the wire precision
from limbd.sinks.model import ENCODER

LIMB_POSE = "limbd.LimbPose"
STRIDE = "limbd.Stride"
IMU_SAMPLE = "limbd.ImuSample"
STATUS = "limbd.Status"
DEVICE_INFO = "limbd.DeviceInfo"

FRAME_TRANSFORMS = "foxglove.FrameTransforms"
SCENE_UPDATE = "foxglove.SceneUpdate"
LOG = "foxglove.Log"

#: schema name -> file under ``protocol/schemas/``
SCHEMA_FILES: dict[str, str] = {
    LIMB_POSE: "LimbPose.json",
    STRIDE: "Stride.json",
    IMU_SAMPLE: "ImuSample.json",
    STATUS: "Status.json",
    DEVICE_INFO: "DeviceInfo.json",
    FRAME_TRANSFORMS: "foxglove/FrameTransforms.json",
    SCENE_UPDATE: "foxglove/SceneUpdate.json",
    LOG: "foxglove/Log.json",
}
LIMBD_SCHEMAS = (LIMB_POSE, STRIDE, IMU_SAMPLE, STATUS, DEVICE_INFO)

#: Zenoh payload encoding (the schema name is appended: ``application/json;limbd.LimbPose``)
ENCODING = "application/json"

_encode = ENCODER.encode


def _clean(o: Any, _round=round, _float=float, _dict=dict, _list=list, _tuple=tuple) -> Any:
    """Round floats, map non-finite floats to null, turn numpy values into plain Python, and leave
    out a key whose value is ``None`` (or non-finite).

    Why omitted rather than null: the schemas are written in the subset of JSON Schema that
    Foxglove's reader understands, one type per field, so "no value" is a missing optional field
    (``protocol/README.md``); a null inside a list (a NaN component) stays null.

    ``o - o == 0.0`` is the cheapest finite test (NaN and ±inf give NaN). The type dispatch is on
    exact types first because ``isinstance`` chains are measurably slower.
    """
    t = type(o)
    if t is _float:
        return _round(o, DECIMALS) if o - o == 0.0 else None
    if t is _dict:
        return {k: c for k, v in o.items() if (c := _clean(v)) is not None}
    if t is _list or t is _tuple:
        return [_clean(v) for v in o]
    if o is None or t is int or t is str or t is bool:
        return o
    tolist = getattr(o, "tolist", None)  # numpy arrays and numpy scalars
    if tolist is not None:
        return _clean(tolist())
    if isinstance(o, Mapping):
        return {str(k): c for k, v in o.items() if (c := _clean(v)) is not None}
    if isinstance(o, float):
        return _clean(float(o))
    if isinstance(o, int):
        return int(o)
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if hasattr(o, "__struct_fields__"):  # a limbd.sinks.model Struct: encoded as it is
        return o
    raise TypeError(f"cannot encode {type(o).__name__} as JSON")


def encode(msg: Any) -> bytes:
    """Compact UTF-8 JSON of ``msg`` (a dict or a model Struct): floats rounded to 6 decimals,
    NaN/inf as null, numpy values as plain numbers."""
    return _encode(_clean(msg))


def encode_rounded(msg: Any) -> bytes:
    """Compact UTF-8 JSON of a message whose floats are already rounded where it was built
    (``LimbPose.to_message()``, the pipeline's IMU samples, ``foxglove.frame_transforms``):
    the encoder alone, no second pass. NaN/inf still come out as null."""
    return _encode(msg)


def decode(payload: bytes | bytearray | memoryview | str) -> Any:
    """The inverse of :func:`encode` (any JSON, for echo/replay/client)."""
    return json.loads(bytes(payload) if not isinstance(payload, str) else payload)


@functools.cache
def schema_text(name: str) -> bytes:
    """The JSON Schema text of ``name`` exactly as shipped in ``protocol/schemas/``.

    Read through ``importlib.resources`` so the same bytes are found in a checkout, an editable
    install and a wheel (pyproject maps ``protocol/`` to ``limbd.protocol``).
    """
    try:
        rel = SCHEMA_FILES[name]
    except KeyError:
        raise KeyError(f"unknown schema {name!r} (known: {', '.join(SCHEMA_FILES)})") from None
    from importlib.resources import files  # here: 3 ms of imports that only a recorder's schemas need

    return files("limbd.protocol").joinpath("schemas", *rel.split("/")).read_bytes()


def schema(name: str) -> dict[str, Any]:
    """The parsed JSON Schema of ``name``."""
    return json.loads(schema_text(name))


@functools.cache
def keys_contract() -> dict[str, Any]:
    """``protocol/keys.json``: the key expressions as data."""
    from importlib.resources import files  # here: see schema_text

    return json.loads(files("limbd.protocol").joinpath("keys.json").read_bytes())


def validator(name: str) -> Any:
    """A ``jsonschema`` validator for ``name`` (``jsonschema`` is a test/tool dependency only)."""
    import jsonschema

    return jsonschema.Draft202012Validator(schema(name))


# --- the Zenoh attachment: rmw_zenoh's first 16 bytes (seq, source timestamp), then our flags ---

_ATT = struct.Struct("<qqB")
ATTACHMENT_SIZE = _ATT.size  # 17
FLAG_REPLAY = 0x01


class Attachment(Frozen):
    """What rides in every put's attachment: cheap to read without parsing the JSON."""

    seq: int
    stamp_ns: int
    replay: bool = False


def pack_attachment(seq: int, stamp_ns: int, replay: bool = False) -> bytes:
    """8 B LE int64 seq, 8 B LE int64 stamp (ns since epoch), 1 B flags (bit 0: replay)."""
    return _ATT.pack(int(seq), int(stamp_ns), FLAG_REPLAY if replay else 0)


def unpack_attachment(data: bytes | bytearray | memoryview | None) -> Attachment | None:
    """Parse an attachment; ``None`` if absent or shorter than 16 bytes. Extra bytes are ignored."""
    if data is None:
        return None
    b = bytes(data)
    if len(b) < 16:
        return None
    seq, stamp = struct.unpack_from("<qq", b)
    flags = b[16] if len(b) > 16 else 0
    return Attachment(seq, stamp, bool(flags & FLAG_REPLAY))
