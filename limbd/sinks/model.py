"""The typed message model: every message limbd publishes or records, defined once.

Why ``msgspec.Struct``: one declaration gives the field names, their types, which are required,
and a compiled encoder/decoder for them. ``tests/test_message_model.py`` compares these classes
with the schema text in ``protocol/schemas/`` (names, JSON types, required fields, recursively),
so a field cannot be added, renamed or retyped on one side only.

Conventions (protocol/README.md):
- SI units; floats carry 6 decimals on the wire (rounded where the message is built, see
  :func:`r6`); a quantity that cannot be computed (a segment not worn, NaN) is **omitted**, not
  null: every optional field defaults to ``None`` or ``UNSET`` and ``omit_defaults=True`` leaves
  it out (what Foxglove's JSON-schema reader expects; readers of older recordings also accept
  ``null``).
- Additional fields are allowed on decode (``forbid_unknown_fields`` is off): readers ignore
  what they do not know, so a newer writer never breaks an older reader.

The hot paths (pose, IMU sample, /tf at 100 Hz) build plain dicts / these Structs with the
floats already rounded and encode them with :data:`ENCODER` directly; see ``messages.encode``.
"""

from __future__ import annotations

from typing import Any, Literal

import msgspec
from msgspec import UNSET, Struct, UnsetType

# re-exported: the wire's rounding, a module of its own so that it compiles with the hot path
from limbd.sinks.rounding import DECIMALS as DECIMALS
from limbd.sinks.rounding import r6 as r6
from limbd.sinks.rounding import r6v as r6v

# --------------------------------------------------------------------------- helpers

def _enc_hook(o: Any) -> Any:
    """numpy scalars and arrays (estimator internals may hand them over) as plain Python."""
    tolist = getattr(o, "tolist", None)
    if tolist is not None:
        return tolist()
    raise NotImplementedError(f"cannot encode {type(o).__name__} as JSON")


#: the one JSON encoder of limbd (compact UTF-8; NaN/inf are written as null by msgspec)
ENCODER = msgspec.json.Encoder(enc_hook=_enc_hook)


class _Msg(Struct, kw_only=True, omit_defaults=True):
    """Base of every message: keyword construction, defaults omitted on the wire."""


# --------------------------------------------------------------------------- limbd.LimbPose

Phase = Literal["heel_strike", "foot_flat", "heel_off", "swing"]


class SegmentOrientation(_Msg):
    q: list[float]  # [w, x, y, z], segment -> world


class Segments(_Msg):
    thigh: SegmentOrientation | None = None
    shank: SegmentOrientation | None = None
    foot: SegmentOrientation | None = None


class FootTrajectory(_Msg):
    position: list[float] | None = None  # m, world
    velocity: list[float] | None = None  # m/s, world


class Joints(_Msg):
    ankle: list[float] | None = None
    knee: list[float] | None = None
    hip: list[float] | None = None


class JointAngles(_Msg):
    hip_flexion: float | None = None
    knee_flexion: float | None = None
    ankle_dorsiflexion: float | None = None


class MagUsed(_Msg):
    """Per worn segment: was the magnetometer used in this sample's orientation update."""

    thigh: bool | None = None
    shank: bool | None = None
    foot: bool | None = None


class LimbPose(_Msg):
    """``limbd.LimbPose``: the leg at one sample (``LimbPose.to_message()`` builds it)."""

    t: float
    seq: int
    stamp_ns: int
    segments: Segments
    foot: FootTrajectory | None = None
    joints: Joints | None = None
    angles_deg: JointAngles | None = None
    phase: Phase | None = None
    stance: bool | None = None
    stride: int | None = None
    state: str | None = None
    missing: int | None = None
    mag_used: MagUsed | None = None
    frame_provisional: bool | None = None
    joints_calibrated: bool | None = None  # angles provisional while false (shared contract)
    replay: bool | None = None


# --------------------------------------------------------------------------- limbd.Stride

StrideReason = Literal["", "not_aligned", "stance_missed", "saturated", "implausible_length", "gap"]


class PhaseDurations(_Msg):
    heel_strike: float | None = None
    foot_flat: float | None = None
    heel_off: float | None = None
    swing: float | None = None


