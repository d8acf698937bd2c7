"""Foxglove messages derived from a ``limbd.LimbPose``: ``/tf``, ``/leg/scene``, ``/log``.

Why: a recording opened in Foxglove should show a moving stick leg in the 3D panel with no
extension. The 3D panel draws every frame of ``foxglove.FrameTransforms`` with a line to its
parent, so a chain ``world → thigh (at the hip) → shank (at the knee) → foot (at the ankle)``
already is a stick leg (and ``world → walker`` gives the camera a frame to follow);
frame-locked cylinders (``foxglove.SceneUpdate``, 1 Hz) give it volume (ecosystem.md §3.3).
Field names and types follow Foxglove's documented schemas, whose text we ship in
``protocol/schemas/foxglove/``. Pure Python on purpose: 3–4 quaternions per sample are cheaper
without numpy's per-call overhead.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from limbd.estimator.quat import Quat, qconj, qrot
from limbd.sinks.messages import encode, encode_rounded
from limbd.sinks.model import FrameTransform, FrameTransforms, Quaternion, Time, Vector3, r6

WORLD = "world"
#: A frame at the root joint (the hip; the ankle on a foot-only setup) that never turns: the
#: default layout's camera follows it, so the leg stays in view and upright as the walker leaves
#: the start, where a world-fixed camera loses it after ~10 s and a thigh-fixed one swings. At
#: the joint's height, not on the ground: a walk up a ramp or stairs climbs metres.
WALKER = "walker"
#: segment -> (joint at its proximal end, joint at its distal end)
CHAIN: tuple[tuple[str, str, str], ...] = (
    ("thigh", "hip", "knee"),
    ("shank", "knee", "ankle"),
    ("foot", "ankle", ""),
)
COLORS = {
    "thigh": {"r": 0.20, "g": 0.60, "b": 1.00, "a": 0.85},
    "shank": {"r": 0.10, "g": 0.80, "b": 0.45, "a": 0.85},
    "foot": {"r": 1.00, "g": 0.55, "b": 0.15, "a": 0.85},
}
DIAMETER = {"thigh": 0.12, "shank": 0.09, "foot": 0.07}
LEVELS = {"unknown": 0, "debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}

Vec = Sequence[float]


def stamp(ns: int) -> dict[str, int]:
    """Foxglove ``time`` from integer nanoseconds (never from a float: 1e9 * t loses ns)."""
    ns = max(0, int(ns))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _norm(q: Vec) -> Quat:
    """``q`` (w, x, y, z) scaled to unit length; identity when it has none."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / n, x / n, y / n, z / n) if n > 1e-12 else (1.0, 0.0, 0.0, 0.0)


def _fq(q: Vec) -> dict[str, float]:
    return {"x": q[1], "y": q[2], "z": q[3], "w": q[0]}


def _fv(v: Vec) -> dict[str, float]:
    return {"x": v[0], "y": v[1], "z": v[2]}


def _origins(pose: Mapping[str, Any]) -> dict[str, Vec]:
    joints = pose.get("joints") or {}
    out = {name: joints[name] for name in ("hip", "knee", "ankle") if joints.get(name) is not None}
    foot = (pose.get("foot") or {}).get("position")
    if foot is not None:
        out["foot_sensor"] = foot
    return out


