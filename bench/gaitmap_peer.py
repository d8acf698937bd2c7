"""gaitmap's RtsKalman on one walk's samples, timed after its numba JIT warm-up: the peer of
``bench_process.py --gaitmap-python``.

    VENV/bin/python bench/gaitmap_peer.py SAMPLES.npz [--runs 3]
    VENV/bin/python bench/gaitmap_peer.py SAMPLES.npz --serve   # one run per line read from stdin

Why a file of its own: gaitmap 2.6.0 pins numpy < 2.1, so it lives in a venv of its own (``pip
install -e '.[bench]'`` there), and this script imports nothing of limbd: it runs in that venv,
as a subprocess of the bench. ``SAMPLES.npz`` holds ``acc`` (N, 3) m/s², ``gyr`` (N, 3) rad/s and
``rate`` (Hz), exactly the samples limbd's decoder read from the ``.mtb`` that ``limbd process``
is timed on. The filter is ``bench_realdata.run_gaitmap`` (RtsKalman, its ZUPTs → strides), the
one the accuracy tables use. Prints one JSON line: import and first (JIT) run in CPU s, then the
steady runs in wall s (``run_s``, as ``limbd process``'s ``processing_s``) and CPU s (``run_cpu_s``).
``--serve``: after the warm-up, one JSON line (the start-up figures), then one timed run and its
JSON line for every line read from stdin, until EOF: the bench interleaves the peer's runs with
limbd's, so that a slow spell of this VM falls on both alike.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("samples", type=Path)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--serve", action="store_true", help="one run per line on stdin (after the warm-up)")
    args = ap.parse_args(argv)
    t0, c0 = time.perf_counter(), time.process_time()
    import gaitmap.trajectory_reconstruction  # noqa: F401 - its import is part of the peer's start-up
    import numpy as np
    from bench_realdata import run_gaitmap

    import_s = time.process_time() - c0
    data = np.load(args.samples)
    acc, gyr, rate = data["acc"], data["gyr"], float(data["rate"])
    c1 = time.process_time()
    first = run_gaitmap(acc, gyr, rate)  # compiles the numba kernels
    jit_s = time.process_time() - c1
    if args.serve:
        print(json.dumps({"import_s": round(import_s, 3), "first_run_s": round(jit_s, 3),
                          "strides_first": len(first["strides"]), "samples": len(acc), "rate_hz": rate}), flush=True)
        for _line in sys.stdin:
            w, c = time.perf_counter(), time.process_time()
            res = run_gaitmap(acc, gyr, rate)
            wall, cpu = time.perf_counter() - w, time.process_time() - c
            print(json.dumps({"run_s": round(wall, 4), "run_cpu_s": round(cpu, 4), "strides": len(res["strides"])}),
                  flush=True)
        return 0
    steady, steady_cpu = [], []
    for _ in range(max(1, args.runs)):
        w, c = time.perf_counter(), time.process_time()
        res = run_gaitmap(acc, gyr, rate)
        steady.append(time.perf_counter() - w)
        steady_cpu.append(time.process_time() - c)
    print(json.dumps({"import_s": round(import_s, 3), "first_run_s": round(jit_s, 3),
                      "run_s": round(statistics.median(steady), 4), "runs_s": [round(x, 4) for x in steady],
                      "run_cpu_s": round(statistics.median(steady_cpu), 4),
                      "strides": len(res["strides"]), "strides_first": len(first["strides"]),
                      "samples": len(acc), "rate_hz": rate, "wall_s": round(time.perf_counter() - t0, 2)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