class Stride(_Msg):
    """``limbd.Stride``: one completed stride. A stride without ``valid`` (older recordings) is valid."""

    index: int
    t_start: float
    t_end: float
    length_m: float
    duration_s: float
    length_3d_m: float | None = None
    height_change_m: float | None = None
    speed_mps: float | None = None
    phases_s: PhaseDurations | None = None
    start: list[float] | None = None
    end: list[float] | None = None
    clearance_m: float | None = None
    valid: bool | None = None
    reason: str | None = None  # "" when valid, else one of StrideReason
    replay: bool | None = None


# --------------------------------------------------------------------------- limbd.ImuSample


class ImuSample(_Msg):
    """``limbd.ImuSample``: one sensor's calibrated sample, sensor frame, SI (mag in a.u.)."""

    segment: str
    t: float
    seq: int
    acc: list[float]
    gyr: list[float]
    stamp_ns: int | None = None
    bid: int | None = None
    device_id: str | None = None
    mag: list[float] | None = None
    q: list[float] | None = None
    temp: float | None = None
    replay: bool | None = None


# --------------------------------------------------------------------------- limbd.Status


class LinkStatus(_Msg):
    state: Literal["connected", "connecting", "lost"]
    port: str | None = None
    since_s: float | None = None
    reconnects: int | None = None
    stale: bool | None = None  # no complete frame for [device] stale_after_s


class DeviceStatus(_Msg):
    master_id: str | None = None
    sensors: int | None = None
    battery_pct: float | None = None


AlignedBy = Literal["standstill", "walk"]


class EstimatorStatus(_Msg):
    state: str | None = None
    aligned: bool | None = None
    aligned_by: AlignedBy | None = None  # what the first alignment came from; absent before it
    t_aligned: float | None = None  # s, sample time of the first alignment; absent before it
    strides: int | None = None  # every stride completed, valid or not
    n_strides: int | None = None  # valid strides
    n_strides_invalid: int | None = None
    distance_m: float | None = None  # over the valid strides


class LastGap(_Msg):
    t_ns: int | None = None
    reason: str | None = None


class ReaderStatus(_Msg):
    """The frame reader's own counters."""

    frames: int | None = None
    bytes: int | None = None
    garbage_bytes: int | None = None
    checksum_errors: int | None = None
    truncated: int | None = None
    resyncs: int | None = None


class RecordingStatus(_Msg):
    state: Literal["ok", "disabled", "stopped_disk_full", "error"]
    file: str | None = None
    bytes: int | None = None
    messages: int | None = None
    files: int | None = None
    gaps: int | None = None
    last_gap: LastGap | None = None
    dropped: int | None = None
    error: str | None = None


class Status(_Msg):
    """``limbd.Status``: the daemon's health once a second."""

    stamp_ns: int
    link: LinkStatus
    recording: RecordingStatus
    t: float | None = None
    uptime_s: float | None = None
    version: str | None = None
    device: DeviceStatus | None = None
    estimator: EstimatorStatus | None = None
    rate_hz: float | None = None
    measured_rate_hz: float | None = None
    frames: int | None = None
    samples: int | None = None
    lost_samples: int | None = None
    checksum_errors: int | None = None
    garbage_bytes: int | None = None
    length_mismatches: int | None = None
    device_errors: int | None = None
    gaps: int | None = None
    reader: ReaderStatus | None = None
    host_dropped: int | None = None
    reconnects: int | None = None
    replay: bool | None = None


# --------------------------------------------------------------------------- limbd.DeviceInfo


class BusDevice(_Msg):
    bid: int
    device_id: str | None = None
    segment: str | None = None
    product_code: str | None = None
    firmware: str | None = None
    output_mode: str | None = None  # e.g. 0x0002, as the device reports it
    output_settings: str | None = None  # e.g. 0x00000001
    output: str | None = None
    data_length: int | None = None


class Bus(_Msg):
    port: str | None = None
    baudrate: int | None = None
    stop_bits: float | None = None  # what the host's line uses
    master_id: str | None = None
    xbus_master: bool | None = None  # an Xbus Master (else one MT alone)
    firmware: str | None = None
    product_code: str | None = None
    battery: float | None = None
    period: int | None = None  # sample period, ticks of 115200 Hz
    rate_hz: float | None = None
    devices: list[BusDevice] | None = None
    budget: dict[str, Any] | None = None  # the link budget (limbd.link.budget.Budget.to_dict())
    measuring: bool | None = None  # in Measurement after bring-up
    was_measuring: bool | None = None  # was already streaming when the daemon connected


class Body(_Msg):
    side: Literal["left", "right"] | None = None
    shank_length_m: float | None = None
    thigh_length_m: float | None = None


