"""A session as the report needs it: the strides, per-sample arrays, devices and data-quality events.

Why compact arrays: a report covers hours (360 000 poses an hour at 100 Hz); a list of pose
dicts would take gigabytes, so each pose is reduced on arrival to the dozen numbers the report
uses (time, foot position and yaw, three joint angles, phase, stance, missing samples,
magnetometer use, joint calibration). The same ``Collector`` is fed either from a recording's
``/limb/*`` messages (fast scan, no re-processing) or, for an ``.mtb`` (or an ``.mcap`` with
``--config``), from ``limbd.pipeline.Pipeline`` exactly as ``limbd process`` runs it.

Both feed the Collector the same thing, the JSON bytes of each message (the pipeline's as it
would publish them), decoded by the Structs of ``limbd.sinks.model`` (one definition of every
field; a message that does not fit the model is skipped). Fields another limbd may omit or not
have yet are ``None`` there: a missing ``valid`` is a valid stride, a missing
``joints_calibrated`` a calibrated pose, a missing value is null.
"""

from __future__ import annotations

import contextlib
import json
import math
from array import array
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from limbd.config import Config
from limbd.errors import UsageError
from limbd.pipeline import Pipeline
from limbd.sinks import model
from limbd.sinks.recording_input import is_mcap as _is_mcap
from limbd.sinks.recording_input import processing_config
from limbd.sinks.sink import Sink

PHASE_CODES = {"heel_strike": 0, "foot_flat": 1, "heel_off": 2, "swing": 3}
ANGLES = ("hip_flexion", "knee_flexion", "ankle_dorsiflexion")
GAP_LOG = b"limbd.gap"
_SEG_BIT = {"thigh": 1, "shank": 2, "foot": 4}
WALL_CLOCK_NS = 10**17  # stamps above this are host (Unix) time; below: offline round(t * 1e9)


class Recording(msgspec.Struct):
    """One leg's session. ``poses`` holds equal-length numpy arrays (see ``Collector.arrays``)."""

    path: str
    kind: str  # "mcap" (recorded results), "mcap+process" or "mtb" (estimator re-run here)
    config: Config
    strides: list[dict[str, Any]]
    poses: dict[str, np.ndarray]
    devices: list[dict[str, Any]] = msgspec.field(default_factory=list)
    master: dict[str, Any] = msgspec.field(default_factory=dict)
    rate_hz: float | None = None
    start_ns: int | None = None  # wall clock of t = 0, if the recording has host time
    duration_s: float = 0.0
    samples: int | None = None
    lost_samples: int = 0
    link_drops: list[dict[str, Any]] = msgspec.field(default_factory=list)  # {"t_s", "outage_s", "reason"}
    complete: bool = True
    notes: list[str] = msgspec.field(default_factory=list)

    @property
    def side(self) -> str:
        return self.config.body.side

    @property
    def segments(self) -> list[str]:
        """The worn segments, from the poses (what was really on the bus) or else the config."""
        seen = [s for s in ("thigh", "shank", "foot") if self.poses.get(f"has_{s}", np.zeros(0)).any()]
        return seen or list(self.config.segments.worn())

    @property
    def t_aligned_s(self) -> float | None:
        t = self.poses["t"]
        return float(t[0]) if len(t) else None

    @property
    def t_joints_calibrated_s(self) -> float | None:
        jc = self.poses["joints_calibrated"]
        idx = np.flatnonzero(jc)
        if not {"shank", "thigh"} & set(self.segments) or not len(idx):
            return None
        return float(self.poses["t"][idx[0]])


def mag_rejected(poses: dict[str, np.ndarray], window: int) -> np.ndarray:
    """Per sample: the magnetometer went unused for ``window`` samples up to it (the foot's, or
    every worn segment's when there is no foot sensor).

    The estimator tries the magnetometer only every ``mag_every`` samples and only while the
    segment is not accelerating, so single samples without it mean nothing. The foot stands
    still in every stance, so a foot magnetometer unused over a whole window (2 s) means the
    disturbance test (norm, dip, heading) rejected it; thigh and shank, which never stand still
    while walking, are judged only when no foot is worn.
    """
    used = poses["mag_used"]
    out = np.zeros(len(used), dtype=bool)
    segs = ("foot",) if poses["has_foot"].any() else ("thigh", "shank")
    for seg in segs:
        bit = _SEG_BIT[seg]
        worn = poses[f"has_{seg}"]
        if not worn.any():
            continue
        u = ((used & bit) > 0).astype(np.int64)
        c = np.cumsum(np.r_[0, u])
        lo = np.maximum(np.arange(len(u)) + 1 - window, 0)
        recent = c[1:] - c[lo]
        out |= worn & (recent == 0) & (np.arange(len(u)) + 1 >= window)
    return out


