"""Inputs and outputs of the estimator: ``ImuReading`` in, ``LimbPose`` / ``Stride`` out.

The ``to_message()`` methods are the single source of the ``limbd.LimbPose`` / ``limbd.Stride``
JSON shapes (DESIGN.md); the schema files in ``protocol/schemas/`` are written from them.
Objects use ``__slots__`` and plain tuples because one ``LimbPose`` is built for every sample.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from math import floor as _floor
from typing import Any, NamedTuple

from limbd.estimator.quat import Quat, Vec3
from limbd.frozen import Frozen

SEGMENTS = ("thigh", "shank", "foot")

PHASES = ("heel_strike", "foot_flat", "heel_off", "swing")
# why a stride is not to be trusted (``Stride.reason``); "" = valid. Checked in this order:
#   gap                 samples lost during the swing (bridged, but the motion in the hole is unknown)
#   saturated           the foot's gyro (or, for long, its accelerometer) clipped at the sensor range
#   stance_missed       no stance between two swings: two or more strides integrated as one
#   implausible_length  longer than its duration allows (speed above any gait's)
#   not_aligned         reserved: a stride the estimator completed without a levelled start
STRIDE_REASONS = ("gap", "saturated", "stance_missed", "implausible_length", "not_aligned")


class ImuReading(NamedTuple):
    """One sensor's calibrated sample in its own sensor frame (SI: m/s², rad/s; mag in a.u.)."""

    acc: tuple[float, float, float]
    gyr: tuple[float, float, float]
    mag: tuple[float, float, float] | None = None


def _vec(v: tuple[float, ...] | None) -> list[float] | None:
    """A vector as it goes on the wire: 6 decimals; ``None`` when unknown or not finite (the
    field is then omitted). ``floor(x·1e6 + 0.5) / 1e6`` is the nearest double to a 6-decimal
    number, so the encoder prints at most 6 decimals; 5x cheaper than ``round(x, 6)`` (no dtoa),
    and it raises on NaN/inf, which is how a non-finite value is caught here."""
    if v is None:
        return None
    try:
        return [_floor(c * 1e6 + 0.5) / 1e6 for c in v]
    except (ValueError, OverflowError):
        return None


def _num(x: float | None) -> float | None:
    """A scalar at 6 decimals; ``None`` (omitted) when unknown or not finite."""
    if x is None:
        return None
    try:
        return _floor(x * 1e6 + 0.5) / 1e6
    except (ValueError, OverflowError):
        return None


def _put(d: dict[str, Any], key: str, value: Any) -> None:
    """Set ``key`` unless ``value`` is ``None``: optional fields are omitted, not null (the
    message model's rule, which Foxglove's JSON-schema reader needs)."""
    if value is not None:
        d[key] = value


class LimbPose:
    """The limb at one sample, in the world frame (z up, x = forward at alignment, y left).

    Attributes are plain tuples; ``None`` where a quantity needs a segment that is not worn.
    ``stamp_ns`` defaults to ``round(t * 1e9)``; the pipeline may overwrite it with host time.
    """

    __slots__ = (
        "_mag",
        "_names",
        "angles_deg",
        "foot_position",
        "foot_velocity",
        "frame_provisional",
        "joints",
        "joints_calibrated",
        "missing",
        "phase",
        "segments",
        "seq",
        "stamp_ns",
        "stance",
        "stride",
        "t",
    )

    def __init__(
        self,
        t: float,
        seq: int,
        stamp_ns: int,
        segments: dict[str, Quat],
        foot_position: Vec3 | None,
        foot_velocity: Vec3 | None,
        joints: tuple[Vec3 | None, Vec3 | None, Vec3 | None],
        angles_deg: tuple[float | None, float | None, float | None],
        phase: str | None,
        stance: bool,
        stride: int,
        missing: int,
        mag_used: Sequence[bool],
        frame_provisional: bool,
        segment_names: tuple[str, ...] = (),
        joints_calibrated: bool = False,
    ) -> None:
        self.t = t
        self.seq = seq
        self.stamp_ns = stamp_ns
        self.segments = segments
        self.foot_position = foot_position
        self.foot_velocity = foot_velocity
        self.joints = joints  # (ankle, knee, hip)
        self.angles_deg = angles_deg  # (hip_flexion, knee_flexion, ankle_dorsiflexion)
        self.phase = phase
        self.stance = stance
        self.stride = stride
        self.missing = missing
        self._mag = mag_used
        self._names = segment_names or tuple(segments)
        self.frame_provisional = frame_provisional
        self.joints_calibrated = joints_calibrated

    @property
    def mag_used(self) -> dict[str, bool]:
        """Per worn segment: was the magnetometer used in this sample's orientation update."""
        return dict(zip(self._names, self._mag, strict=False))

    @property
    def ankle(self) -> Vec3 | None:
        return self.joints[0]

    @property
    def knee(self) -> Vec3 | None:
        return self.joints[1]

    @property
    def hip(self) -> Vec3 | None:
        return self.joints[2]

    def to_message(self) -> dict[str, Any]:
        """The ``limbd.LimbPose`` message (typed in ``limbd.sinks.model.LimbPose``; floats rounded
        to 6 decimals here, so the encoder needs no second pass). Shape (keys present unless noted)::

        {
          "t": float,                 # s since session start (sample counter based)
          "seq": int,                 # pose number, 0 = first pose after alignment
          "stamp_ns": int,
          "segments": {"thigh": {"q": [w, x, y, z]}, "shank": {...}, "foot": {...}},
                                      # only the worn segments are present; segment->world
          "foot": {"position": [x, y, z], "velocity": [vx, vy, vz]},   # absent: no foot
          "joints": {"ankle": [x, y, z], "knee": [...], "hip": [...]},  # each absent when unknown
          "angles_deg": {"hip_flexion": float, "knee_flexion": float,
                         "ankle_dorsiflexion": float},                  # each absent when unknown
          "phase": "heel_strike" | "foot_flat" | "heel_off" | "swing",  # absent: no foot
          "stance": bool,             # zero-velocity (foot flat) detected on this sample
          "stride": int,              # index of the stride in progress (0 before the first ends)
          "missing": int,             # samples lost just before this one (bridged)
          "mag_used": {"<segment>": bool},   # magnetometer used in this sample's update
          "frame_provisional": bool,  # world x not yet fixed by the first stride
          "joints_calibrated": bool   # joint centres located from the motion; false: the knee,
                                      # hip and angles assume the start-up posture (provisional)
        }
        """
        fp = self.foot_position
        ankle, knee, hip = self.joints
        hf, kf, ad = self.angles_deg
        joints: dict[str, Any] = {}
        _put(joints, "ankle", _vec(ankle))
        _put(joints, "knee", _vec(knee))
        _put(joints, "hip", _vec(hip))
        angles: dict[str, Any] = {}
        _put(angles, "hip_flexion", _num(hf))
        _put(angles, "knee_flexion", _num(kf))
        _put(angles, "ankle_dorsiflexion", _num(ad))
        msg: dict[str, Any] = {
            "t": _num(float(self.t)),
            "seq": int(self.seq),
            "stamp_ns": int(self.stamp_ns),
            "segments": {s: {"q": _vec(q)} for s, q in self.segments.items()},
        }
        if fp is not None:
            foot = {"position": _vec(fp)}
            _put(foot, "velocity", _vec(self.foot_velocity))
            msg["foot"] = foot
        msg["joints"] = joints
        msg["angles_deg"] = angles
        _put(msg, "phase", self.phase)
        msg["stance"] = bool(self.stance)
        msg["stride"] = int(self.stride)
        msg["missing"] = int(self.missing)
        msg["mag_used"] = self.mag_used
        msg["frame_provisional"] = bool(self.frame_provisional)
        msg["joints_calibrated"] = bool(self.joints_calibrated)
        return msg


