"""Per-stride parameters, the session summary, walking bouts, gait-cycle curves and symmetry.

Conventions (stated in the report too):
- A stride runs from one foot-flat onset to the next (``limbd.Stride``); its phases are
  foot_flat and heel_off of the start stance, swing, then the heel strike before the end
  stance. Stance time = stride time − swing time; stance % = stance / stride time.
- Cadence = 2 × 60 / stride time (steps per minute, one stride = two steps).
- Turning angle = change of the foot sensor's heading from the start stance to the end stance.
- Joint ranges per stride are taken over the stride's samples whose joint calibration is done
  (``joints_calibrated``; provisional angles are left out).
- The normalised gait cycle runs initial contact to initial contact (0–100 %): from the heel
  strike of the previous stride to the heel strike of this one, so only strides that follow
  another stride without a pause (not the first of a bout) have one; toe-off = swing onset.
- Walking bouts are split where two strides are not back to back (a standstill or a gap).
- Summary figures are over valid strides only (``valid`` missing = valid); ``n_strides`` and
  ``distance_m`` count them exactly as ``limbd process --summary`` does.
- Symmetry index SI = 100 × (L − R) / ((L + R) / 2) (Robinson 1987; 0 = symmetric), ratio = L / R.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from limbd.report.session import Recording, mag_rejected

CSV_COLUMNS = (
    "stride", "t_start_s", "t_end_s", "valid", "reason", "stride_length_m", "stride_length_3d_m",
    "stride_time_s", "stance_time_s", "swing_time_s", "stance_pct", "speed_m_s", "cadence_steps_min",
    "clearance_m", "turning_deg", "knee_flexion_max_deg", "knee_flexion_min_deg", "knee_rom_deg",
    "hip_rom_deg", "ankle_rom_deg",
)
#: summary rows: (key, label, unit, decimals)
PARAMETERS = (
    ("stride_length_m", "Stride length", "m", 3),
    ("stride_time_s", "Stride time", "s", 3),
    ("speed_m_s", "Gait speed", "m/s", 3),
    ("cadence_steps_min", "Cadence", "steps/min", 1),
    ("stance_time_s", "Stance time", "s", 3),
    ("swing_time_s", "Swing time", "s", 3),
    ("stance_pct", "Stance", "% of stride", 1),
    ("clearance_m", "Foot clearance", "m", 3),
    ("turning_deg", "Turning angle", "°", 1),
    ("knee_rom_deg", "Knee range of motion", "°", 1),
    ("knee_flexion_max_deg", "Knee flexion, maximum", "°", 1),
    ("hip_rom_deg", "Hip range of motion", "°", 1),
    ("ankle_rom_deg", "Ankle range of motion", "°", 1),
)
SYMMETRY = (
    ("stride_time_s", "Stride time", "s"),
    ("stride_length_m", "Stride length", "m"),
    ("stance_pct", "Stance", "%"),
    ("knee_rom_deg", "Knee range of motion", "°"),
)
SIGNED = frozenset({"turning_deg"})  # no CV for a value whose mean can be ~0
CYCLE_POINTS = 101
JOINTS = (("knee", "Knee flexion"), ("hip", "Hip flexion"), ("ankle", "Ankle dorsiflexion"))
_BACK_TO_BACK_S = 0.02


def mag_rejected_mask(rec: Recording) -> np.ndarray:
    """Samples where the magnetometer of a worn segment was rejected (see ``session.mag_rejected``)."""
    return mag_rejected(rec.poses, max(1, round(2.0 * (rec.rate_hz or 100.0))))


def is_valid(s: dict[str, Any]) -> bool:
    return bool(s.get("valid", True))


def _num(x: Any) -> float:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) else math.nan


def stride_rows(rec: Recording) -> list[dict[str, Any]]:
    """One row per recorded stride (valid and invalid), the CSV columns; NaN where not known."""
    p = rec.poses
    t = p["t"]
    yaw = _foot_yaw(p)
    segs = set(rec.segments)
    cal = p["joints_calibrated"]
    angles = {k: np.where(cal, p[k], np.nan) for k in ("knee", "hip", "ankle")}
    have = {"knee": {"shank", "thigh"} <= segs, "hip": "thigh" in segs, "ankle": {"shank", "foot"} <= segs}
    rows = []
    for s in rec.strides:
        t0, t1 = _num(s.get("t_start")), _num(s.get("t_end"))
        dur = _num(s.get("duration_s"))
        if math.isnan(dur):
            dur = t1 - t0
        ph = s.get("phases_s") or {}
        swing = _num(ph.get("swing"))
        stance = dur - swing
        length = _num(s.get("length_m"))
        speed = _num(s.get("speed_mps"))
        if math.isnan(speed) and dur > 0:
            speed = length / dur
        i0, i1 = np.searchsorted(t, [t0, t1]) if len(t) else (0, 0)
        turn = math.nan
        if i1 > i0 and i1 <= len(t):
            turn = math.degrees(_wrap(yaw[min(i1, len(t) - 1)] - yaw[i0]))
        row: dict[str, Any] = {
            "stride": int(s.get("index", len(rows))),
            "t_start_s": t0,
            "t_end_s": t1,
            "valid": is_valid(s),
            "reason": str(s.get("reason") or ""),
            "stride_length_m": length,
            "stride_length_3d_m": _num(s.get("length_3d_m")),
            "stride_time_s": dur,
            "stance_time_s": stance,
            "swing_time_s": swing,
            "stance_pct": 100.0 * stance / dur if dur > 0 else math.nan,
            "speed_m_s": speed,
            "cadence_steps_min": 120.0 / dur if dur > 0 else math.nan,
            "clearance_m": _num(s.get("clearance_m")),
            "turning_deg": turn,
        }
        for joint in ("knee", "hip", "ankle"):
            seg = angles[joint][i0 : i1 + 1] if have[joint] else np.zeros(0)
            ok = seg[np.isfinite(seg)] if len(seg) else seg
            hi, lo = (float(ok.max()), float(ok.min())) if len(ok) else (math.nan, math.nan)
            if joint == "knee":
                row["knee_flexion_max_deg"], row["knee_flexion_min_deg"] = hi, lo
            row[f"{joint}_rom_deg"] = hi - lo
        rows.append(row)
    return rows


def _foot_yaw(p: dict[str, np.ndarray]) -> np.ndarray:
    """Heading of the foot sensor's x axis in the world frame (rad)."""
    w, x, y, z = p["qw"], p["qx"], p["qy"], p["qz"]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def bouts(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Runs of back-to-back strides: [{first, last, t_start_s, t_end_s, n_valid, distance_m}]."""
    out: list[dict[str, Any]] = []
    for r in rows:
        if out and abs(r["t_start_s"] - out[-1]["t_end_s"]) <= _BACK_TO_BACK_S:
            b = out[-1]
        else:
            b = {"first": r["stride"], "t_start_s": r["t_start_s"], "n_strides": 0, "n_valid": 0, "distance_m": 0.0}
            out.append(b)
        b["last"], b["t_end_s"] = r["stride"], r["t_end_s"]
        b["n_strides"] += 1
        if r["valid"]:
            b["n_valid"] += 1
            if math.isfinite(r["stride_length_m"]):
                b["distance_m"] += r["stride_length_m"]
    for b in out:
        b["duration_s"] = b["t_end_s"] - b["t_start_s"]
        b["distance_m"] = round(b["distance_m"], 4)
    return out


def stats(values: Sequence[float], cv: bool = True) -> dict[str, Any]:
    """mean, SD (n − 1), CV % (only for ratio-scale values: ``cv``) and n of the finite values."""
    v = np.asarray([x for x in values if isinstance(x, float) and math.isfinite(x)], dtype=float)
    if not len(v):
        return {"n": 0, "mean": None, "sd": None, "cv_pct": None}
    mean = float(v.mean())
    sd = float(v.std(ddof=1)) if len(v) > 1 else 0.0
    cv_pct = 100.0 * sd / abs(mean) if cv and len(v) > 1 and mean != 0 else None
    return {"n": len(v), "mean": mean, "sd": sd, "cv_pct": cv_pct}


def gait_cycles(rec: Recording, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Joint angles over the normalised gait cycle: {joint: {mean, sd, n}} on 0..100 %, toe-off %.

    Vectorised: every eligible stride's 101 sample times go through one ``np.interp``.
    """
    p = rec.poses
    t = p["t"]
    cycles: list[tuple[float, float, float]] = []  # (ic0, ic1, toe-off)
    prev = None
    for s, r in zip(rec.strides, rows, strict=True):
        ph = s.get("phases_s") or {}
        if (
            prev is not None
            and r["valid"]
            and prev[1]["valid"]
            and abs(r["t_start_s"] - prev[1]["t_end_s"]) <= _BACK_TO_BACK_S
        ):
            hs_prev = _num((prev[0].get("phases_s") or {}).get("heel_strike"))
            ic0 = r["t_start_s"] - hs_prev
            ic1 = r["t_end_s"] - _num(ph.get("heel_strike"))
            to = r["t_start_s"] + _num(ph.get("foot_flat")) + _num(ph.get("heel_off"))
            if ic1 > ic0 and all(math.isfinite(v) for v in (ic0, ic1, to)):
                cycles.append((ic0, ic1, to))
        prev = (s, r)
    out: dict[str, Any] = {"n_cycles": len(cycles), "toe_off_pct": None, "joints": {}}
    if not cycles or not len(t):
        return out
    c = np.asarray(cycles)
    out["toe_off_pct"] = stats(list(100.0 * (c[:, 2] - c[:, 0]) / (c[:, 1] - c[:, 0])))
    frac = np.linspace(0.0, 1.0, CYCLE_POINTS)
    grid = c[:, :1] + (c[:, 1:2] - c[:, :1]) * frac  # (n_cycles, 101)
    idx = np.clip(np.searchsorted(t, grid), 1, len(t) - 1)
    # a cycle with a sample gap of more than 0.1 s inside is not interpolated across
    dt = t[idx] - t[idx - 1]
    segs = set(rec.segments)
    have = {"knee": {"shank", "thigh"} <= segs, "hip": "thigh" in segs, "ankle": {"shank", "foot"} <= segs}
    cal = p["joints_calibrated"]
    for joint, _label in JOINTS:
        if not have[joint]:
            continue
        a = np.where(cal, p[joint], np.nan)
        v = np.interp(grid, t, a)
        v[dt > 0.1] = np.nan
        good = np.isfinite(v).all(axis=1)
        if not good.any():
            continue
        v = v[good]
        out["joints"][joint] = {
            "n": int(good.sum()),
            "mean": v.mean(axis=0),
            "sd": v.std(axis=0, ddof=1) if good.sum() > 1 else np.zeros(CYCLE_POINTS),
        }
    return out


def summary(rec: Recording, rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The figures of the report (also the ``--json`` output): JSON-ready, no NaN."""
    valid = [r for r in rows if r["valid"]]
    distance = sum(r["stride_length_m"] for r in valid if math.isfinite(r["stride_length_m"]))
    distance_3d = sum(r["stride_length_3d_m"] for r in valid if math.isfinite(r["stride_length_3d_m"]))
    reasons: dict[str, int] = {}
    for r in rows:
        if not r["valid"]:
            reasons[r["reason"] or "unknown"] = reasons.get(r["reason"] or "unknown", 0) + 1
    params = {key: stats([r[key] for r in valid], cv=key not in SIGNED) for key, *_ in PARAMETERS}
    cyc = gait_cycles(rec, rows)
    body = rec.config.body
    est = rec.config.estimator
    p = rec.poses
    mag_rej = mag_rejected_mask(rec)
    return {
        "file": rec.path,
        "source": rec.kind,
        "side": rec.side,
        "segments": rec.segments,
        "shank_length_m": body.shank_length_m if "shank" in rec.segments else None,
        "thigh_length_m": body.thigh_length_m if "thigh" in rec.segments else None,
        "devices": rec.devices,
        "master": rec.master,
        "start_utc": _utc(rec.start_ns),
        "duration_s": round(rec.duration_s, 3),
        "rate_hz": rec.rate_hz,
        "lost_samples": rec.lost_samples,
        "n_sample_gaps": int((p["missing"] > 0).sum()),
        "link_drops": rec.link_drops,
        "aligned": rec.t_aligned_s is not None,
        "t_aligned_s": rec.t_aligned_s,
        "t_joints_calibrated_s": rec.t_joints_calibrated_s,
        "use_magnetometer": bool(est.use_magnetometer),
        "mag_rejected_pct": round(100.0 * float((mag_rej > 0).mean()), 2) if len(mag_rej) else None,
        "complete": rec.complete,
        "notes": rec.notes,
        "n_strides": len(valid),
        "n_strides_invalid": len(rows) - len(valid),
        "invalid_reasons": reasons,
        "distance_m": round(distance, 4),
        "distance_3d_m": round(distance_3d, 4),
        "parameters": params,
        "bouts": bouts(rows),
        "gait_cycle": {
            "n_cycles": cyc["n_cycles"],
            "toe_off_pct": cyc["toe_off_pct"],
            "joints": {
                j: {"n": d["n"], "mean": _round(d["mean"]), "sd": _round(d["sd"])} for j, d in cyc["joints"].items()
            },
        },
    }


def _round(a: np.ndarray) -> list[float]:
    return [round(float(x), 3) for x in a]


def _utc(ns: int | None) -> str | None:
    if ns is None:
        return None
    import time

    return time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(ns / 1e9))


def symmetry(left: dict[str, Any], right: dict[str, Any]) -> list[dict[str, Any]]:
    """Left/right means with SI % and ratio L/R for the ``SYMMETRY`` parameters."""
    out = []
    for key, label, unit in SYMMETRY:
        lm = left["parameters"][key]["mean"]
        rm = right["parameters"][key]["mean"]
        si = ratio = None
        if lm is not None and rm is not None and (lm + rm) != 0:
            si = 100.0 * (lm - rm) / ((lm + rm) / 2.0)
            ratio = lm / rm if rm != 0 else None
        out.append({"parameter": key, "label": label, "unit": unit, "left": lm, "right": rm, "si_pct": si,
                    "ratio": ratio})
    return out
