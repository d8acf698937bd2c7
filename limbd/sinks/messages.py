"""Message encoding against the language-neutral contract in ``protocol/``.

Why a module of its own: the same bytes go to Zenoh and into the MCAP recording, and the same
schema text is embedded in both (MCAP schema records, the Zenoh encoding's schema name), so a
C++ or Rust reader needs only ``protocol/``.

The bytes are defined by :func:`encode_generic`: one pass that rounds floats (6 decimals: 1 µm,
1e-6 rad — far below sensor noise, and a third fewer bytes), then the C JSON encoder; ~30 µs for
a full pose on the dev VM, most of it ``round()`` (a dtoa + strtod per float) and ``repr()``.
``encode`` runs 5 times per sample at 100 Hz (pose, 3 IMU, /tf), so for the hot shapes
(``limbd.LimbPose``, ``limbd.ImuSample``; ``/tf`` in ``foxglove.py``) it uses hand-written
formatters that print **the same bytes**: all floats of a message go through one ``"%.6f"``
format call (the very digits ``round(x, 6)`` keeps) and two C regex passes that turn them into
what ``repr(round(x, 6))`` prints. Anything else — another shape, an extra or missing key, an
int or numpy value where a float is usual, NaN/inf, |x| >= 1e9 — takes the generic path.
``tests/test_fast_encode.py`` checks the byte equality (hypothesis + real pipeline output).
"""

from __future__ import annotations

import functools
import itertools
import json
import re
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from importlib.resources import files
from typing import Any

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

DECIMALS = 6

_dumps = json.JSONEncoder(separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode


def _clean(o: Any, _round=round, _float=float, _dict=dict, _list=list, _tuple=tuple) -> Any:
    """Round floats, map non-finite floats to null, turn numpy values into plain Python.

    ``o - o == 0.0`` is the cheapest finite test (NaN and ±inf give NaN). The type dispatch is on
    exact types first because ``isinstance`` chains are measurably slower at this rate.
    """
    t = type(o)
    if t is _float:
        return _round(o, DECIMALS) if o - o == 0.0 else None
    if t is _dict:
        return {k: _clean(v) for k, v in o.items()}
    if t is _list or t is _tuple:
        return [_clean(v) for v in o]
    if o is None or t is int or t is str or t is bool:
        return o
    tolist = getattr(o, "tolist", None)  # numpy arrays and numpy scalars
    if tolist is not None:
        return _clean(tolist())
    if isinstance(o, Mapping):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, float):
        return _clean(float(o))
    if isinstance(o, int):
        return int(o)
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    raise TypeError(f"cannot encode {type(o).__name__} as JSON")


def encode_generic(msg: Mapping[str, Any]) -> bytes:
    """The reference encoding: compact UTF-8 JSON, floats rounded to 6 decimals, NaN/inf as null.

    Kept callable on its own because it *defines* the bytes: every fast path in limbd must give
    exactly this output, and falls back to it for any input it was not written for.
    """
    return _dumps(_clean(msg)).encode()


def encode(msg: Mapping[str, Any]) -> bytes:
    """Compact UTF-8 JSON of ``msg``: floats rounded to 6 decimals, NaN/inf as null.

    Always the bytes of :func:`encode_generic`; a dict shaped like a ``limbd.LimbPose`` or a
    ``limbd.ImuSample`` goes through its fast formatter (the pipeline calls this 4 times per
    sample, so the dispatch is two ``len`` tests and costs other messages nothing measurable).
    """
    if type(msg) is dict:
        n = len(msg)
        try:
            if n == 13 or n == 14:
                fast = _pose_fast(msg)
            elif n == 8 or n == 9:
                fast = _imu_fast(msg)
            else:
                fast = None
        except Exception:  # a shape the fast path did not foresee: the generic path decides
            fast = None
        if fast is not None:
            return fast
    return _dumps(_clean(msg)).encode()


def encode_pose(msg: Mapping[str, Any]) -> bytes:
    """A ``limbd.LimbPose`` (``LimbPose.to_message()`` + ``stamp_ns``, optional ``"replay"``).

    The same bytes as :func:`encode_generic`, ~4x faster; any other shape is encoded generically.
    """
    fast = _pose_fast(msg) if type(msg) is dict else None
    return fast if fast is not None else _dumps(_clean(msg)).encode()