_FLOATS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz", "hip", "knee", "ankle")
_INTS = ("phase", "missing", "mag_used", "stance", "joints_calibrated", "has_thigh", "has_shank", "has_foot")
_BOOLS = frozenset(("stance", "joints_calibrated", "has_thigh", "has_shank", "has_foot"))
_NAN3 = (math.nan, math.nan, math.nan)
_NAN4 = (math.nan, math.nan, math.nan, math.nan)
_NONE3 = (None, None, None)
_POSE = msgspec.json.Decoder(model.LimbPose).decode
_STRIDE = msgspec.json.Decoder(model.Stride).decode
_STATUS = msgspec.json.Decoder(model.Status).decode


class Collector:
    """Reduces pose/stride messages to what the report uses; ``arrays()`` hands them over.

    Each pose becomes one row of ``_FLOATS`` and one of ``_INTS``, appended with one ``extend``
    each to a typed array (8 or 4 bytes a value, not a Python object): an hour of poses costs
    ~50 MB and two calls per pose.
    """

    def __init__(self) -> None:
        self._f: array[float] = array("d")
        self._i: array[int] = array("i")
        self.strides: list[dict[str, Any]] = []
        self.first_stamp: tuple[float, int] | None = None

    def pose(self, payload: bytes) -> None:
        """One ``limbd.LimbPose`` as its JSON bytes (skipped if it does not fit the model)."""
        try:
            p = _POSE(payload)
        except ValueError:  # not JSON, or not the model (msgspec.DecodeError, ValidationError)
            return
        t = p.t
        if self.first_stamp is None:
            self.first_stamp = (t, p.stamp_ns)
        foot = p.foot
        pos = (foot.position if foot is not None else None) or _NAN3
        segs = p.segments
        fq = segs.foot
        q = fq.q if fq is not None else _NAN4
        ang = p.angles_deg
        hip, knee, ankle = (ang.hip_flexion, ang.knee_flexion, ang.ankle_dorsiflexion) if ang is not None else _NONE3
        self._f.extend((
            t, pos[0], pos[1], pos[2], q[0], q[1], q[2], q[3],
            math.nan if hip is None else hip, math.nan if knee is None else knee, math.nan if ankle is None else ankle,
        ))
        mag = p.mag_used
        self._i.extend((
            PHASE_CODES.get(p.phase, -1),  # type: ignore[arg-type]
            p.missing or 0,
            0 if mag is None else sum(bit for seg, bit in _SEG_BIT.items() if getattr(mag, seg)),
            bool(p.stance),
            p.joints_calibrated is not False,
            segs.thigh is not None, segs.shank is not None, fq is not None,
        ))

    def stride(self, payload: bytes) -> None:
        """One ``limbd.Stride`` as its JSON bytes, kept as the plain object the gait tables read."""
        try:
            self.strides.append(msgspec.to_builtins(_STRIDE(payload)))
        except ValueError:  # not JSON, or not the model (msgspec.DecodeError, ValidationError)
            return

    def arrays(self) -> dict[str, np.ndarray]:
        f = np.frombuffer(self._f, dtype=np.float64).reshape(-1, len(_FLOATS)) if len(self._f) else (
            np.zeros((0, len(_FLOATS))))
        i = np.frombuffer(self._i, dtype=np.intc).reshape(-1, len(_INTS)) if len(self._i) else (
            np.zeros((0, len(_INTS)), dtype=np.intc))
        out = {k: f[:, n].copy() for n, k in enumerate(_FLOATS)}
        out.update({k: i[:, n].astype(bool if k in _BOOLS else np.int32) for n, k in enumerate(_INTS)})
        return out


