"""The report's figures: matplotlib (Agg, off screen) to inline SVG text.

Why matplotlib: the one well-kept plotting library that renders static SVG with no display and
no browser; its SVG is deterministic once ``svg.hashsalt`` is fixed and the date left out of the
metadata, so the same session gives the same bytes. Text stays text (``svg.fonttype = none``):
small files, selectable, sharp in print. Each figure gets its own salt so the ids of two inline
SVGs never collide in one page. Long sessions stay fast: the trajectory is decimated to
``MAX_POINTS`` and per-stride bars turn into lines past ``MAX_BARS`` strides.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from limbd.report.gait import JOINTS, mag_rejected_mask
from limbd.report.session import Recording

MAX_POINTS = 20_000
MAX_BARS = 150
MAX_LABELS = 30
VALID_C, INVALID_C, ACCENT = "#1f5fa8", "#c62828", "#6a6a6a"
WIDTH_IN = 7.2  # fits A4 portrait with 15 mm margins


def _ms(n: int) -> float:
    """Marker size: smaller as points crowd (thousands of strides in a long session)."""
    return 2.8 if n <= 300 else 1.8 if n <= 1500 else 1.2


def _int_locator() -> Any:
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(integer=True)


def _mpl() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _svg(fig: Any, name: str) -> str:
    import matplotlib

    with matplotlib.rc_context({"svg.hashsalt": f"limbd-{name}", "svg.fonttype": "none"}):
        buf = io.StringIO()
        fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": "limbd report"}, bbox_inches="tight")
    _mpl().close(fig)
    text = buf.getvalue()
    text = text[text.index("<svg") :]  # drop the XML prolog and DOCTYPE: inline in HTML
    a, b = text.find("<metadata>"), text.find("</metadata>")
    return text[:a] + text[b + len("</metadata>") :] if 0 <= a < b else text  # RDF boilerplate


def _style() -> dict[str, Any]:
    return {
        "font.size": 8.5,
        "axes.titlesize": 9.5,
        "axes.labelsize": 8.5,
        "axes.spines.top": False,
        "axes.spines.right": False,
        "axes.grid": True,
        "grid.color": "#dddddd",
        "grid.linewidth": 0.6,
        "legend.fontsize": 7.5,
        "legend.frameon": False,
        "font.family": "DejaVu Sans",
    }


def _time_unit(duration_s: float) -> tuple[float, str]:
    return (60.0, "min") if duration_s > 600 else (1.0, "s")


def trajectory(rec: Recording, rows: Sequence[dict[str, Any]]) -> str | None:
    """Top view of the foot path, stride ends numbered, invalid strides marked."""
    p = rec.poses
    ok = np.isfinite(p["x"])
    if not ok.any():
        return None
    plt = _mpl()
    import matplotlib

    with matplotlib.rc_context(_style()):
        x, y = p["x"][ok], p["y"][ok]
        step = max(1, len(x) // MAX_POINTS)
        span_x, span_y = float(np.ptp(x)) or 1.0, float(np.ptp(y)) or 1.0
        fig, ax = plt.subplots(figsize=(WIDTH_IN, min(5.8, max(3.0, WIDTH_IN * span_y / span_x + 1.2))))
        ax.plot(x[::step], y[::step], color="#9bb7d9", lw=0.8, label="foot sensor path")
        ends = [(s.get("end") or [math.nan] * 3, r) for s, r in zip(rec.strides, rows, strict=True)]
        ev = np.array([e[:2] for e, r in ends if r["valid"]], dtype=float).reshape(-1, 2)
        ei = np.array([e[:2] for e, r in ends if not r["valid"]], dtype=float).reshape(-1, 2)
        if len(ev):
            ax.plot(ev[:, 0], ev[:, 1], "o", ms=_ms(len(ev)), color=VALID_C, label="stride end (valid)")
        if len(ei):
            ax.plot(ei[:, 0], ei[:, 1], "x", ms=5, mew=1.3, color=INVALID_C, label="invalid stride")
        every = max(1, math.ceil(len(ends) / MAX_LABELS))
        for k, (e, r) in enumerate(ends):
            if (k % every == 0 or not r["valid"]) and math.isfinite(e[0]):
                ax.annotate(str(r["stride"]), (e[0], e[1]), textcoords="offset points", xytext=(3, 3), fontsize=6.5,
                            color=INVALID_C if not r["valid"] else "#333333")
        ax.plot([x[0]], [y[0]], "s", ms=5, color="#2e7d32", label="start")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x, forward at start (m)")
        ax.set_ylabel("y, left (m)")
        ax.set_title("Foot trajectory, top view" + (f" (stride numbers every {every})" if every > 1 else ""),
                     loc="left")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
        return _svg(fig, "trajectory")


def stride_length_speed(rec: Recording, rows: Sequence[dict[str, Any]]) -> str | None:
    if not rows:
        return None
    plt = _mpl()
    import matplotlib

    scale, unit = _time_unit(rec.duration_s)
    with matplotlib.rc_context(_style()):
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(WIDTH_IN, 3.8), sharex=True)
        for ax, key, label in ((a1, "stride_length_m", "stride length (m)"), (a2, "speed_m_s", "speed (m/s)")):
            for valid, color, marker in ((True, VALID_C, "o"), (False, INVALID_C, "x")):
                sel = [r for r in rows if r["valid"] == valid]
                if sel:
                    ax.plot([r["t_end_s"] / scale for r in sel], [r[key] for r in sel], marker,
                            ms=_ms(len(sel)) if valid else 4.5, color=color, label="valid" if valid else "invalid")
            ax.set_ylabel(label)
        a1.set_title("Stride length and speed over time", loc="left", pad=8)
        a1.legend(loc="lower right", bbox_to_anchor=(1.0, 1.04), ncols=2, borderaxespad=0)
        a2.set_xlabel(f"time ({unit})")
        return _svg(fig, "length-speed")


def gait_cycle(cycles: dict[str, Any]) -> str | None:
    joints = [(j, label) for j, label in JOINTS if j in cycles["joints"]]
    if not joints:
        return None
    plt = _mpl()
    import matplotlib

    pct = np.linspace(0, 100, len(next(iter(cycles["joints"].values()))["mean"]))
    to = (cycles.get("toe_off_pct") or {}).get("mean")
    with matplotlib.rc_context(_style()):
        fig, axes = plt.subplots(1, len(joints), figsize=(WIDTH_IN, 2.7), squeeze=False)
        for ax, (j, label) in zip(axes[0], joints, strict=True):
            d = cycles["joints"][j]
            m, sd = np.asarray(d["mean"]), np.asarray(d["sd"])
            ax.fill_between(pct, m - sd, m + sd, color="#9bb7d9", alpha=0.6, lw=0, label="± 1 SD")
            ax.plot(pct, m, color=VALID_C, lw=1.4, label="mean")
            if to is not None:
                ax.axvline(to, color=ACCENT, ls="--", lw=0.9, label=f"toe-off {to:.0f} %")
            ax.set_title(f"{label} (n = {d['n']})")
            ax.set_xlabel("gait cycle (%)")
            ax.set_xlim(0, 100)
        axes[0][0].set_ylabel("angle (°)")
        handles, labels = axes[0][0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 1.0), ncols=3)
        fig.tight_layout()
        return _svg(fig, "cycle")


def stance_swing(rows: Sequence[dict[str, Any]]) -> str | None:
    if not rows:
        return None
    plt = _mpl()
    import matplotlib

    n = [r["stride"] for r in rows]
    stance = np.array([r["stance_time_s"] for r in rows])
    swing = np.array([r["swing_time_s"] for r in rows])
    invalid = [r["stride"] for r in rows if not r["valid"]]
    with matplotlib.rc_context(_style()):
        fig, ax = plt.subplots(figsize=(WIDTH_IN, 2.6))
        if len(rows) <= MAX_BARS:
            ax.bar(n, stance, color=VALID_C, width=0.8, label="stance")
            ax.bar(n, swing, bottom=stance, color="#9bb7d9", width=0.8, label="swing")
        else:
            ax.plot(n, stance, ".", ms=2, color=VALID_C, label="stance")
            ax.plot(n, swing, ".", ms=2, color="#7fa6d3", label="swing")
        if invalid:
            top = np.nanmax(stance + swing) if np.isfinite(stance + swing).any() else 1.0
            ax.plot(invalid, [top * 1.04] * len(invalid), "v", ms=4, color=INVALID_C, label="invalid stride")
        ax.set_xlabel("stride")
        ax.xaxis.set_major_locator(_int_locator())
        ax.set_ylabel("duration (s)")
        ax.set_title("Stance and swing time per stride", loc="left", pad=8)
        ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.02), ncols=3, borderaxespad=0)
        return _svg(fig, "stance-swing")


def clearance(rows: Sequence[dict[str, Any]]) -> str | None:
    if not rows:
        return None
    plt = _mpl()
    import matplotlib

    with matplotlib.rc_context(_style()):
        fig, ax = plt.subplots(figsize=(WIDTH_IN, 2.4))
        for valid, color, marker in ((True, VALID_C, "o"), (False, INVALID_C, "x")):
            sel = [r for r in rows if r["valid"] == valid]
            if sel:
                ax.plot([r["stride"] for r in sel], [100 * r["clearance_m"] for r in sel], marker,
                        ms=_ms(len(sel)) if valid else 4.5, color=color, label="valid" if valid else "invalid")
        ax.set_xlabel("stride")
        ax.xaxis.set_major_locator(_int_locator())
        ax.set_ylabel("clearance (cm)")
        ax.set_ylim(bottom=0)
        ax.set_title("Foot clearance per stride", loc="left", pad=8)
        ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.02), ncols=2, borderaxespad=0)
        return _svg(fig, "clearance")


def quality_timeline(rec: Recording, rows: Sequence[dict[str, Any]]) -> str:
    """Lanes over session time: tracking, lost samples, link drops, magnetometer, invalid strides."""
    plt = _mpl()
    import matplotlib

    p = rec.poses
    t = p["t"]
    end = max(rec.duration_s, float(t[-1]) if len(t) else 0.0, 1.0)
    scale, unit = _time_unit(end)
    lanes = ["tracking", "lost samples", "link drops", "magnetometer rejected", "invalid strides"]
    with matplotlib.rc_context(_style()):
        fig, ax = plt.subplots(figsize=(WIDTH_IN, 2.3))
        y = {name: len(lanes) - 1 - i for i, name in enumerate(lanes)}
        if len(t):
            ax.broken_barh(_spans(t, np.ones(len(t), bool), rec.rate_hz, scale), (y["tracking"] - 0.3, 0.6),
                           color="#a5d6a7")
            miss = p["missing"] > 0
            if miss.any():
                ax.plot(t[miss] / scale, np.full(miss.sum(), y["lost samples"]), "|", ms=9, mew=1.2, color=INVALID_C)
            if rec.config.estimator.use_magnetometer:
                rej = mag_rejected_mask(rec)
                if rej.any():
                    ax.broken_barh(_spans(t, rej, rec.rate_hz, scale), (y["magnetometer rejected"] - 0.3, 0.6),
                                   color="#ffb74d")
            else:
                ax.text(0.01, y["magnetometer rejected"], "  magnetometer not used (config)", va="center", fontsize=7,
                        color=ACCENT, transform=ax.get_yaxis_transform())
        for d in rec.link_drops:
            if d.get("t_s") is not None:
                w = float(d.get("outage_s") or 0.0)
                ax.broken_barh([((d["t_s"] - w) / scale, max(w / scale, end / scale / 400))],
                               (y["link drops"] - 0.3, 0.6), color=INVALID_C)
        bad = [(r["t_start_s"] / scale, (r["t_end_s"] - r["t_start_s"]) / scale) for r in rows if not r["valid"]]
        if bad:
            ax.broken_barh(bad, (y["invalid strides"] - 0.3, 0.6), color=INVALID_C)
        ax.set_yticks([y[n] for n in lanes], lanes)
        ax.set_ylim(-0.6, len(lanes) - 0.4)
        ax.set_xlim(0, end / scale)
        ax.set_xlabel(f"session time ({unit})")
        ax.set_title("Data quality", loc="left")
        ax.grid(axis="y", visible=False)
        return _svg(fig, "quality")


def _spans(t: np.ndarray, mask: np.ndarray, rate_hz: float | None, scale: float) -> list[tuple[float, float]]:
    """Contiguous runs of ``mask`` (a sample gap of > 3 periods ends a run) as (start, width)."""
    if not mask.any():
        return []
    period = 1.0 / rate_hz if rate_hz else float(np.median(np.diff(t))) if len(t) > 1 else 0.01
    idx = np.flatnonzero(mask)
    breaks = np.flatnonzero((np.diff(idx) > 1) | (np.diff(t[idx]) > 3 * period))
    starts = np.r_[idx[0], idx[breaks + 1]]
    ends = np.r_[idx[breaks], idx[-1]]
    return [(t[a] / scale, max((t[b] - t[a] + period) / scale, 0)) for a, b in zip(starts, ends, strict=True)]
