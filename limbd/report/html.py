"""The report page: one self-contained HTML file (inline CSS and SVG, nothing fetched).

Why one file with no script: it must open from a USB stick on a clinic laptop with no network
and print on A4 as it looks on screen (the print stylesheet keeps figures and table rows whole).
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any

from limbd import __version__
from limbd.report.gait import CSV_COLUMNS, PARAMETERS

CSS = """
:root { --ink: #1d1d1f; --muted: #5f6368; --line: #d9dce1; --bad: #c62828; --band: #f4f6f9; }
* { box-sizing: border-box; }
body { font: 14px/1.45 "DejaVu Sans", "Segoe UI", Helvetica, Arial, sans-serif; color: var(--ink);
       margin: 0 auto; max-width: 1000px; padding: 24px 28px 48px; }
h1 { font-size: 24px; margin: 0 0 4px; }
h2 { font-size: 18px; margin: 32px 0 8px; border-bottom: 2px solid var(--ink); padding-bottom: 3px; }
h3 { font-size: 15px; margin: 20px 0 6px; }
p.lead { color: var(--muted); margin: 0 0 16px; }
table { border-collapse: collapse; margin: 6px 0 14px; font-variant-numeric: tabular-nums; }
th, td { padding: 3px 9px; border-bottom: 1px solid var(--line); text-align: right; vertical-align: top; }
th:first-child, td:first-child { text-align: left; }
thead th { background: var(--band); border-bottom: 1.5px solid #999; }
table.kv td:first-child { color: var(--muted); padding-right: 18px; }
table.kv td { text-align: left; }
.cols { display: flex; gap: 28px; flex-wrap: wrap; }
.cols > div { flex: 1 1 420px; }
tr.invalid td { color: var(--bad); }
.note { color: var(--muted); font-size: 13px; }
.warn { color: var(--bad); }
figure.plot { margin: 14px 0 18px; }
figure.plot svg { width: 100%; height: auto; display: block; }
figcaption { color: var(--muted); font-size: 12.5px; margin-top: 2px; }
.strides { font-size: 11.5px; }
.strides td, .strides th { padding: 2px 5px; }
.strides th { font-weight: 600; line-height: 1.2; }
.strides-wrap { max-height: 640px; overflow: auto; border: 1px solid var(--line); }
.strides-wrap.short { max-height: 320px; display: inline-block; }
footer { margin-top: 36px; color: var(--muted); font-size: 12px; }
@page { size: A4; margin: 14mm 13mm; }
@media print {
  body { max-width: none; padding: 0; font-size: 10.5pt; }
  h2, h3 { break-after: avoid; page-break-after: avoid; }
  h2.leg { break-before: page; page-break-before: always; }
  h2.leg.first { break-before: auto; page-break-before: auto; }
  figure.plot, table.kv, table.summary, table.sym { break-inside: avoid; page-break-inside: avoid; }
  .strides-wrap { max-height: none; overflow: visible; border: 0; }
  .strides { font-size: 7.5pt; }
  tr { break-inside: avoid; page-break-inside: avoid; }
  thead { display: table-header-group; }
}
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _fmt(v: Any, nd: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        text = f"{v:.{nd}f}"
        return text[1:] if text.startswith("-") and not text.strip("-0.") else text  # no "-0.0"
    return _e(v)


def _dur(s: float | None) -> str:
    if s is None:
        return "–"
    h, rem = divmod(round(s), 3600)
    m, sec = divmod(rem, 60)
    return f"{h} h {m:02d} min {sec:02d} s" if h else f"{m} min {sec:02d} s" if m else f"{s:.1f} s"


def _session_table(s: dict[str, Any]) -> str:
    devs = s["devices"] or []
    dev_txt = "; ".join(
        f"{d.get('segment') or '?'}: {d.get('device_id', '?')}"
        + (f" (firmware {d['firmware']})" if d.get("firmware") else "")
        for d in devs
    ) or "not recorded"
    master = s.get("master") or {}
    if master.get("master_id"):
        dev_txt = f"Xbus Master {master['master_id']}" + (f" (firmware {master['firmware']})" if master.get("firmware")
                                                         else "") + "; " + dev_txt
    lengths = []
    if s["shank_length_m"] is not None:
        lengths.append(f"shank {s['shank_length_m']:.2f} m")
    if s["thigh_length_m"] is not None:
        lengths.append(f"thigh {s['thigh_length_m']:.2f} m")
    drops = s["link_drops"]
    drop_txt = "none" if not drops else f"{len(drops)}: " + ", ".join(
        (f"at {d['t_s']:.1f} s" if d.get("t_s") is not None else "time unknown")
        + (f" ({d['outage_s']:.1f} s)" if isinstance(d.get("outage_s"), (int, float)) else "") for d in drops[:12]
    ) + (" …" if len(drops) > 12 else "")
    if "foot" not in s["segments"]:
        jc = "–"
    elif s["t_joints_calibrated_s"] is not None:
        jc = f"{s['t_joints_calibrated_s']:.1f} s"
    elif {"shank", "thigh"} & set(s["segments"]):
        jc = "not reached (angles provisional)"
    else:
        jc = "– (foot only: no joints)"
    mag = "used" if s["use_magnetometer"] else "not used (config)"
    if s["use_magnetometer"] and s["mag_rejected_pct"]:
        mag += f"; rejected on {s['mag_rejected_pct']:.1f} % of samples (disturbed field)"
    source = {"mcap": "recorded results", "mcap+process": "re-processed from the recorded raw frames",
              "mtb": "processed from the Xsens log"}.get(s["source"], s["source"])
    rows = [
        ("File", f"{_e(s['file'])} <span class='note'>({_e(source)})</span>"),
        ("Leg", _e(s["side"])),
        ("Segments worn", _e(", ".join(s["segments"]) or "none")),
        ("Segment lengths used", _e(", ".join(lengths) or "– (foot only)")),
        ("Devices", _e(dev_txt)),
        ("Start", _e(s["start_utc"] or "unknown (offline processing: no wall clock)")),
        ("Duration", _e(_dur(s["duration_s"]))),
        ("Sample rate", _e(f"{s['rate_hz']:g} Hz" if s["rate_hz"] else "unknown")),
        ("Lost samples", _e(f"{s['lost_samples']} in {s['n_sample_gaps']} gap(s)")),
        ("Link drops", _e(drop_txt)),
        ("Alignment", _e(f"at {s['t_aligned_s']:.1f} s" if s["t_aligned_s"] is not None else "never aligned")),
        ("Joint calibration", _e(jc)),
        ("Magnetometer", _e(mag)),
    ]
    body = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in rows)
    notes = "".join(f"<p class='warn'>{_e(n)}</p>" for n in s["notes"])
    return f"<table class='kv'>{body}</table>{notes}"


def _summary_table(s: dict[str, Any]) -> str:
    head = "<thead><tr><th>Parameter</th><th>Mean</th><th>SD</th><th>CV %</th><th>n</th><th>Unit</th></tr></thead>"
    body = []
    for key, label, unit, nd in PARAMETERS:
        st = s["parameters"][key]
        if not st["n"]:
            continue
        body.append(
            f"<tr><td>{_e(label)}</td><td>{_fmt(st['mean'], nd)}</td><td>± {_fmt(st['sd'], nd)}</td>"
            f"<td>{_fmt(st['cv_pct'], 1)}</td><td>{st['n']}</td><td>{_e(unit)}</td></tr>"
        )
    reasons = ", ".join(f"{_e(k)} {v}" for k, v in sorted(s["invalid_reasons"].items()))
    counts = (
        f"<p><b>{s['n_strides']}</b> valid strides, <b>{s['n_strides_invalid']}</b> invalid"
        + (f" ({reasons})" if reasons else "")
        + f"; distance walked (valid strides) <b>{s['distance_m']:.2f} m</b>.</p>"
    )
    return counts + f"<table class='summary'>{head}<tbody>{''.join(body)}</tbody></table>"


def _bouts_table(bouts: Sequence[dict[str, Any]]) -> str:
    if not bouts:
        return "<p class='note'>No strides.</p>"
    head = ("<thead><tr><th>Bout</th><th>Strides</th><th>Valid</th><th>Start (s)</th><th>Duration (s)</th>"
            "<th>Distance (m)</th></tr></thead>")
    rows = "".join(
        f"<tr><td>{i + 1} (strides {b['first']}–{b['last']})</td><td>{b['n_strides']}</td><td>{b['n_valid']}</td>"
        f"<td>{b['t_start_s']:.1f}</td><td>{b['duration_s']:.1f}</td><td>{b['distance_m']:.2f}</td></tr>"
        for i, b in enumerate(bouts)
    )
    n = sorted(b["n_strides"] for b in bouts)
    d = sorted(b["duration_s"] for b in bouts)
    line = (f"<p>{len(bouts)} bout(s); median {n[len(n) // 2]} strides, {d[len(d) // 2]:.1f} s; longest "
            f"{n[-1]} strides.</p>")
    table = f"<table class='bouts'>{head}<tbody>{rows}</tbody></table>"
    return line + (f"<div class='strides-wrap short'>{table}</div>" if len(bouts) > 12 else table)


#: short headers for the per-stride table (the CSV column name is the header's tooltip)
HEADERS = {
    "stride": "#", "t_start_s": "start<br>s", "t_end_s": "end<br>s", "valid": "valid", "reason": "reason",
    "stride_length_m": "length<br>m", "stride_length_3d_m": "3D<br>m", "stride_time_s": "time<br>s",
    "stance_time_s": "stance<br>s", "swing_time_s": "swing<br>s", "stance_pct": "stance<br>%",
    "speed_m_s": "speed<br>m/s", "cadence_steps_min": "cadence<br>/min", "clearance_m": "clear.<br>m",
    "turning_deg": "turn<br>°", "knee_flexion_max_deg": "knee max<br>°", "knee_flexion_min_deg": "knee min<br>°",
    "knee_rom_deg": "knee ROM<br>°", "hip_rom_deg": "hip ROM<br>°", "ankle_rom_deg": "ankle ROM<br>°",
}


def _stride_table(rows: Sequence[dict[str, Any]]) -> str:
    cols = list(CSV_COLUMNS)
    head = "".join(f"<th title='{_e(c)}'>{HEADERS.get(c, _e(c))}</th>" for c in cols)
    out = []
    for r in rows:
        cells = []
        for c in cols:
            v = r[c]
            if c == "valid":
                cells.append(f"<td>{'yes' if v else 'no'}</td>")
            elif c in ("reason", "stride"):
                cells.append(f"<td>{_e(v)}</td>")
            else:
                nd = (1 if c.endswith("_deg") or c in ("stance_pct", "cadence_steps_min")
                      else 2 if c in ("t_start_s", "t_end_s") else 3)
                cells.append(f"<td>{_fmt(v, nd)}</td>")
        cls = "" if r["valid"] else " class='invalid'"
        out.append(f"<tr{cls}>{''.join(cells)}</tr>")
    return (f"<div class='strides-wrap'><table class='strides'><thead><tr>{head}</tr></thead>"
            f"<tbody>{''.join(out)}</tbody></table></div>")


def _figure(fig_id: str, svg: str | None, caption: str, missing: str) -> str:
    if svg is None:
        return f"<p class='note' id='{fig_id}-missing'>{_e(missing)}</p>"
    return f"<figure class='plot' id='{fig_id}'>{svg}<figcaption>{_e(caption)}</figcaption></figure>"


def leg_section(leg: dict[str, Any], first: bool) -> str:
    """One leg: session header, summary, bouts, figures, per-stride table."""
    s, f, rows = leg["summary"], leg["figures"], leg["rows"]
    side = s["side"]
    p = f"{side}-"
    joints_missing = (
        "No joint angles: only the foot is worn (knee needs shank and thigh, hip the thigh, ankle the shank)."
        if s["segments"] == ["foot"] else "No joint angles: no complete gait cycle with calibrated joints."
    )
    to = (s["gait_cycle"].get("toe_off_pct") or {}).get("mean")
    parts = [
        f"<h2 class='leg{' first' if first else ''}'>{_e(side.capitalize())} leg</h2>",
        "<h3>Session</h3>", _session_table(s),
        "<h3>Spatio-temporal parameters (valid strides)</h3>", _summary_table(s),
        "<h3>Walking bouts (split at standstills)</h3>", _bouts_table(s["bouts"]),
        "<h3>Figures</h3>",
        _figure(p + "trajectory", f.get("trajectory"), "Top view of the foot sensor's path; numbers are stride "
                "indices at each stride's end, red crosses invalid strides.", "No foot trajectory (no foot sensor)."),
        _figure(p + "length-speed", f.get("length_speed"), "Each point is one stride, at its end time.",
                "No strides."),
        _figure(p + "cycle", f.get("cycle"), "Mean ± 1 SD over the normalised gait cycle (initial contact to "
                f"initial contact) of {s['gait_cycle']['n_cycles']} consecutive valid strides"
                + (f"; dashed: mean toe-off at {to:.1f} %." if to is not None else "."), joints_missing),
        _figure(p + "stance-swing", f.get("stance_swing"), "Stance (dark) and swing (light) time of every stride.",
                "No strides."),
        _figure(p + "clearance", f.get("clearance"), "Maximum foot-sensor height above the line between the two "
                "stance positions of the stride.", "No strides."),
        _figure(p + "quality", f.get("quality"), "Green: pose tracked. Ticks: samples lost. Red: link drops and "
                "invalid strides. Orange: magnetometer rejected by the disturbance test.", "No data."),
        "<h3>Strides</h3>",
        "<p class='note'>The same rows as the CSV (<code>--csv</code>); invalid strides in red.</p>",
        _stride_table(rows),
    ]
    return "\n".join(parts)


def _symmetry_table(sym: Sequence[dict[str, Any]]) -> str:
    head = ("<thead><tr><th>Parameter</th><th>Left</th><th>Right</th><th>Symmetry index %</th><th>Ratio L/R</th>"
            "</tr></thead>")
    nd = {key: d for key, _label, _unit, d in PARAMETERS}
    rows = "".join(
        f"<tr><td>{_e(r['label'])} ({_e(r['unit'])})</td><td>{_fmt(r['left'], nd.get(r['parameter'], 3))}</td>"
        f"<td>{_fmt(r['right'], nd.get(r['parameter'], 3))}</td>"
        f"<td>{_fmt(r['si_pct'], 1)}</td><td>{_fmt(r['ratio'], 3)}</td></tr>"
        for r in sym
    )
    return f"<table class='sym'>{head}<tbody>{rows}</tbody></table>"


CONVENTIONS = (
    "A stride runs from one foot-flat onset to the next. Stance time = stride time − swing time; "
    "cadence = 120 / stride time (steps/min). Turning angle = change of the foot sensor's heading over "
    "the stride. Means, SD (n − 1) and CV are over valid strides; invalid strides (see reason) are listed "
    "but never counted in the distance. Joint ranges use only samples after joint calibration. "
    "Symmetry index = 100·(L − R)/((L + R)/2), 0 = symmetric."
)


def render(legs: Sequence[dict[str, Any]], symmetry: Sequence[dict[str, Any]] | None) -> str:
    """The whole page. ``legs``: [{"summary", "rows", "figures"}] (one or two)."""
    sides = " and ".join(leg["summary"]["side"] for leg in legs)
    title = f"Gait report — {sides} leg" + ("s" if len(legs) > 1 else "")
    when = next((leg["summary"]["start_utc"] for leg in legs if leg["summary"]["start_utc"]), None)
    dur = max(leg["summary"]["duration_s"] for leg in legs)
    lead = f"{_e(when or 'start time unknown')} · {_e(_dur(dur))} · " + " · ".join(
        f"{_e(leg['summary']['side'])}: {leg['summary']['n_strides']} valid strides, "
        f"{leg['summary']['distance_m']:.1f} m"
        for leg in legs
    )
    parts = [
        "<!DOCTYPE html>",
        "<html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<meta name='generator' content='limbd {_e(__version__)}'>",
        f"<title>{_e(title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1><p class='lead'>{lead}</p>",
    ]
    if symmetry is not None:
        parts += ["<h2>Left/right symmetry</h2>", _symmetry_table(symmetry),
                  "<p class='note'>Means over each leg's valid strides.</p>"]
    for i, leg in enumerate(legs):
        parts.append(leg_section(leg, first=i == 0 and symmetry is None))
    parts.append(f"<footer><p>{_e(CONVENTIONS)}</p><p>limbd {_e(__version__)} · limbd report</p></footer>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
