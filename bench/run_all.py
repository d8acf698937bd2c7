"""Run every limbd benchmark and print one Markdown table: metric, limbd, peer, ratio, target, met?

    python bench/run_all.py [--quick] [--only pipeline,process,...] [--md OUT.md] [--keep DIR]

Why one runner: the claims in the README must be numbers anyone can reproduce with one command,
and each number must sit beside a peer measured in the same run (this machine is shared and
noisy; the ratio travels, the absolute figure less so). Each bench runs as its own subprocess
(a clean interpreter, nothing shared) — ours with ``--json`` for their figures; the other
engineers' benches (``bench_decode``, ``bench_estimator_speed``, ``bench_accuracy``) are run if
present and their printed lines are parsed (a figure that cannot be found shows as n/a).

``--quick`` (a few minutes): shorter inputs, fewer repeats, a 2-minute session for ``process``,
10 s per latency side and a 1-minute daemon run. The full run (≈ 20 minutes) uses the 10-minute
session and a 10-minute daemon run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import BENCH_DIR, REPO, machine_line

Row = tuple[str, str, str, str, str, str]  # metric, limbd, peer, ratio, target, met?

FULL = {
    "pipeline": ["--runs", "7"],
    "process": ["--seconds", "600", "--runs", "3"],
    "latency": ["--seconds", "30"],
    "resources": ["--minutes", "10"],
    "decode": ["--frames", "30000", "--runs", "5"],
    "estimator": ["--seconds", "60", "--runs", "5"],
    "accuracy": ["--scenarios", "straight,mixed"],
}
QUICK = {
    "pipeline": ["--runs", "3", "--seconds", "40"],
    "process": ["--seconds", "120", "--runs", "1", "--ahrs-samples", "1500"],
    "latency": ["--seconds", "10"],
    "resources": ["--minutes", "1", "--interval", "3"],
    "decode": ["--frames", "10000", "--runs", "3"],
    "estimator": ["--seconds", "30", "--runs", "3"],
    "accuracy": ["--scenarios", "straight", "--no-sim"],
}
SCRIPTS = {
    "pipeline": "bench_pipeline.py",
    "process": "bench_process.py",
    "latency": "bench_latency.py",
    "resources": "bench_daemon_resources.py",
    "decode": "bench_decode.py",
    "estimator": "bench_estimator_speed.py",
    "accuracy": "bench_accuracy.py",
}
OURS = {"pipeline", "process", "latency", "resources"}


def _f(x: Any, fmt: str = "{:.1f}") -> str:
    return "n/a" if x is None else fmt.format(x)


def _met(ok: bool | None) -> str:
    return "n/a" if ok is None else ("yes" if ok else "**no**")


def _ratio(a: float | None, b: float | None, fmt: str = "{:.2f}×") -> str:
    return "n/a" if not a or not b else fmt.format(a / b)


def run_bench(name: str, extra: list[str], tmp: Path) -> tuple[dict[str, Any] | None, str, float]:
    """Run one bench; returns (its JSON or None, its stdout, seconds)."""
    script = BENCH_DIR / SCRIPTS[name]
    args = list(extra)
    out_json = tmp / f"{name}.json"
    if name in OURS:
        args += ["--json", str(out_json)]
    env = dict(os.environ)
    env.setdefault("PYTHONPATH", str(REPO))
    print(f"== {SCRIPTS[name]} {' '.join(extra)}", flush=True)
    t0 = time.monotonic()
    try:
        r = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=3600,
                           env=env, cwd=str(REPO))
        text = r.stdout + (f"\n[exit {r.returncode}] {r.stderr[-1500:]}" if r.returncode else "")
    except subprocess.TimeoutExpired as exc:
        text = f"[timed out after {exc.timeout} s]"
    dt = time.monotonic() - t0
    print(text.rstrip() + f"\n   ({dt:.0f} s)\n", flush=True)
    data = json.loads(out_json.read_text()) if out_json.exists() else None
    return data, text, dt


# -- rows per bench -----------------------------------------------------------------------------

def rows_pipeline(d: dict[str, Any] | None, _text: str) -> list[Row]:
    if not d:
        return [("pipeline µs/frame", "failed", "", "", "", "n/a")]
    a, b, c = d["limbd_us_per_frame_pose"], d["limbd_us_per_frame_pose_imu"], d["ahrs_madgwick_x3_us_per_frame"]
    peer = f"{c:.0f} µs (ahrs Madgwick × 3, orientation only)"
    return [
        ("pipeline cost per frame: decode+stream+estimator+pose JSON (CPU µs)", f"{a:.0f} µs", peer,
         _ratio(c, a, "{:.2f}× (peer/limbd)"), "—", "n/a"),
        ("  … + 3 ImuSample JSON (what `run` publishes)", f"{b:.0f} µs", peer, _ratio(c, b, "{:.2f}× (peer/limbd)"),
         "—", "n/a"),
    ]


def rows_process(d: dict[str, Any] | None, _text: str) -> list[Row]:
    if not d:
        return [("limbd process real-time factor", "failed", "", "", "≥ 300×", "n/a")]
    cpu, wall, peer = d["rt_cpu"], d["rt_wall"], d["rt_ahrs_peer"]
    p = f"{peer:.0f}× (ahrs × 3 only)"
    s = f"{d['session_s'] / 60:.0f}-min"
    return [
        (f"`limbd process` {s} 3-sensor session, × real time (subprocess, CPU s)", f"{cpu['sub']:.0f}×", p,
         _ratio(cpu["sub"], peer), "≥ 300×", _met(cpu["sub"] >= d["target_rt"])),
        ("  … same, wall clock (shared machine)", f"{wall['sub']:.0f}×", p, _ratio(wall["sub"], peer), "≥ 300×",
         _met(wall["sub"] >= d["target_rt"])),
        ("  … with `--out OUT.mcap` (CPU s)", f"{cpu['sub_out']:.0f}×", p, _ratio(cpu["sub_out"], peer), "≥ 300×",
         _met(cpu["sub_out"] >= d["target_rt"])),
        ("  … in-process `process_file` (CPU s), without / with out",
         f"{cpu['inproc']:.0f}× / {cpu['inproc_out']:.0f}×", p, _ratio(cpu["inproc"], peer), "—", "n/a"),
    ]


def rows_latency(d: dict[str, Any] | None, _text: str) -> list[Row]:
    if not d or not d["limbd"].get("n"):
        return [("latency pty → subscriber", "failed", "", "", "p99 ≤ 2 ms", "n/a")]
    o, z = d["limbd"], d["zenoh"]
    load = f"load {d['loadavg_before'][0]:.1f}" + ("" if d["idle"] else ", NOT idle")
    return [
        (f"latency pty write → pose at subscriber, 100 Hz, p50 (n={o['n']})", f"{o['p50']:.2f} ms",
         f"{z.get('p50', float('nan')):.2f} ms (zenoh put→sub, {o['payload_bytes']} B)", _ratio(o["p50"], z.get("p50")),
         "—", "n/a"),
        (f"  … p99 ({load})", f"{o['p99']:.1f} ms", f"{z.get('p99', float('nan')):.1f} ms",
         _ratio(o["p99"], z.get("p99")), "≤ 2 ms (idle)", _met(d["met"]) + ("" if d["idle"] else " (not idle)")),
        ("  … p90 / max", f"{o['p90']:.1f} / {o['max']:.0f} ms", f"{z.get('p90', 0):.1f} / {z.get('max', 0):.0f} ms",
         "", "—", "n/a"),
    ]


def rows_resources(d: dict[str, Any] | None, _text: str) -> list[Row]:
    if not d or "limbd" not in d["processes"]:
        return [("daemon CPU at 100 Hz", "failed", "", "", "≤ 3 %", "n/a")]
    P = d["processes"]
    lim, rd, ah, zp = P["limbd"], P.get("read", {}), P.get("ahrs", {}), P.get("zenoh", {})
    m = f"{d['minutes']:g} min"
    peers = f"{rd.get('cpu_pct', 0):.2f} % (read pty) / {ah.get('cpu_pct', 0):.2f} % (decode+ahrs × 3)"
    ratio = (f"{_ratio(lim['cpu_pct'], rd.get('cpu_pct'), '{:.0f}×')} / "
             f"{_ratio(lim['cpu_pct'], ah.get('cpu_pct'), '{:.1f}×')}")
    if zp:  # plain zenoh putting limbd's messages/s: the floor of the publishing alone
        peers += f" / {zp['cpu_pct']:.2f} % (plain zenoh, same puts/s)"
        ratio += f" / {_ratio(lim['cpu_pct'], zp.get('cpu_pct'), '{:.1f}×')}"
    rss = f"{lim['rss_start_mb']:.0f} → {lim['rss_end_mb']:.0f}, {lim['rss_slope_mb_per_min']:+.3f}"
    rss_peer = f"{ah.get('rss_end_mb', 0):.0f} MB, {ah.get('rss_slope_mb_per_min', 0):+.3f} (decode+ahrs)"
    return [
        (f"`limbd run` CPU, % of one core, live 100 Hz ({m})", f"{lim['cpu_pct']:.2f} %", peers, ratio,
         "≤ 3 %", _met(d["met_cpu"])),
        ("  … RSS start → end (MB), slope MB/min", rss, rss_peer, _ratio(lim["rss_end_mb"], ah.get("rss_end_mb")),
         "flat", _met(d["met_flat"])),
    ]


def rows_decode(_d: Any, text: str) -> list[Row]:
    ours = re.search(r"limbd FrameReader\+XbusStream\s+([\d,]+) frames/s", text)
    peers = re.findall(r"(\w+)\s+([\d,]+) frames/s\s+limbd/peer = \s*([\d.]+)x", text)
    if not ours:
        return [("decode frames/s (bench_decode.py)", "n/a", "", "", "≥ 100,000/s", "n/a")]
    v = int(ours.group(1).replace(",", ""))
    peer = "; ".join(f"{int(r.replace(',', '')):,}/s ({n})" for n, r, _ in peers) or "n/a"
    ratio = " / ".join(f"{x}×" for _, _, x in peers) or "n/a"
    return [("decode FrameReader+XbusStream, frames/s (bench_decode.py)", f"{v:,}/s", peer, ratio, "≥ 100,000/s",
             _met(v >= 100_000))]


def rows_estimator(_d: Any, text: str) -> list[Row]:
    ours = re.search(r"LimbEstimator\.update \(3 sensors, MARG\)\s+([\d.]+) us", text)
    ahrs = re.search(r"ahrs Madgwick\.updateMARG x 3[^\d]*([\d.]+) us", text)
    if not ours:
        return [("estimator update µs (bench_estimator_speed.py)", "n/a", "", "", "≤ 25 µs", "n/a")]
    a = float(ours.group(1))
    b = float(ahrs.group(1)) if ahrs else None
    return [("`LimbEstimator.update`, 3 sensors, µs (bench_estimator_speed.py)", f"{a:.1f} µs",
             f"{_f(b, '{:.0f}')} µs (ahrs × 3)", _ratio(b, a, "{:.1f}× (peer/limbd)"), "≤ 25 µs", _met(a <= 25))]


def rows_accuracy(_d: Any, text: str) -> list[Row]:
    out: list[Row] = []
    for scen in ("straight", "mixed"):
        o = re.search(rf"^{scen}\s+ours\s+(\d+)/(\d+)\S*\s+([+-][\d.]+)", text, re.M)
        p = re.search(rf"^{scen}\s+paper\s+(\d+)/(\d+)\S*\s+([+-][\d.]+)", text, re.M)
        if o:
            peer = f"{p.group(3)} % (paper's ZUPT baseline)" if p else "n/a"
            out.append((f"distance error, synthetic `{scen}` (bench_accuracy.py)",
                        f"{o.group(3)} % ({o.group(1)}/{o.group(2)} strides)", peer, "", "—", "n/a"))
    g_o = re.search(r"^\s+ours\s+strides (\d+)/(\d+)\s+MAE ([\d.]+) cm", text, re.M)
    g_p = re.search(r"^\s+paper\s+strides (\d+)/(\d+)\s+MAE ([\d.]+) cm", text, re.M)
    if g_o:
        out.append(("stride length MAE, gaitmap real data (bench_accuracy.py)", f"{g_o.group(3)} cm",
                    f"{g_p.group(3)} cm (paper baseline); gaitmap RTS-Kalman 4.2 cm" if g_p else "n/a",
                    _ratio(float(g_o.group(3)), float(g_p.group(3)) if g_p else None), "—", "n/a"))
    return out or [("accuracy (bench_accuracy.py)", "n/a", "", "", "—", "n/a")]


ROWS: dict[str, Callable[[Any, str], list[Row]]] = {
    "pipeline": rows_pipeline, "process": rows_process, "latency": rows_latency, "resources": rows_resources,
    "decode": rows_decode, "estimator": rows_estimator, "accuracy": rows_accuracy,
}


def table(rows: list[Row]) -> str:
    head = "| metric | limbd | peer (same run) | ratio | target | met? |\n|---|---|---|---|---|---|\n"
    return head + "".join("| " + " | ".join(r) + " |\n" for r in rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short version (a few minutes)")
    ap.add_argument("--only", default="", help=f"comma-separated subset of {','.join(SCRIPTS)}")
    ap.add_argument("--md", metavar="OUT.md", help="also write the table here")
    ap.add_argument("--keep", metavar="DIR", help="keep every bench's JSON and output in DIR")
    args = ap.parse_args(argv)
    plan = QUICK if args.quick else FULL
    names = [n for n in (args.only.split(",") if args.only else SCRIPTS) if n]
    unknown = [n for n in names if n not in SCRIPTS]
    if unknown:
        ap.error(f"unknown bench {', '.join(unknown)}; choose from {', '.join(SCRIPTS)}")
    header = machine_line()
    print(header + "\n", flush=True)
    rows: list[Row] = []
    t_all = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="limbd-run-all-") as t:
        tmp = Path(args.keep) if args.keep else Path(t)
        tmp.mkdir(parents=True, exist_ok=True)
        for name in names:
            if not (BENCH_DIR / SCRIPTS[name]).exists():
                print(f"== {SCRIPTS[name]}: not present, skipped\n")
                continue
            data, text, _dt = run_bench(name, plan[name], tmp)
            (tmp / f"{name}.txt").write_text(text)
            rows += ROWS[name](data, text)
    md = table(rows)
    cmd = "python bench/run_all.py" + (" --quick" if args.quick else "")
    foot = (f"\n`{cmd}` — {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
            f"{time.monotonic() - t_all:.0f} s; at start: {header}\n")
    print(md + foot)
    if args.md:
        Path(args.md).write_text(md + foot)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