def encode_imu(msg: Mapping[str, Any]) -> bytes:
    """A ``limbd.ImuSample`` as built by the pipeline; same bytes as :func:`encode_generic`."""
    fast = _imu_fast(msg) if type(msg) is dict else None
    return fast if fast is not None else _dumps(_clean(msg)).encode()


# --- the fast paths -----------------------------------------------------------------------
#
# Why "%.6f" gives the bytes of repr(round(x, 6)): CPython's round(x, 6) takes the digits of
# dtoa mode 3 with 6 decimals (correctly rounded from the exact binary value, ties to even) and
# converts that decimal D back to the nearest double y; "%.6f" prints the very same digits D.
# repr(y) is the shortest string that reads back as y. Below 2**32 two different 6-decimal
# numbers are more than an ulp apart, so no string shorter than D (nor another one as short) reads
# back as y: repr(y) is D without its trailing zeros (keeping ".0"), in fixed notation for
# 1e-4 <= |y| < 1e16 and as "1.2e-05" / "3e-06" below 1e-4; D = 0 keeps x's sign ("-0.0"), as
# round() does. The fast paths stop at |x| < 1e9 and leave NaN/inf (null) to the generic path.
#
# Each float is followed by \x01 while its text is fixed up: a single-character separator keeps
# every pass over the string a C loop (split, join, one replace, one rare regex).

_SEP = "\x01"
#: "%.6f\x01" repeated n times, by n
_FMT: list[str] = ["%.6f\x01" * n for n in range(64)]
_ZEROS = itertools.repeat("0")
#: "0.0000" + 1 or 2 digits as a whole (trimmed) float: below 1e-4 repr writes an exponent
_TINY = re.compile(r"0\.0000(\d)(\d?)\x01")
_FLOAT_ONLY = {float}
_LIMIT = 1e9


def _tiny(m: re.Match[str]) -> str:
    """``0.000012`` -> ``1.2e-05``, ``0.00001`` -> ``1e-05``, ``0.000003`` -> ``3e-06``;
    ``10.00001`` (the match is the tail of a larger number) is left alone."""
    i = m.start()
    if i and m.string[i - 1] in "0123456789":
        return m.group(0)
    a, b = m.groups()
    if a == "0":
        return f"{b}e-06\x01"
    return f"{a}.{b}e-05\x01" if b else f"{a}e-05\x01"


def float_texts(values: list[Any]) -> list[str] | None:
    """The JSON text :func:`encode` writes for each value (``repr(round(x, 6))``), or ``None``.

    ``None`` when a value is not an exact finite ``float`` with ``|x| < 1e9`` (an int, a bool,
    numpy, NaN, inf, huge): the caller then takes the generic path, which knows what to do with
    it. One ``%`` format call and a few C string passes for all the floats of a message, instead
    of a ``round()`` and a ``repr()`` (≈ 0.45 µs) per float.
    """
    if not _ENABLED or set(map(type, values)) != _FLOAT_ONLY or max(values) >= _LIMIT or min(values) <= -_LIMIT:
        return None
    n = len(values)
    s = (_FMT[n] if n < 64 else "%.6f\x01" * n) % tuple(values)
    if "n" in s:  # "nan": max/min cannot see it
        return None
    texts = list(map(str.rstrip, s.split(_SEP), _ZEROS))  # "1.500000" -> "1.5", "2.000000" -> "2."
    if "0.0000" in s or ".000000" in s:  # a value below 1e-4 (or zero), or an integral one: rarer
        s = _SEP.join(texts)
        if "0.0000" in s:
            s = _TINY.sub(_tiny, s)
        texts = s.replace("." + _SEP, ".0" + _SEP).split(_SEP)
    texts.pop()  # after the last separator
    return texts