def chain(pose: Mapping[str, Any]) -> list[tuple[str, str, Vec, Vec, Vec]]:
    """``(parent, child, translation, rotation [w,x,y,z], child_origin_world)`` for the worn segments.

    A segment needs its orientation and the position of its proximal joint (the foot falls back
    to the foot sensor's position when the ankle is unknown, e.g. a foot-only setup).

    The quaternion algebra is ``qrot(qconj(p), d)`` and ``qmul(qconj(p), q)`` written out inline
    (the same operations in the same order, so the same bits): it runs for every recorded pose,
    and the helper calls and their tuples were two thirds of its cost (16 µs of 23 µs a pose).
    """
    segs = pose.get("segments") or {}
    joints = pose.get("joints") or {}
    foot = pose.get("foot") or {}
    foot_sensor = foot.get("position")
    out: list[tuple[str, str, Vec, Vec, Vec]] = []
    parent = WORLD
    px = py = pz = 0.0
    pw, pqx, pqy, pqz = 1.0, 0.0, 0.0, 0.0
    for seg, proximal, _distal in CHAIN:
        s = segs.get(seg)
        q = s.get("q") if s else None
        pos = joints.get(proximal) or (foot_sensor if seg == "foot" else None)
        if q is None or pos is None:
            continue
        qv: Vec = q  # typed (and pv): compiled, the algebra below then runs on doubles, not boxed floats
        pv: Vec = pos
        qw, qx, qy, qz = qv
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)  # _norm
        if n > 1e-12:
            qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
        else:
            qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0
        # inv = qconj(parent); translation = qrot(inv, pos - parent_pos)
        w, x, y, z = pw, -pqx, -pqy, -pqz
        ox, oy, oz = pv[0], pv[1], pv[2]
        vx, vy, vz = ox - px, oy - py, oz - pz
        tx = 2.0 * (y * vz - z * vy)
        ty = 2.0 * (z * vx - x * vz)
        tz = 2.0 * (x * vy - y * vx)
        translation = (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)
        rotation = (  # qmul(inv, q)
            w * qw - x * qx - y * qy - z * qz,
            w * qx + x * qw + y * qz - z * qy,
            w * qy - x * qz + y * qw + z * qx,
            w * qz + x * qy - y * qx + z * qw,
        )
        out.append((parent, seg, translation, rotation, pos))
        parent, px, py, pz = seg, ox, oy, oz
        pw, pqx, pqy, pqz = qw, qx, qy, qz
    return out


def tf_links(pose: Mapping[str, Any]) -> list[tuple[str, str, Vec, Vec, Vec]]:
    """``chain(pose)`` and, after it, ``world → walker``: the root segment's origin, unrotated."""
    links = chain(pose)
    if links:
        origin = links[0][4]
        links.append((WORLD, WALKER, origin, (1.0, 0.0, 0.0, 0.0), origin))
    return links


def frame_transforms(pose: Mapping[str, Any], stamp_ns: int) -> dict[str, Any] | None:
    """``foxglove.FrameTransforms`` for one pose; ``None`` when nothing can be placed."""
    links = tf_links(pose)
    return _transforms(links, stamp_ns) if links else None


def _transforms(links: list[tuple[str, str, Vec, Vec, Vec]], stamp_ns: int) -> dict[str, Any]:
    ts = stamp(stamp_ns)
    return {
        "transforms": [
            {
                "timestamp": ts,
                "parent_frame_id": parent,
                "child_frame_id": child,
                "translation": _fv(t),
                "rotation": _fq(r),
            }
            for parent, child, t, r, _ in links
        ]
    }


def _z_to(u: Vec) -> tuple[float, float, float, float]:
    """Shortest rotation taking +z onto the unit vector u ([w,x,y,z])."""
    if u[2] < -0.999999:
        return (0.0, 1.0, 0.0, 0.0)
    return _norm((1.0 + u[2], -u[1], u[0], 0.0))


def _cylinder(seg: str, v: Vec) -> dict[str, Any] | None:
    length = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if length < 1e-3:
        return None
    u = (v[0] / length, v[1] / length, v[2] / length)
    d = DIAMETER.get(seg, 0.08)
    return {
        "pose": {"position": _fv((v[0] / 2, v[1] / 2, v[2] / 2)), "orientation": _fq(_z_to(u))},
        "size": {"x": d, "y": d, "z": length},
        "bottom_scale": 1.0,
        "top_scale": 1.0 if seg != "shank" else 0.8,
        "color": COLORS.get(seg, {"r": 0.8, "g": 0.8, "b": 0.8, "a": 0.8}),
    }


