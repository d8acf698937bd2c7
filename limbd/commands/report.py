"""Write the gait report of a session: one self-contained HTML page, and the strides as CSV / JSON.

FILE is a limbd .mcap recording (also a .part still being written; its recorded poses and strides
are used, or with --config its raw frames are re-processed) or an Xsens .mtb / raw XBus log
(processed here, as `limbd process` does). The rotated files of one recorded session may all be
given (they are joined in order, by the session id in their metadata). Give the left and the right
leg of one session and the report adds left/right symmetry. The page has the session header, the
spatio-temporal parameters (mean ± SD, CV, valid strides only), walking bouts, the figures and
the per-stride table; it fetches nothing and prints on A4. `limbd info` is the one-screen summary.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any

from limbd.errors import UsageError

# at the top, not in run(): the CLI imports a verb's module with the collector off
# (limbd.host.gc_tuning), and this is most of report's start-up (numpy, the pipeline)
from limbd.report import session


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", metavar="FILE", nargs="+",
                   help=".mcap recording(s) or .mtb log; two sessions: the left and the right leg")
    p.add_argument("--out", metavar="REPORT.html", help="the HTML report (default: FILE's name + .report.html, here)")
    p.add_argument("--csv", metavar="STRIDES.csv", help="one row per stride, valid and invalid")
    p.add_argument("--json", metavar="SUMMARY.json", help="the report's figures as JSON")
    p.add_argument("--config", metavar="CFG", action="append",
                   help="limbd.toml for FILE (repeat for the second file; default: the recording's own config)")


def run(args: argparse.Namespace) -> int:
    files = list(args.files)
    configs = list(args.config or [])
    out = Path(args.out) if args.out else Path(Path(files[0]).name.split(".")[0] + ".report.html")
    for target in (out, args.csv, args.json):
        if target is not None and Path(target).resolve() in {Path(f).resolve() for f in files}:
            raise UsageError(f"{target}: would overwrite the input")
    legs = session.group_legs(files)
    if len(legs) > 2:
        raise UsageError(f"{len(legs)} sessions given: one leg, or two (the left and the right leg of one session)")
    if len(configs) > len(legs):
        raise UsageError(f"{len(configs)} --config for {len(legs)} leg(s)")
    report = build(legs, configs + [None] * (len(legs) - len(configs)))
    _write(out, report["html"])
    if args.csv:
        _write(Path(args.csv), report["csv"])
    if args.json:
        _write(Path(args.json), json.dumps(report["json"], indent=2, allow_nan=False) + "\n")
    extra = (f", strides {args.csv}" if args.csv else "") + (f", summary {args.json}" if args.json else "")
    print(f"report {out}{extra}")
    return 0


def build(files: list[list[Path]], configs: list[str | None]) -> dict[str, Any]:
    """Everything the verb writes: {"html", "csv", "json"}; ``files``: one list per leg."""
    from limbd.report import gait, html, plots

    recs = [session.load(f, c) for f, c in zip(files, configs, strict=True)]
    sides = [r.side for r in recs]
    if len(recs) == 2 and sides[0] == sides[1]:
        for r, side in zip(recs, ("left", "right"), strict=True):
            r.notes.append(f"both configs say {sides[0]!r}: taken as the {side} leg by the order of the files")
        sides = ["left", "right"]
    legs = []
    for rec, side in zip(recs, sides, strict=True):
        rows = gait.stride_rows(rec)
        summ = gait.summary(rec, rows)
        summ["side"] = side
        cyc = gait.gait_cycles(rec, rows)
        figures = {
            "trajectory": plots.trajectory(rec, rows),
            "length_speed": plots.stride_length_speed(rec, rows),
            "cycle": plots.gait_cycle(cyc),
            "stance_swing": plots.stance_swing(rows),
            "clearance": plots.clearance(rows),
            "quality": plots.quality_timeline(rec, rows),
        }
        legs.append({"summary": summ, "rows": rows, "figures": figures})
    legs.sort(key=lambda leg: leg["summary"]["side"])  # left first
    sym = gait.symmetry(legs[0]["summary"], legs[1]["summary"]) if len(legs) == 2 else None
    page = html.render(legs, sym)
    if len(legs) == 1:
        doc: dict[str, Any] = legs[0]["summary"]
    else:
        doc = {"legs": {leg["summary"]["side"]: leg["summary"] for leg in legs}, "symmetry": sym}
    return {"html": page, "csv": _csv(legs), "json": _clean(doc), "legs": legs}


def _csv(legs: list[dict[str, Any]]) -> str:
    from limbd.report.gait import CSV_COLUMNS

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    two = len(legs) > 1
    w.writerow((["side"] if two else []) + list(CSV_COLUMNS))
    for leg in legs:
        for r in leg["rows"]:
            cells = [_cell(r[c]) for c in CSV_COLUMNS]
            w.writerow(([leg["summary"]["side"]] if two else []) + cells)
    return buf.getvalue()


def _cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.6g}" if abs(v) >= 1e-4 or v == 0 else f"{v:.3e}"
    return str(v)


def _clean(x: Any) -> Any:
    """NaN/inf -> null, numpy scalars -> Python numbers (the JSON must load anywhere)."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, bool) or x is None or isinstance(x, (str, int)):
        return x
    try:
        f = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f if math.isfinite(f) else None


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise UsageError(f"{path}: cannot write: {exc.strerror}") from None
