"""``limbd report`` time per hour of recording, beside ``limbd info`` and ``limbd process`` on the same files.

    python bench/bench_report.py [--seconds 3600] [--runs 3] [--json OUT.json]

Input: one continuous synthetic 3-sensor walk of ≥ ``--seconds`` (``_common.long_plan``: rectangle
laps, stops, speed changes) as an ``.mtb``, and the recording a daemon would have made of it (the
pipeline into an ``McapRecorder`` flushing every second, as the daemon's: raw frames, poses,
strides, IMU, /tf, /leg/scene; ``limbd process --out`` is not used for it because it queues the
whole session in memory until the end). Both are cached in the temp dir (synthesising an hour
takes minutes). Measured, median of ``--runs``,
each a subprocess from spawn to exit (start-up and imports included), wall and CPU (user + sys
from ``wait4``):

* ``limbd report REC.mcap --csv --json`` — the usual case: the recorded results are read back
  (``limbd.sinks.mcap_scan``), nothing re-processed;
* ``limbd report FILE.mtb`` — the estimator runs inside the report (as ``limbd process``);
* peers in the same run: ``limbd info REC.mcap`` (the one-screen summary, a full linear read of
  the same file) and ``limbd process FILE.mtb --summary`` (the estimator alone).

Printed: seconds per hour of recording (= time × 3600 / session duration) for each, and the
report's time as a ratio of its peer's.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_info, machine_line, median, timed_subprocess, write_json, write_long_mtb


def cache_dir() -> Path:
    d = Path(tempfile.gettempdir()) / "limbd-bench"
    d.mkdir(exist_ok=True)
    return d


def timed(cmd: list[str], work: Path) -> tuple[float, float]:
    """(wall s, CPU s of the child) of one subprocess; exits on failure."""
    return timed_subprocess(cmd, work, "bench_report")


def record(src: Path, out: Path) -> None:
    """``src`` (.mtb) through the pipeline into one MCAP at ``out``, recorded as the daemon does."""
    import json

    from limbd.config import Config
    from limbd.outputs import RecorderSink
    from limbd.pipeline import Pipeline
    from limbd.sinks.mcap_recorder import McapRecorder

    tmp = out.parent / f".{out.name}.tmp"
    tmp.mkdir(exist_ok=True)
    config = Config()
    rec = McapRecorder(tmp, {"config": {"json": json.dumps(config.to_dict())}}, rotate_bytes=1 << 62,
                       rotate_s=1e12, flush_s=1.0, fsync_s=3600.0)
    pipeline = Pipeline(config, RecorderSink(rec, live=False, imu=True), publish_imu=True)
    with open(src, "rb") as f:
        while chunk := f.read(1 << 16):
            pipeline.feed(chunk)
    pipeline.finish()
    rec.close()
    os.replace(rec.files[-1], out)
    for leftover in tmp.iterdir():
        leftover.unlink()
    tmp.rmdir()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=3600.0, help="session length to synthesise (default 3600)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", metavar="OUT.json")
    ap.add_argument("--skip-mtb", action="store_true", help="only the recording's cases (report, info)")
    args = ap.parse_args(argv)
    print(machine_line())
    src = cache_dir() / f"session_{int(args.seconds)}s.mtb"
    meta = write_long_mtb(src, args.seconds)
    rec = cache_dir() / f"session_{int(args.seconds)}s.mcap"
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if not rec.exists() or rec.stat().st_mtime < src.stat().st_mtime:
            record(src, rec)
        dur = float(meta["duration_s"])
        per_h = 3600.0 / dur
        cases: dict[str, list[str]] = {
            "report_mcap": [py, "-m", "limbd", "report", str(rec), "--out", str(work / "r.html"), "--csv",
                            str(work / "r.csv"), "--json", str(work / "r.json")],
            "info_mcap": [py, "-m", "limbd", "info", str(rec), "--json"],
        }
        if not args.skip_mtb:
            cases["report_mtb"] = [py, "-m", "limbd", "report", str(src), "--out", str(work / "m.html")]
            cases["process_mtb"] = [py, "-m", "limbd", "process", str(src), "--summary", str(work / "p.json")]
        results: dict[str, Any] = {}
        for name, cmd in cases.items():
            walls, cpus = [], []
            for _ in range(args.runs):
                w, c = timed(cmd, work)
                walls.append(w)
                cpus.append(c)
            results[name] = {"wall_s": median(walls), "cpu_s": median(cpus),
                             "wall_s_per_hour": median(walls) * per_h, "cpu_s_per_hour": median(cpus) * per_h}
        html_mb = (work / "r.html").stat().st_size / 1e6
    print(f"session: {dur / 60:.1f} min synthetic 3-sensor walk, {meta['strides']} strides; "
          f"recording {rec.stat().st_size / 1e6:.1f} MB; report page {html_mb:.2f} MB")
    print(f"{'':28s}{'wall s':>9s}{'CPU s':>9s}{'wall s/h':>10s}{'CPU s/h':>9s}")
    for name, r in results.items():
        print(f"{name:28s}{r['wall_s']:9.2f}{r['cpu_s']:9.2f}{r['wall_s_per_hour']:10.1f}{r['cpu_s_per_hour']:9.1f}")
    ratio_mcap = results["report_mcap"]["cpu_s"] / results["info_mcap"]["cpu_s"]
    print(f"report of the recording: {results['report_mcap']['cpu_s_per_hour']:.1f} CPU s per hour of recording "
          f"({ratio_mcap:.2f}x limbd info of the same file)")
    ratio_mtb = None
    if "report_mtb" in results:
        ratio_mtb = results["report_mtb"]["cpu_s"] / results["process_mtb"]["cpu_s"]
        print(f"report of the .mtb:      {results['report_mtb']['cpu_s_per_hour']:.1f} CPU s per hour "
              f"({ratio_mtb:.2f}x limbd process of the same file)")
    write_json(args.json, {"bench": "report", "machine": machine_info(), "duration_s": dur, "results": results,
                           "ratio_report_mcap_vs_info": ratio_mcap, "ratio_report_mtb_vs_process": ratio_mtb})
    return 0


if __name__ == "__main__":
    sys.exit(main())