def _entity(
    seg: str, ts: dict[str, int], cylinders: list[dict[str, Any]], spheres: list[dict[str, Any]]
) -> dict[str, Any]:
    return {
        "timestamp": ts,
        "frame_id": seg,
        "id": f"limbd/{seg}",
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": True,
        "metadata": [{"key": "segment", "value": seg}],
        "arrows": [],
        "cubes": [],
        "spheres": spheres,
        "cylinders": cylinders,
        "lines": [],
        "triangles": [],
        "texts": [],
        "models": [],
    }


def scene_update(pose: Mapping[str, Any], stamp_ns: int) -> dict[str, Any] | None:
    """``foxglove.SceneUpdate``: one frame-locked cylinder per segment, from joint to joint.

    Each cylinder is expressed in its segment's frame (the vector to the distal joint, rotated
    into the segment), so it moves with ``/tf`` between the 1 Hz updates.
    """
    links = chain(pose)
    if not links:
        return None
    origins = _origins(pose)
    ts = stamp(stamp_ns)
    entities = []
    for _parent, seg, _t, _r, pos in links:
        q = _norm((pose["segments"][seg])["q"])
        distal = dict((s, d) for s, _p, d in CHAIN)[seg]
        end = origins.get(distal) if distal else origins.get("foot_sensor")
        cylinders: list[dict[str, Any]] = []
        if end is not None and end is not pos:
            c = _cylinder(seg, qrot(qconj(q), (end[0] - pos[0], end[1] - pos[1], end[2] - pos[2])))
            if c is not None:
                cylinders.append(c)
        joint = {
            "pose": {"position": _fv((0.0, 0.0, 0.0)), "orientation": _fq((1.0, 0.0, 0.0, 0.0))},
            "size": _fv((0.05, 0.05, 0.05)),
            "color": {"r": 0.9, "g": 0.9, "b": 0.9, "a": 1.0},
        }
        entities.append(_entity(seg, ts, cylinders, [joint]))
    return {"deletions": [], "entities": entities}


def log_message(
    stamp_ns: int, level: int | str, message: str, name: str = "limbd", file: str = "", line: int = 0
) -> dict[str, Any]:
    """``foxglove.Log``; ``level`` as a number (0..5) or a name (``"warning"``)."""
    lvl = LEVELS.get(level.lower(), 0) if isinstance(level, str) else int(level)
    return {
        "timestamp": stamp(stamp_ns),
        "level": lvl,
        "message": str(message),
        "name": name,
        "file": file,
        "line": int(line),
    }


def frame_transforms_json(pose: Mapping[str, Any], stamp_ns: int) -> bytes | None:
    """``/tf`` as the recorder writes it: ``foxglove.FrameTransforms`` of ``pose``, encoded.

    Built as ``limbd.sinks.model`` Structs with the floats rounded to 6 decimals on the way, then
    the one encoder: no dict per transform, no rounding pass (the recorder writes it for every
    pose it records ``/tf`` for). ``None`` when nothing can be placed.
    """
    links = tf_links(pose)
    if not links:
        return None
    ns = max(0, int(stamp_ns))
    ts = Time(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
    try:
        transforms = [
            FrameTransform(
                timestamp=ts,
                parent_frame_id=parent,
                child_frame_id=child,
                translation=Vector3(x=r6(t[0]), y=r6(t[1]), z=r6(t[2])),
                rotation=Quaternion(x=r6(q[1]), y=r6(q[2]), z=r6(q[3]), w=r6(q[0])),
            )
            for parent, child, t, q, _ in links
        ]
    except (ValueError, OverflowError):  # a non-finite value (r6 raises): the generic path writes null
        return encode(_transforms(links, stamp_ns))
    return encode_rounded(FrameTransforms(transforms=transforms))