class _PipelineSink(Sink):
    """The pipeline's output into a ``Collector``, as the JSON it would publish (no raw frames)."""

    wants_raw = False

    def __init__(self, collector: Collector) -> None:
        self.c = collector
        self.configuration: dict[str, Any] | None = None
        self.gaps: list[dict[str, Any]] = []

    def pose(self, msg: dict[str, Any], payload: bytes) -> None:
        self.c.pose(payload)

    def stride(self, msg: dict[str, Any], payload: bytes) -> None:
        self.c.stride(payload)

    def imu_wanted(self, segment: str) -> bool:
        return False

    def event(self, kind: str, detail: dict[str, Any]) -> None:
        if kind == "configuration" and self.configuration is None:
            self.configuration = detail


def _session_key(src: Path) -> tuple[str, str, int]:
    """(session, side, file index) of a limbd recording, from its metadata (chunks skipped)."""
    from limbd.sinks.mcap_reader import ScanState
    from limbd.sinks.mcap_scan import scan_topics

    st = ScanState()
    for _ in scan_topics(src, (), st):
        pass
    info = st.metadata.get("limbd") or {}
    side = ""
    with contextlib.suppress(ValueError, AttributeError):
        side = str(json.loads((st.metadata.get("config") or {}).get("json", "{}")).get("body", {}).get("side", ""))
    try:
        index = int(info.get("file_index", 0))
    except ValueError:
        index = 0
    return str(info.get("session") or src.name), side, index


def group_legs(files: list[str]) -> list[list[Path]]:
    """The input files as legs: the rotated files of one recorded session (same session id and
    side in their metadata) form one leg, in file order; an ``.mtb`` is a leg of its own."""
    groups: dict[tuple[str, str], list[tuple[int, Path]]] = {}
    for f in files:
        src = Path(f)
        key: tuple[str, str]
        if _is_mcap(src):
            session, side, index = _session_key(src)
            key = (session, side)
        else:
            key, index = (f"mtb:{src}", ""), 0
        groups.setdefault(key, []).append((index, src))
    return [[p for _, p in sorted(members, key=lambda m: m[0])] for members in groups.values()]


def load(paths: str | Path | list[Path], config_path: str | None = None) -> Recording:
    """One leg's session: a limbd ``.mcap`` (or ``.part``; several = the rotated files of one
    session, in order) or an ``.mtb`` / raw XBus log."""
    srcs = [Path(p) for p in paths] if isinstance(paths, list) else [Path(paths)]
    kinds = {_is_mcap(s) for s in srcs}
    is_mcap = kinds == {True}
    if len(srcs) > 1 and not is_mcap:
        raise UsageError(f"{srcs[0]}: only recordings (.mcap) of one session can be joined, not .mtb logs")
    config = processing_config(config_path, srcs[0] if is_mcap else None)
    if is_mcap and config_path is None:
        rec = _from_recorded(srcs, config)
        if rec is not None:
            return rec
    if len(srcs) > 1:
        raise UsageError(f"{srcs[0]}: re-processing (--config) joins no files; give one file per leg")
    return _from_pipeline(srcs[0], config, is_mcap)


def _from_pipeline(src: Path, config: Config, is_mcap: bool) -> Recording:
    """Run the estimator over the raw frames (``.mtb`` bytes or an MCAP's ``/xbus/raw``)."""
    col = Collector()
    sink = _PipelineSink(col)
    pipeline = Pipeline(config, sink, publish_imu=False)
    pipeline.feed_recording(src, is_mcap)
    st = pipeline.stats
    conf = sink.configuration or {}
    poses = col.arrays()
    rate = float(conf.get("rate_hz") or 0) or None
    rec = Recording(
        path=str(src),
        kind="mcap+process" if is_mcap else "mtb",
        config=config,
        strides=col.strides,
        poses=poses,
        devices=list(conf.get("devices") or []),
        master={"master_id": conf.get("master_id")} if conf else {},
        rate_hz=rate,
        duration_s=(st.samples + st.lost_samples) / rate if rate else 0.0,
        samples=st.samples,
        lost_samples=st.lost_samples,
    )
    if st.samples and not len(poses["t"]):
        rec.notes.append(
            "the estimator never aligned: no standstill it accepts at the start, nor a walk it could level on"
        )
    if not st.samples:
        raise UsageError(f"{src}: no samples (not an Xbus log, or no Configuration before the data)")
    return rec