class Stride(Frozen):
    """One completed stride of the instrumented foot, stance onset to the next stance onset.

    Positions are world-frame foot-sensor positions during the two stances (after the ZUPT
    correction). ``clearance_m`` is the maximum foot-sensor height during the stride above the
    straight line from ``start`` to ``end`` (so on stairs it is clearance over the step edge
    line, not the height change). Phase durations follow the stride's own order: foot_flat and
    heel_off of the start stance, swing, then the heel_strike that precedes the end stance.
    """

    index: int
    t_start: float
    t_end: float
    start: Vec3
    end: Vec3
    phases_s: tuple[float, float, float, float]  # heel_strike, foot_flat, heel_off, swing
    clearance_m: float
    valid: bool = True  # False: published and recorded, never counted (see ``reason``)
    reason: str = ""  # "" when valid, else one of STRIDE_REASONS

    @property
    def length_m(self) -> float:
        """Horizontal stride length (paper eq. 23)."""
        return math.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1])

    @property
    def length_3d_m(self) -> float:
        return math.sqrt(sum((e - s) ** 2 for e, s in zip(self.end, self.start, strict=True)))

    @property
    def height_change_m(self) -> float:
        return self.end[2] - self.start[2]

    @property
    def duration_s(self) -> float:
        return self.t_end - self.t_start

    @property
    def speed_mps(self) -> float:
        d = self.duration_s
        return self.length_m / d if d > 0 else 0.0

    def to_message(self) -> dict[str, Any]:
        """The ``limbd.Stride`` message (typed in ``limbd.sinks.model.Stride``; floats rounded to 6
        decimals here). Exact shape::

        {
          "index": int,               # 0, 1, 2, ... in completion order
          "t_start": float, "t_end": float,          # s, stance onsets
          "length_m": float,          # horizontal (eq. 23)
          "length_3d_m": float,
          "height_change_m": float,   # end z - start z (stairs: + up)
          "duration_s": float,
          "speed_mps": float,         # length_m / duration_s
          "phases_s": {"heel_strike": float, "foot_flat": float, "heel_off": float,
                       "swing": float},
          "start": [x, y, z], "end": [x, y, z],      # foot sensor, world frame, m
          "clearance_m": float,
          "valid": bool,              # false: not to be counted in distance or stride count
          "reason": str               # "" | "gap" | "saturated" | "stance_missed" |
                                      # "implausible_length" | "not_aligned"
        }

        A reader of a recording made before ``valid`` existed treats such a stride as valid.
        """
        hs, ff, ho, sw = self.phases_s
        msg: dict[str, Any] = {"index": int(self.index)}
        for key, value in (
            ("t_start", self.t_start),
            ("t_end", self.t_end),
            ("length_m", self.length_m),
            ("length_3d_m", self.length_3d_m),
            ("height_change_m", self.height_change_m),
            ("duration_s", self.duration_s),
            ("speed_mps", self.speed_mps),
        ):
            _put(msg, key, _num(float(value)))
        msg["phases_s"] = {
            "heel_strike": _num(float(hs)),
            "foot_flat": _num(float(ff)),
            "heel_off": _num(float(ho)),
            "swing": _num(float(sw)),
        }
        _put(msg, "start", _vec(self.start))
        _put(msg, "end", _vec(self.end))
        _put(msg, "clearance_m", _num(float(self.clearance_m)))
        msg["valid"] = bool(self.valid)
        msg["reason"] = self.reason
        return msg


class Update(NamedTuple):
    """What one ``LimbEstimator.update`` returns: the pose (None while aligning), a stride or None."""

    pose: LimbPose | None
    stride: Stride | None