def _self_check() -> bool:
    """Whether :func:`float_texts` agrees with ``repr(round(x, 6))`` on this interpreter.

    The equivalence argued above rests on CPython's correctly rounded dtoa (``round`` and ``%``
    share it); an interpreter built otherwise (or PyPy) gets the generic path everywhere instead
    of wrong bytes. ~2 ms at import, on the boundaries where rounding or notation changes.
    """
    values = [0.0, -0.0, 1.0, -2.0, 1e-4, -1e-4, 5e-7, -5e-7, 1.5e-6, 0.0000125, 123.4564995, 999_999_999.9]
    for k in range(-1200, 1200, 7):
        values += [k / 1e6, (k + 0.5) / 1e6, 0.1 + (k + 0.5) / 1e6, 1e4 + k / 1e6, 3.0 * k + 0.0000005]
    try:
        return all(
            float_texts(values[i : i + 50]) == [repr(round(x, 6)) for x in values[i : i + 50]]
            for i in range(0, len(values), 50)
        )
    except Exception:
        return False


_ENABLED = True
_ENABLED = _self_check()


_encode_basestring: Any = getattr(json.encoder, "c_encode_basestring", None) or json.encoder.encode_basestring
#: str -> its JSON literal as the C encoder writes it (ensure_ascii=False), "%" doubled for templates
_QUOTED: dict[str, str] = {}


def _quoted(s: str) -> str:
    """JSON string literal of ``s`` (an exact ``str``) for a %-template."""
    r = _QUOTED.get(s)
    if r is None:
        r = _encode_basestring(s).replace("%", "%%")
        if len(_QUOTED) < 512:  # segment names and phases: a handful; never grows without bound
            _QUOTED[s] = r
    return r


_POSE_KEYS = (
    "t",
    "seq",
    "stamp_ns",
    "segments",
    "foot",
    "joints",
    "angles_deg",
    "phase",
    "stance",
    "stride",
    "missing",
    "mag_used",
    "frame_provisional",
    "joints_calibrated",
)
_POSE_KEYS_REPLAY = (*_POSE_KEYS, "replay")
_FOOT_KEYS = ("position", "velocity")
_JOINT_KEYS = ("ankle", "knee", "hip")
_ANGLE_KEYS = ("hip_flexion", "knee_flexion", "ankle_dorsiflexion")
_IMU_KEYS = ("segment", "bid", "t", "seq", "stamp_ns", "acc", "gyr", "mag")
_IMU_KEYS_REPLAY = (*_IMU_KEYS, "replay")
_V3 = "[%s,%s,%s]"
_Q4 = ':{"q":[%s,%s,%s,%s]}'
_JSON_BOOL = {True: "true", False: "false"}


def _tail(msg: dict[str, Any], keys: tuple[str, ...], plain: tuple[str, ...], replay: tuple[str, ...]) -> str | None:
    """What closes the message after its fixed keys: ``}`` or ``,"replay":true}``; None: not this shape."""
    if keys == plain:
        return "}"
    if keys == replay:
        r = msg["replay"]
        if r is True or r is False:
            return f',"replay":{_JSON_BOOL[r]}}}'
    return None


def _v3(v: Any, nums: list[Any]) -> str | None:
    """Template of a 3-vector (its values go to ``nums``) or of null; None: neither."""
    if (type(v) is list or type(v) is tuple) and len(v) == 3:
        nums += v
        return _V3
    return "null" if v is None else None


