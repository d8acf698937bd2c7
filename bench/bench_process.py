"""``limbd process`` on a 10-minute 3-sensor session, as a multiple of real time, beside a peer.

    python bench/bench_process.py [--seconds 600] [--runs 3] [--json OUT.json]
    python bench/bench_process.py --gaitmap-python VENV/bin/python [--trial g42] [--runs 3]

Input: one continuous synthetic walk of ≥ ``--seconds`` (rectangle laps, stops, speed changes;
``_common.long_plan``) written as a 3-MTx calibrated-float ``.mtb`` (cached in the temp dir:
synthesising 10 minutes takes a while). Measured, median of ``--runs``:

* **subprocess**: ``python -m limbd process FILE --summary S.json`` — from spawn to exit, so
  interpreter start-up and imports are in it. Both its wall time (what a user waits for) and
  its CPU time (user + sys from ``wait4``: the "one core" figure, which stays meaningful when
  the shared machine is overloaded and wall time is not). Real-time factor = session duration /
  time. Also the summary's own ``processing_s`` (the processing loop alone, wall).
* the same **with ``--out OUT.mcap``** (poses, /tf, /leg/scene, strides, IMU written to MCAP).
* **in-process**: ``limbd.commands.process.process_file`` (no start-up), without and with ``out``.

Peer (same run): ahrs ``Madgwick.updateMARG`` × 3 over a slice of the same session's samples
(pre-decoded numpy rows: orientation only, no decoding, no position, no output). Its real-time
factor is 1 / (CPU seconds per sample × 100 Hz). Target: limbd ≥ 300× real time (subprocess,
CPU time), with ``--out`` (issue 15) and without.

``--gaitmap-python PY`` (issue 25): instead, one real foot walk of ``real_foot_walks`` (``--trial``,
converted by ``realdata.py`` into a 200 Hz one-MTx stream, foot-only config as in
``bench_realdata.py``): ``limbd process --out`` and its processing loop (the summary's
``processing_s``: read, estimate, write, close) beside gaitmap's RtsKalman on exactly the samples
limbd's decoder reads from that stream, run by ``gaitmap_peer.py`` in the venv of ``PY`` (gaitmap
pins numpy < 2.1) and timed after its numba JIT warm-up; then ``--runs`` rounds, each one run of
the peer (asked of the same peer process) and one ``limbd process`` of each build, back to back.
Both are wall times of the loop alone. The ratio is the peer's time over limbd's loop: ≥ 1.0×
means limbd's loop is at least as fast. limbd runs twice per round, alternated: as ``pip install .``
installs it (the hot path compiled by mypyc: ``setup.py``; the wheel is built once from this
checkout, ``_common.compiled_limbd``) and as the checkout's pure Python (``--pure-only``: that one
alone). The compiled figure is the headline: it is what a user runs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (
    REPO,
    compiled_limbd,
    machine_info,
    machine_line,
    median,
    timed_subprocess,
    write_json,
    write_long_mtb,
)

from limbd.host.blas_threads import use_one_blas_thread

# the in-process runs get the one-thread BLAS pool the CLI gives itself (limbd.host.blas_threads):
# process_time() counts every thread, and a spinning OpenBLAS worker is no part of limbd's cost
use_one_blas_thread()

TARGET_RT = 300.0
OUT_OVERHEAD_GOAL = 0.20  # what --out may add over the same run without it (CPU)


def cache_dir() -> Path:
    d = Path(tempfile.gettempdir()) / "limbd-bench"
    d.mkdir(exist_ok=True)
    return d


def run_subprocess(src: Path, out: Path | None, work: Path) -> tuple[float, float, dict[str, Any]]:
    """(wall s, CPU s (user+sys, from wait4), summary) of one ``python -m limbd process``."""
    summary = work / "summary.json"
    cmd = [sys.executable, "-m", "limbd", "process", str(src), "--summary", str(summary)]
    if out is not None:
        cmd += ["--out", str(out)]
    wall, cpu = timed_subprocess(cmd, work, "bench_process")
    return wall, cpu, json.loads(summary.read_text())


def run_inprocess(src: Path, out: Path | None) -> tuple[float, float]:
    """(wall s, CPU s of this process) of one ``process_file``."""
    from limbd.commands.process import process_file
    from limbd.config import Config

    t0, c0 = time.perf_counter(), time.process_time()
    process_file(src, Config(), out=str(out) if out else None)
    return time.perf_counter() - t0, time.process_time() - c0


def ahrs_rt_factor(src: Path, n: int) -> tuple[float, float]:
    """(µs per sample, real-time factor) of ahrs Madgwick × 3 on ``n`` samples of the session."""
    import numpy as np
    from ahrs.filters import Madgwick

    from limbd.xbus.frame import Frame, FrameReader
    from limbd.xbus.stream import Sample, XbusStream

    reader, stream = FrameReader(), XbusStream()
    rows: list[dict[int, Any]] = []
    with open(src, "rb") as f:
        data = f.read(115 * (n + 2000) + 4096)  # enough frames for n samples after the standstill
    for fr in reader.feed(data):
        if isinstance(fr, Frame):
            for ev in stream.feed(fr):
                if isinstance(ev, Sample):
                    rows.append(ev.sensors)
    rows = rows[700 : 700 + n]  # past the initial standstill, as limbd is timed on the whole walk
    arr = {b: (np.array([r[b].acc for r in rows]), np.array([r[b].gyr for r in rows]),
               np.array([r[b].mag for r in rows])) for b in (1, 2, 3)}
    f = Madgwick(frequency=100.0, gain=0.041)
    q = {b: np.array([1.0, 0.0, 0.0, 0.0]) for b in arr}
    upd = f.updateMARG
    m = len(rows)
    t0 = time.thread_time()
    for i in range(m):
        for b, (acc, gyr, mag) in arr.items():
            q[b] = upd(q[b], gyr[i], acc[i], mag[i])
    us = (time.thread_time() - t0) / m * 1e6
    return us, 1e6 / (us * 100.0)


def run(seconds: float = 600.0, runs: int = 3, ahrs_samples: int = 3000) -> dict[str, Any]:
    print(machine_line())
    src = cache_dir() / f"session_{int(seconds)}s.mtb"
    t0 = time.perf_counter()
    meta = write_long_mtb(src, seconds)
    print(f"input: {src} ({meta['duration_s']:.0f} s, {meta['frames']} MTData frames x 3 sensors, "
          f"{meta['bytes'] / 1e6:.1f} MB, {meta['strides']} true strides; ready in {time.perf_counter() - t0:.1f} s)")
    duration = float(meta["duration_s"])
    keys = ("sub", "sub_out", "inproc", "inproc_out")
    wall: dict[str, list[float]] = {k: [] for k in keys}
    cpu: dict[str, list[float]] = {k: [] for k in keys}
    loop_s: list[float] = []
    ahrs: list[float] = []
    last: dict[str, Any] = {}
    out_size = 0
    with tempfile.TemporaryDirectory(prefix="limbd-bench-process-") as tmp:
        work = Path(tmp)
        for i in range(runs):  # interleaved: a burst of load on the shared machine hits every variant
            for k in keys:
                out = work / f"{k}{i}.mcap" if k.endswith("_out") else None
                if k.startswith("sub"):
                    w, c, s = run_subprocess(src, out, work)
                    if out is None:
                        loop_s.append(float(s["processing_s"]))
                        last = s
                else:
                    w, c = run_inprocess(src, out)
                wall[k].append(w)
                cpu[k].append(c)
                if out is not None:
                    out_size = out.stat().st_size
                    out.unlink()
            ahrs.append(ahrs_rt_factor(src, ahrs_samples)[0])
            print(f"  run {i + 1}/{runs}: " + ", ".join(f"{k} {wall[k][-1]:.2f} s wall / {cpu[k][-1]:.2f} s cpu"
                                                         for k in keys) + f", ahrs {ahrs[-1]:.0f} us/sample",
                  flush=True)
    rt_wall = {k: duration / median(v) for k, v in wall.items()}
    rt_cpu = {k: duration / median(v) for k, v in cpu.items()}
    rt_loop = duration / median(loop_s)
    ahrs_us = median(ahrs)
    ahrs_rt = 1e6 / (ahrs_us * 100.0)
    print(f"session {duration:.0f} s: {last['samples']} samples, {last['poses']} poses, {last['n_strides']} strides "
          f"({meta['strides']} true), {last['distance_m']:.1f} m; median of {runs} runs")
    print(f"  {'':<46s} {'wall s':>7s} {'x real time':>11s} {'cpu s':>7s} {'x real time':>11s} {'/ peer':>7s}")
    labels = {
        "sub": "python -m limbd process FILE --summary S",
        "sub_out": "  ... --out OUT.mcap",
        "inproc": "process_file() in-process",
        "inproc_out": "  ... out=OUT.mcap",
    }
    for k in keys:
        print(f"  {labels[k]:<46s} {median(wall[k]):7.2f} {rt_wall[k]:10.1f}x {median(cpu[k]):7.2f} "
              f"{rt_cpu[k]:10.1f}x {rt_cpu[k] / ahrs_rt:6.2f}x")
    print(f"  {'  subprocess processing loop (summary)':<46s} {median(loop_s):7.2f} {rt_loop:10.1f}x")
    print(f"  {'peer: ahrs Madgwick.updateMARG x 3 only':<46s} {'':>7s} {'':>11s} {ahrs_us * 1e-4 * duration:7.2f} "
          f"{ahrs_rt:10.1f}x  ({ahrs_us:.0f} us/sample cpu, {ahrs_samples} samples, extrapolated)")
    met = rt_cpu["sub"] >= TARGET_RT
    met_out = rt_cpu["sub_out"] >= TARGET_RT
    print(f"  target >= {TARGET_RT:g}x real time (subprocess, cpu): with --out (issue 15) "
          f"{'met' if met_out else 'MISSED'} ({rt_cpu['sub_out']:.0f}x; wall {rt_wall['sub_out']:.0f}x), "
          f"without {'met' if met else 'MISSED'} ({rt_cpu['sub']:.0f}x; wall {rt_wall['sub']:.0f}x); "
          f"--out file {out_size / 1e6:.1f} MB")
    adds = {k: median(cpu[f"{k}_out"]) / median(cpu[k]) - 1.0 for k in ("sub", "inproc")}
    print(f"  writing (--out) adds {adds['sub'] * 100:.0f} % CPU over no --out (subprocess), "
          f"{adds['inproc'] * 100:.0f} % in-process (goal <= {OUT_OVERHEAD_GOAL * 100:g} %)")
    return {
        "bench": "process",
        "machine": machine_info(),
        "session_s": duration,
        "frames": meta["frames"],
        "strides": last["n_strides"],
        "rt_cpu": {k: round(v, 1) for k, v in rt_cpu.items()},
        "rt_wall": {k: round(v, 1) for k, v in rt_wall.items()},
        "rt_subprocess_loop_wall": round(rt_loop, 1),
        "ahrs_us_per_sample": round(ahrs_us, 1),
        "rt_ahrs_peer": round(ahrs_rt, 1),
        "target_rt": TARGET_RT,
        "met": met,
        "met_with_out": met_out,
        "out_mb": round(out_size / 1e6, 2),
        "out_adds_cpu": {k: round(v, 3) for k, v in adds.items()},
        "runs": {"wall_s": wall, "cpu_s": cpu, "loop_s": loop_s, "ahrs_us": ahrs},
    }


def real_walk_vs_gaitmap(gaitmap_python: str, trial: str, runs: int, compiled: bool = True) -> dict[str, Any]:
    """limbd's processing loop against gaitmap's RtsKalman on one real walk, same samples, same run:
    limbd compiled (``pip install .``) and pure Python (the checkout), unless ``compiled=False``."""
    import bench_realdata
    import numpy as np
    import realdata

    print(machine_line())
    mtb, _tr = bench_realdata.stream_for(bench_realdata.DEFAULT_DATASET, trial, cache_dir())
    rate, acc, gyr = realdata.decode_stream(mtb.read_bytes())
    duration = len(acc) / rate
    # limbd as `pip install .` installs it (compiled hot path) and the checkout (pure Python)
    trees = {"compiled": compiled_limbd(cache_dir()), "pure Python": REPO} if compiled else {"pure Python": REPO}
    loops: dict[str, list[float]] = {k: [] for k in trees}
    cpus: dict[str, list[float]] = {k: [] for k in trees}
    with tempfile.TemporaryDirectory(prefix="limbd-bench-process-real-") as tmp:
        work = Path(tmp)
        cfg = work / "foot.toml"
        cfg.write_text(bench_realdata.foot_config(None))
        np.savez(work / "samples.npz", acc=acc, gyr=gyr, rate=rate)
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        env.pop("PYTHONPATH", None)  # the peer's venv has gaitmap; it imports nothing of limbd
        # one peer process (its JIT warm-up, ~25 s of CPU, once), asked for one run per round, so
        # that each round times the peer and both limbd builds back to back: this VM has slow
        # spells (the same run 0.25 s or 0.45 s) that would otherwise fall on one side only
        peer_proc = subprocess.Popen([gaitmap_python, str(Path(__file__).with_name("gaitmap_peer.py")),
                                      str(work / "samples.npz"), "--serve"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env)
        assert peer_proc.stdin is not None and peer_proc.stdout is not None
        ready = peer_proc.stdout.readline()
        if not ready:
            raise SystemExit("bench_process: gaitmap_peer.py failed before its first run")
        peer = json.loads(ready)
        peer_runs: list[float] = []
        for _ in range(runs):
            peer_proc.stdin.write("run\n")
            peer_proc.stdin.flush()
            peer_runs.append(float(json.loads(peer_proc.stdout.readline())["run_s"]))
            for name, tree in trees.items():
                summary = work / "s.json"
                _wall, cpu = timed_subprocess([sys.executable, "-m", "limbd", "process", str(mtb), "--config",
                                               str(cfg), "--out", str(work / "o.mcap"), "--summary", str(summary)],
                                              work, "bench_process", pythonpath=tree)
                loops[name].append(float(json.loads(summary.read_text())["processing_s"]))
                cpus[name].append(cpu)
        peer_proc.stdin.close()
        peer_proc.wait(timeout=60)
    peer_s = median(peer_runs)
    print(f"{trial}: {len(acc)} samples at {rate:g} Hz ({duration:.1f} s); median of {runs} runs")
    result: dict[str, Any] = {"bench": "process_vs_gaitmap", "machine": machine_info(), "trial": trial,
                              "samples": len(acc), "rate_hz": rate, "gaitmap_run_s": peer_s,
                              "gaitmap_runs_s": peer_runs, "gaitmap": peer, "limbd": {}}
    # medians decide; the best of the runs is printed beside them
    for name in trees:
        loop_s = median(loops[name])
        print(f"  limbd process --out, {name + ',':12} processing loop (summary processing_s)  {loop_s:7.3f} s  "
              f"{duration / loop_s:6.1f}x real time (best {min(loops[name]):.3f} s); whole process "
              f"{median(cpus[name]):.2f} s CPU")
        result["limbd"][name] = {"loop_s": loop_s, "loops_s": loops[name], "process_cpu_s": median(cpus[name]),
                                 "ratio": round(peer_s / loop_s, 3),
                                 "ratio_best": round(min(peer_runs) / min(loops[name]), 3)}
    print(f"  gaitmap RtsKalman (after its JIT warm-up), same samples                   {peer_s:7.3f} s  "
          f"{duration / peer_s:6.1f}x real time (best {min(peer_runs):.3f} s); import {peer['import_s']:.1f} s + "
          f"first run {peer['first_run_s']:.1f} s CPU")
    for name, r in result["limbd"].items():
        verdict = "met" if r["ratio"] >= 1.0 else "MISSED"
        print(f"  limbd's loop ({name}) at {r['ratio']:.2f}x the peer's speed (best against best: "
              f"{r['ratio_best']:.2f}x; target >= 1.0x: {verdict})")
    headline = result["limbd"]["compiled" if compiled else "pure Python"]
    result.update(ratio=headline["ratio"], met=headline["ratio"] >= 1.0)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="session length (default 10 minutes)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--ahrs-samples", type=int, default=3000)
    ap.add_argument("--gaitmap-python", metavar="PY",
                    help="the python of a venv with the bench extra: time limbd against gaitmap on a real walk")
    ap.add_argument("--trial", default="g42", help="the real_foot_walks trial of --gaitmap-python")
    ap.add_argument("--pure-only", action="store_true",
                    help="with --gaitmap-python: only the checkout's pure Python, not the compiled build too")
    ap.add_argument("--json", metavar="OUT.json")
    args = ap.parse_args(argv)
    if args.gaitmap_python:
        write_json(args.json, real_walk_vs_gaitmap(args.gaitmap_python, args.trial, args.runs, not args.pure_only))
        return 0
    write_json(args.json, run(args.seconds, args.runs, args.ahrs_samples))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