class DeviceInfo(_Msg):
    """``limbd.DeviceInfo``: the reply of ``<prefix>/info``."""

    version: str
    prefix: str
    started_ns: int | None = None
    port: str | None = None
    bus: Bus | None = None
    devices: list[BusDevice] | None = None
    segments: dict[str, Any] | None = None
    body: Body | None = None
    rate_hz: float | None = None
    config: dict[str, Any] | None = None
    keys: dict[str, str] | None = None
    commands: list[str] | None = None
    replay: bool | None = None
    recording: str | None = None


# --------------------------------------------------------------------------- foxglove.*
# Field for field the official schemas (protocol/schemas/foxglove/, from @foxglove/schemas):
# every field required there, so none has a default here.


class _Fox(Struct, kw_only=True):
    """Base of the foxglove.* messages: all fields required, none omitted."""


class Time(_Fox):
    """Foxglove ``time`` (its schema text leaves both optional; always written here)."""

    sec: int = 0
    nsec: int = 0


class Vector3(_Fox):
    x: float
    y: float
    z: float


class Quaternion(_Fox):
    x: float
    y: float
    z: float
    w: float


class Pose(_Fox):
    position: Vector3
    orientation: Quaternion


class Color(_Fox):
    r: float
    g: float
    b: float
    a: float


class FrameTransform(_Fox):
    timestamp: Time
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion


class FrameTransforms(_Fox):
    transforms: list[FrameTransform]


class KeyValuePair(_Fox):
    key: str
    value: str


class SpherePrimitive(_Fox):
    pose: Pose
    size: Vector3
    color: Color


class CubePrimitive(_Fox):
    pose: Pose
    size: Vector3
    color: Color


class CylinderPrimitive(_Fox):
    pose: Pose
    size: Vector3
    bottom_scale: float
    top_scale: float
    color: Color


class ArrowPrimitive(_Fox):
    pose: Pose
    shaft_length: float
    shaft_diameter: float
    head_length: float
    head_diameter: float
    color: Color


class LinePrimitive(_Fox):
    type: int  # 0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST
    pose: Pose
    thickness: float
    scale_invariant: bool
    points: list[Vector3]
    color: Color
    colors: list[Color]
    indices: list[int]


class TriangleListPrimitive(_Fox):
    pose: Pose
    points: list[Vector3]
    color: Color
    colors: list[Color]
    indices: list[int]


class TextPrimitive(_Fox):
    pose: Pose
    billboard: bool
    font_size: float
    scale_invariant: bool
    color: Color
    text: str


class ModelPrimitive(_Fox):
    pose: Pose
    scale: Vector3
    color: Color
    override_color: bool
    url: str
    media_type: str
    data: str  # base64


class SceneEntity(_Fox):
    timestamp: Time
    frame_id: str
    id: str
    lifetime: Time
    frame_locked: bool
    metadata: list[KeyValuePair]
    arrows: list[ArrowPrimitive]
    cubes: list[CubePrimitive]
    spheres: list[SpherePrimitive]
    cylinders: list[CylinderPrimitive]
    lines: list[LinePrimitive]
    triangles: list[TriangleListPrimitive]
    texts: list[TextPrimitive]
    models: list[ModelPrimitive]


class SceneEntityDeletion(_Fox):
    timestamp: Time
    type: int  # 0 MATCHING_ID, 1 ALL
    id: str


class SceneUpdate(_Fox):
    deletions: list[SceneEntityDeletion]
    entities: list[SceneEntity]


class Log(_Fox):
    timestamp: Time
    level: int  # 0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL
    message: str
    name: str
    file: str
    line: int


#: schema name -> its Struct (what tests/test_message_model.py checks against protocol/schemas/)
MODEL: dict[str, type[Struct]] = {
    "limbd.LimbPose": LimbPose,
    "limbd.Stride": Stride,
    "limbd.ImuSample": ImuSample,
    "limbd.Status": Status,
    "limbd.DeviceInfo": DeviceInfo,
    "foxglove.FrameTransforms": FrameTransforms,
    "foxglove.SceneUpdate": SceneUpdate,
    "foxglove.Log": Log,
}


def decode(payload: bytes | str, schema: str) -> Any:
    """Decode ``payload`` as the Struct of ``schema`` (validating types; unknown fields ignored)."""
    return msgspec.json.decode(payload, type=MODEL[schema])


__all__ = ["ENCODER", "MODEL", "UNSET", "UnsetType", "decode", "r6", "r6v"]
