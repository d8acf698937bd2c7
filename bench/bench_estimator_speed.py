"""Speed benchmark: one 3-sensor ``LimbEstimator.update`` vs ``ahrs`` Madgwick × 3 in the same run.

    python bench/bench_estimator_speed.py [--seconds 60] [--runs 5] [--builds]

Times are this thread's CPU time (``time.thread_time``): "on one core" even when the shared
machine is overloaded and wall-clock time is not. Input: the synthetic ``mixed`` walk
(thigh, shank, foot with magnetometers, 100 Hz), converted to
``ImuReading`` tuples beforehand so only the estimator is timed. Reported: median over ``--runs``
of the mean µs per update, for (a) ``update()`` alone, (b) ``update()`` + ``to_message()`` (what
the daemon does per sample), (c) ``ahrs.filters.Madgwick.updateMARG`` on the same three sensors
(numpy rows, the way ahrs is meant to be called), and the ratio. Target: (a) ≤ 25 µs on one core.

``--builds``: the same, once for each build of limbd in turn, each in a process of its own: as
``pip install .`` installs it (the hot path compiled: ``setup.py``; the wheel built once from this
checkout, ``_common.compiled_limbd``) and the checkout's pure Python.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from limbd.estimator.config import EstimatorConfig
from limbd.estimator.limb import LimbEstimator
from limbd.estimator.types import ImuReading

SEGS = ("thigh", "shank", "foot")


def _data(seconds: float):
    from limbd.sim.gait import generate

    rec = generate("mixed", rate_hz=100.0)
    n = min(rec.n, int(seconds * rec.rate_hz))
    rows = [
        {
            s: ImuReading(tuple(rec.acc[s][i].tolist()), tuple(rec.gyr[s][i].tolist()), tuple(rec.mag[s][i].tolist()))
            for s in SEGS
        }
        for i in range(n)
    ]
    return rec, rows


def time_ours(rec, rows, to_message: bool) -> float:
    est = LimbEstimator(EstimatorConfig(), SEGS, rec.rate_hz)
    t = rec.t.tolist()
    # warm up through the alignment standstill and the joint-centre calibration, first solve and
    # refinement (timed separately below), so that steady-state tracking is what gets timed
    k = 0
    while (est.state == "aligning" or not est.calibration or est._chain.jbuf is not None) and k < len(rows) // 2:
        est.update(t[k], rows[k])
        k += 1
    upd = est.update
    t0 = time.thread_time()
    if to_message:
        for i in range(k, len(rows)):
            u = upd(t[i], rows[i])
            u.pose.to_message()
    else:
        for i in range(k, len(rows)):
            upd(t[i], rows[i])
    return (time.thread_time() - t0) / (len(rows) - k) * 1e6


def time_calibration(rec, rows) -> float:
    """The one-off joint-centre solve (numpy least squares over the buffered walk), ms."""
    est = LimbEstimator(EstimatorConfig(), SEGS, rec.rate_hz)
    t = rec.t.tolist()
    k = 0
    while est._chain.jbuf is not None and est._chain.jbuf.n < est._chain.jbuf.need - 1 and k < len(rows) - 1:
        est.update(t[k], rows[k])
        k += 1
    t0 = time.thread_time()
    est.update(t[k], rows[k])
    return (time.thread_time() - t0) * 1e3


def time_ahrs(rec, n: int) -> float:
    from ahrs.filters import Madgwick

    f = Madgwick(frequency=rec.rate_hz, gain=0.041)
    acc = {s: rec.acc[s][:n] for s in SEGS}
    gyr = {s: rec.gyr[s][:n] for s in SEGS}
    mag = {s: rec.mag[s][:n] for s in SEGS}
    q = {s: np.array([1.0, 0.0, 0.0, 0.0]) for s in SEGS}
    t0 = time.thread_time()
    for i in range(n):
        for s in SEGS:
            q[s] = f.updateMARG(q[s], gyr[s][i], acc[s][i], mag[s][i])
    return (time.thread_time() - t0) / n * 1e6


def both_builds(argv: list[str]) -> int:
    """This bench again in a subprocess per build (compiled, then pure Python), same arguments."""
    import subprocess
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import REPO, compiled_limbd
    from bench_process import cache_dir

    for name, tree in (("compiled", compiled_limbd(cache_dir())), ("pure Python", REPO)):
        print(f"limbd {name} ({tree}):", flush=True)
        env = {**os.environ, "PYTHONPATH": str(tree)}
        r = subprocess.run([sys.executable, __file__, *argv], env=env, cwd=str(tree))
        if r.returncode:
            return r.returncode
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="length of walk to time (s at 100 Hz)")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--builds", action="store_true", help="compiled and pure Python, one after the other")
    args = ap.parse_args(argv)
    if args.builds:
        return both_builds([a for a in (sys.argv[1:] if argv is None else argv) if a != "--builds"])
    rec, rows = _data(args.seconds)
    n_ahrs = min(len(rows), 1500)
    a, b, c = [], [], []
    for _ in range(args.runs):
        a.append(time_ours(rec, rows, False))
        b.append(time_ours(rec, rows, True))
        c.append(time_ahrs(rec, n_ahrs))
    ma, mb, mc = statistics.median(a), statistics.median(b), statistics.median(c)
    print(f"python {sys.version.split()[0]}, {len(rows)} samples x 3 sensors, median of {args.runs} runs")
    print(f"  LimbEstimator.update (3 sensors, MARG)         {ma:7.1f} us/update   (target <= 25)")
    print(f"  LimbEstimator.update + LimbPose.to_message     {mb:7.1f} us/update")
    print(f"  ahrs Madgwick.updateMARG x 3 (orientation only) {mc:7.1f} us/update")
    print(f"  ratio ahrs x3 / ours                            {mc / ma:7.1f} x")
    print(f"  runs (us): ours {[round(x, 1) for x in a]}  ahrs {[round(x, 1) for x in c]}")
    print(f"  joint-centre solve (after 1.5 s of walking, again after 6 s): {time_calibration(rec, rows):.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