class _Scanned(msgspec.Struct):
    """What the files of one session hold besides the poses and strides."""

    states: list[Any] = msgspec.field(default_factory=list)  # one ScanState per file
    last_status: model.Status | None = None
    gaps: list[dict[str, Any]] = msgspec.field(default_factory=list)


def _scan_results(srcs: list[Path], col: Collector) -> _Scanned:
    """The ``/limb/*`` results and gap logs of every file, in order, poses and strides into ``col``."""
    from limbd.sinks.mcap_reader import ScanState, gap_entry
    from limbd.sinks.mcap_scan import scan_topics

    out = _Scanned()
    pose, stride = col.pose, col.stride
    for src in srcs:
        st = ScanState()
        out.states.append(st)
        for topic, log_ns, data in scan_topics(src, ("/limb/pose", "/limb/stride", "/limb/status", "/log"), st):
            if topic == "/limb/pose":
                pose(data)
            elif topic == "/limb/stride":
                stride(data)
            elif topic == "/limb/status":
                with contextlib.suppress(ValueError):
                    out.last_status = _STATUS(data)
            elif GAP_LOG in data:
                entry = json.loads(data)
                if entry.get("name") == "limbd.gap":
                    out.gaps.append(gap_entry(entry, log_ns))
    return out


def _from_recorded(srcs: list[Path], config: Config) -> Recording | None:
    """The recorded ``/limb/*`` results of one or more files of a session; ``None`` if they have
    none (raw frames only)."""
    from limbd.sinks.mcap_reader import metadata_value, recorded_devices

    col = Collector()
    scanned = _scan_results(srcs, col)
    poses = col.arrays()
    if not len(poses["t"]) and not col.strides:
        return None
    merged: dict[str, dict[str, str]] = {}
    for state in scanned.states:  # the first file's record of a name wins
        for name, rec_meta in state.metadata.items():
            merged.setdefault(name, rec_meta)
    meta = {name: {k: metadata_value(v) for k, v in r.items()} for name, r in merged.items()}
    bus = meta.get("bus") or {}
    dev_meta = meta.get("device") or {}
    firmware = {d.get("device_id"): d.get("firmware") for d in bus.get("devices") or [] if isinstance(d, dict)}
    devices = [{**d, "firmware": d.get("firmware") or firmware.get(d.get("device_id"))} for d in recorded_devices(meta)]
    t0, stamp0 = col.first_stamp or (0.0, 0)
    start_ns = stamp0 - round(t0 * 1e9) if stamp0 > WALL_CLOCK_NS else None
    t = poses["t"]
    lost = int(poses["missing"].sum())
    status = scanned.last_status
    if status is not None and status.lost_samples is not None:
        lost = max(lost, status.lost_samples)
    rec = Recording(
        path=str(srcs[0]) + (f" + {len(srcs) - 1} more file(s) of the session" if len(srcs) > 1 else ""),
        kind="mcap",
        config=config,
        strides=col.strides,
        poses=poses,
        devices=devices,
        master={"master_id": bus.get("master_id") or dev_meta.get("master_id"), "firmware": bus.get("firmware")},
        rate_hz=_float(bus.get("rate_hz")) or _float(dev_meta.get("rate_hz")),
        start_ns=start_ns,
        duration_s=float(t[-1]) if len(t) else 0.0,
        samples=None,
        lost_samples=lost,
        link_drops=[_link_drop(g, start_ns) for g in scanned.gaps],
        complete=all(s.complete for s in scanned.states),
    )
    for src, s in zip(srcs, scanned.states, strict=True):
        if not s.complete:
            rec.notes.append(f"{src.name}: unfinished recording (no footer): read up to its last complete chunk")
    if len(srcs) > 1:
        rec.notes.append(f"{len(srcs)} files of one session: {', '.join(s.name for s in srcs)}")
    return rec


def _link_drop(gap: dict[str, Any], start_ns: int | None) -> dict[str, Any]:
    """A ``limbd.gap`` entry as the report lists it: session time, outage, reason."""
    t_s = (gap["t_ns"] - start_ns) / 1e9 if start_ns is not None else None
    return {"t_s": t_s, "outage_s": (gap.get("detail") or {}).get("outage_s"), "reason": gap["reason"]}


def _float(v: Any) -> float | None:
    try:
        return float(v) if v is not None else None
    except (TypeError, ValueError):
        return None