def _pose_fast(msg: dict[str, Any]) -> bytes | None:
    """``limbd.LimbPose`` exactly as :func:`encode_generic` writes it; None: not that shape."""
    tail = _tail(msg, tuple(msg), _POSE_KEYS, _POSE_KEYS_REPLAY)
    if tail is None:
        return None
    t, seq, stamp_ns, segs, foot, joints, angles, phase, stance, stride, missing, mag, provisional, calibrated, *_ = (
        msg.values()
    )
    if not (type(seq) is int and type(stamp_ns) is int and type(stride) is int and type(missing) is int):
        return None
    if not ((stance is True or stance is False) and (provisional is True or provisional is False)):
        return None
    if not (calibrated is True or calibrated is False):
        return None
    if type(segs) is not dict or type(joints) is not dict or type(angles) is not dict or type(mag) is not dict:
        return None
    if tuple(joints) != _JOINT_KEYS or tuple(angles) != _ANGLE_KEYS:
        return None
    nums: list[Any] = [t]
    seg_parts = []
    for name, seg in segs.items():
        if type(name) is not str or type(seg) is not dict or len(seg) != 1:
            return None
        q = seg.get("q")
        if not (type(q) is list or type(q) is tuple) or len(q) != 4:
            return None
        nums += q
        seg_parts.append(_quoted(name) + _Q4)
    if foot is None:
        foot_s: str | None = "null"
    elif type(foot) is dict and tuple(foot) == _FOOT_KEYS:
        pos = _v3(foot["position"], nums)
        vel = _v3(foot["velocity"], nums)
        if pos is None or vel is None:
            return None
        foot_s = f'{{"position":{pos},"velocity":{vel}}}'
    else:
        return None
    ankle = _v3(joints["ankle"], nums)
    knee = _v3(joints["knee"], nums)
    hip = _v3(joints["hip"], nums)
    if ankle is None or knee is None or hip is None:
        return None
    ang = []
    for a in angles.values():
        if a is None:
            ang.append("null")
        else:
            nums.append(a)  # its type is checked with the others in float_texts
            ang.append("%s")
    if phase is None:
        phase_s = "null"
    elif type(phase) is str:
        phase_s = _quoted(phase)
    else:
        return None
    mag_parts = []
    for name, used in mag.items():
        if type(name) is not str or not (used is True or used is False):
            return None
        mag_parts.append(_quoted(name) + (":true" if used else ":false"))
    texts = float_texts(nums)
    if texts is None:
        return None
    template = (
        f'{{"t":%s,"seq":{seq},"stamp_ns":{stamp_ns},"segments":{{{",".join(seg_parts)}}},"foot":{foot_s},'
        f'"joints":{{"ankle":{ankle},"knee":{knee},"hip":{hip}}},'
        f'"angles_deg":{{"hip_flexion":{ang[0]},"knee_flexion":{ang[1]},"ankle_dorsiflexion":{ang[2]}}},'
        f'"phase":{phase_s},"stance":{_JSON_BOOL[stance]},"stride":{stride},"missing":{missing},'
        f'"mag_used":{{{",".join(mag_parts)}}},"frame_provisional":{_JSON_BOOL[provisional]},'
        f'"joints_calibrated":{_JSON_BOOL[calibrated]}{tail}'
    )
    return (template % tuple(texts)).encode()


def _imu_fast(msg: dict[str, Any]) -> bytes | None:
    """``limbd.ImuSample`` exactly as :func:`encode_generic` writes it; None: not that shape."""
    tail = _tail(msg, tuple(msg), _IMU_KEYS, _IMU_KEYS_REPLAY)
    if tail is None:
        return None
    segment, bid, t, seq, stamp_ns, acc, gyr, mag, *_ = msg.values()
    if not (type(segment) is str and type(bid) is int and type(seq) is int and type(stamp_ns) is int):
        return None
    nums: list[Any] = [t]
    acc_s = _v3(acc, nums)
    gyr_s = _v3(gyr, nums)
    mag_s = _v3(mag, nums)
    if acc_s is None or gyr_s is None or mag_s is None:
        return None
    texts = float_texts(nums)
    if texts is None:
        return None
    template = (
        f'{{"segment":{_quoted(segment)},"bid":{bid},"t":%s,"seq":{seq},"stamp_ns":{stamp_ns},'
        f'"acc":{acc_s},"gyr":{gyr_s},"mag":{mag_s}{tail}'
    )
    return (template % tuple(texts)).encode()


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
    return files("limbd.protocol").joinpath("schemas", *rel.split("/")).read_bytes()


def schema(name: str) -> dict[str, Any]:
    """The parsed JSON Schema of ``name``."""
    return json.loads(schema_text(name))


@functools.cache
def keys_contract() -> dict[str, Any]:
    """``protocol/keys.json``: the key expressions as data."""
    return json.loads(files("limbd.protocol").joinpath("keys.json").read_bytes())


def validator(name: str) -> Any:
    """A ``jsonschema`` validator for ``name`` (``jsonschema`` is a test/tool dependency only)."""
    import jsonschema

    return jsonschema.Draft202012Validator(schema(name))


# --- the Zenoh attachment: rmw_zenoh's first 16 bytes (seq, source timestamp), then our flags ---

_ATT = struct.Struct("<qqB")
ATTACHMENT_SIZE = _ATT.size  # 17
FLAG_REPLAY = 0x01


@dataclass(frozen=True)
class Attachment:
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
