"""Per-frame cost of the whole limbd pipeline, beside ahrs Madgwick × 3 measured in the same process.

    python bench/bench_pipeline.py [--runs 5] [--seconds 65] [--profile] [--json OUT.json]

What is timed (µs of this thread's CPU time per 100 Hz frame — ``time.thread_time``, so the
figure is "on one core" even when the shared machine is overloaded and wall time is not — median
of ``--runs``, limbd and the peer interleaved): ``limbd.pipeline.Pipeline``
fed one MTData frame's bytes at a time, as the daemon's reader delivers them — FrameReader
decode + XbusStream (counter unwrap, gap check, MTData decode) + ImuReading + the 3-sensor
``LimbEstimator.update`` + ``LimbPose.to_message`` + JSON encoding of the pose, and, in the
"+ imu" variant, of the three ``limbd.ImuSample`` messages too (what ``limbd run`` publishes).
The sink does nothing, so Zenoh and MCAP are not in it (see bench_latency / bench_daemon_resources).

Input: ``limbd.sim.generate("mixed")`` (65 s walk with turns, a stop, speed changes and stairs)
encoded by ``limbd.sim.mtb`` as calibrated-float MTData. The initial alignment standstill (no
pose yet, cheaper) is fed untimed; only tracking frames are timed.

Peer: ``ahrs.filters.Madgwick.updateMARG`` once per sensor (× 3) on the same samples, numpy
rows pre-sliced (the way ahrs is meant to be called) — orientation only, no decoding, no
position, no encoding. The ratio ahrs/limbd says how our *whole* per-frame path compares to the
orientation filter alone of a widely used Python library.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import SEGMENTS, machine_info, machine_line, median, mtb_bytes, write_json

from limbd.config import Config
from limbd.pipeline import Pipeline, Sink


class _Count(Sink):
    """Counts what comes out (and keeps the payloads alive no longer than one call)."""

    def __init__(self) -> None:
        self.poses = 0
        self.imus = 0

    def pose(self, msg: dict[str, Any], payload: bytes) -> None:
        self.poses += 1

    def imu(self, segment: str, msg: dict[str, Any], payload: bytes) -> None:
        self.imus += 1


def _warm_pipeline(frames: list[bytes], publish_imu: bool) -> tuple[Pipeline, _Count, int]:
    """A pipeline fed through the alignment: returns it and the index of the first timed frame."""
    sink = _Count()
    p = Pipeline(Config(), sink, publish_imu=publish_imu)
    k = 0
    while p.last_pose is None and k < len(frames):
        p.feed(frames[k])
        k += 1
    if p.last_pose is None:
        raise SystemExit("bench_pipeline: the estimator never aligned on the input")
    return p, sink, k


def time_limbd(frames: list[bytes], publish_imu: bool) -> tuple[float, int]:
    """Mean µs per tracking frame for one pass; returns (µs, frames timed)."""
    p, sink, k = _warm_pipeline(frames, publish_imu)
    feed = p.feed
    todo = frames[k:]
    t0 = time.thread_time()
    for fr in todo:
        feed(fr)
    dt = time.thread_time() - t0
    assert sink.poses >= len(todo), (sink.poses, len(todo))
    return dt / len(todo) * 1e6, len(todo)


def time_ahrs(rec: Any, start: int, n: int) -> float:
    """Mean µs per sample of ahrs Madgwick.updateMARG × 3 (one filter state per sensor)."""
    import numpy as np
    from ahrs.filters import Madgwick

    f = Madgwick(frequency=rec.rate_hz, gain=0.041)
    stop = min(rec.n, start + n)
    acc = {s: rec.acc[s][start:stop] for s in SEGMENTS}
    gyr = {s: rec.gyr[s][start:stop] for s in SEGMENTS}
    mag = {s: rec.mag[s][start:stop] for s in SEGMENTS}
    q = {s: np.array([1.0, 0.0, 0.0, 0.0]) for s in SEGMENTS}
    m = stop - start
    upd = f.updateMARG
    t0 = time.thread_time()
    for i in range(m):
        for s in SEGMENTS:
            q[s] = upd(q[s], gyr[s][i], acc[s][i], mag[s][i])
    return (time.thread_time() - t0) / m * 1e6


def profile(frames: list[bytes], top: int = 25) -> str:
    """cProfile of one tracking pass (pose + imu): where the per-frame time goes."""
    p, _sink, k = _warm_pipeline(frames, True)
    prof = cProfile.Profile()
    prof.enable()
    for fr in frames[k:]:
        p.feed(fr)
    prof.disable()
    out = io.StringIO()
    pstats.Stats(prof, stream=out).sort_stats("tottime").print_stats(top)
    return out.getvalue()


def run(runs: int = 5, seconds: float = 65.0, ahrs_samples: int = 1500, do_profile: bool = False) -> dict[str, Any]:
    from limbd.sim.gait import generate

    rec = generate("mixed", rate_hz=100.0)
    frames = mtb_bytes(rec)[: 1 + int(seconds * rec.rate_hz)]
    # the Configuration must be fed first: glue it to the first MTData so every feed is one frame
    frames = [frames[0] + frames[1], *frames[2:]]
    print(machine_line())
    pose_only, with_imu, peer = [], [], []
    n_timed = 0
    for _ in range(runs):  # interleaved, so a burst of load hits all three alike
        us, n_timed = time_limbd(frames, publish_imu=False)
        pose_only.append(us)
        with_imu.append(time_limbd(frames, publish_imu=True)[0])
        peer.append(time_ahrs(rec, start=700, n=ahrs_samples))
    a, b, c = median(pose_only), median(with_imu), median(peer)
    print(f"input: generate('mixed') {len(frames)} frames (3 MTx calibrated float, 115 B), {n_timed} tracking frames "
          f"timed; ahrs on {ahrs_samples} samples; median of {runs} runs")
    print(f"  limbd pipeline, pose JSON         {a:7.1f} us/frame  ({a / 1e4:.2%} of a core at 100 Hz)")
    print(f"  limbd pipeline, pose + 3 imu JSON {b:7.1f} us/frame  ({b / 1e4:.2%} of a core at 100 Hz)")
    print(f"  ahrs Madgwick.updateMARG x 3      {c:7.1f} us/frame  (orientation only)")
    print(f"  ratio ahrs / limbd (pose+imu)     {c / b:7.2f} x   (> 1: the whole limbd path is cheaper)")
    print(f"  runs (us): pose {[round(x, 1) for x in pose_only]}  +imu {[round(x, 1) for x in with_imu]}  "
          f"ahrs {[round(x, 1) for x in peer]}")
    result = {
        "bench": "pipeline",
        "machine": machine_info(),
        "frames_timed": n_timed,
        "limbd_us_per_frame_pose": round(a, 2),
        "limbd_us_per_frame_pose_imu": round(b, 2),
        "ahrs_madgwick_x3_us_per_frame": round(c, 2),
        "ratio_ahrs_over_limbd": round(c / b, 3),
        "runs": {"pose": pose_only, "pose_imu": with_imu, "ahrs": peer},
    }
    if do_profile:
        text = profile(frames)
        print(text)
        result["profile"] = text
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=65.0, help="seconds of the mixed walk to feed (max 65)")
    ap.add_argument("--ahrs-samples", type=int, default=1500, help="samples timed for the ahrs peer per run")
    ap.add_argument("--profile", action="store_true", help="also print a cProfile of one pass")
    ap.add_argument("--json", metavar="OUT.json", help="write the figures here (run_all.py)")
    args = ap.parse_args(argv)
    write_json(args.json, run(args.runs, args.seconds, args.ahrs_samples, args.profile))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
