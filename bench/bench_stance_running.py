"""Running and fast walking: the stance detector's swing-relative path, cross-validated.

    python bench/bench_stance_running.py [DATASET_DIR] [--set KEY=VALUE ...]
                                         [--sweep RUN_RATIO=0,0.1,0.13 --sweep RUN_ENGAGE_G=5,6] [--jobs 2]

Why a separate bench: the swing-relative path's settings are named constants of
``limbd/estimator/stance.py`` (``RUN_*``), not ``[estimator]`` keys, so ``bench_realdata.py
--sweep`` cannot vary them. This runs the estimator in-process (``realdata_diag.run_est``: the same
samples ``limbd process`` reads) on the running and clean walking trials, with ``RUN_*`` constants
patched per combination (``--set acc_range=200`` etc. are ``[estimator]`` keys), and prints per
half (Vicon, gcp): valid stride count against the truth (mean |error| and trials within 10 %),
distance error, per-stride RMS, strides off > 15 cm, invalid strides. Cross-validation: the
combination chosen on one half (walking not worse than the first combination of the grid on that
half in exact counts and per-stride RMS + 0.1 cm; then the smallest running count error) is
reported on the other half, and the other way round. ``bench_realdata.py`` stays the number of record.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_realdata as br
import realdata
import realdata_diag as rd


def _job(args: tuple[str, str, list[str]]) -> tuple[str, dict[str, Any]]:
    dataset, name, sets = args
    import limbd.estimator.stance as stance

    est = []
    for kv in sets:
        k, _, v = kv.partition("=")
        if k.startswith("RUN_"):
            setattr(stance, k, float(v))
        else:
            est.append(kv)
    tr = realdata.load_trial(Path(dataset), name)
    sc = br.score(tr, rd.run_est(tr, rd.config_of(est)))
    sc["n_truth"] = len(tr.strides)
    return name, sc


def _summ(scores: list[dict[str, Any]]) -> dict[str, Any]:
    s = br.summarize(scores)
    s["within10"] = sum(abs(r["n"] - r["n_truth"]) <= 0.1 * r["n_truth"] for r in scores)
    s["count_err_pct"] = 100.0 * float(np.mean([abs(r["n"] - r["n_truth"]) / r["n_truth"] for r in scores]))
    return s


def _run_line(s: dict[str, Any]) -> str:
    return (
        f"count |err| {s['count_err_pct']:5.1f} % within 10 % {s['within10']:2d}/{s['trials']:<2d} "
        f"dist {s['mean_dist_err_pct']:+6.1f} % RMS {s['rms_cm']:4.1f} >15 {s['off15']:2d} inv {s['n_invalid']:3d}"
    )


def _clean_line(s: dict[str, Any]) -> str:
    return (
        f"dist {s['mean_dist_err_pct']:+.2f} % (SD {s['sd_dist_err_pct']:.2f}) |err| {s['mean_abs_dist_err_pct']:.2f} "
        f"bias/RMS {s['bias_cm']:+.1f}/{s['rms_cm']:.2f} >15 {s['off15']} exact {s['count_exact']} inv {s['n_invalid']}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dataset", type=Path, nargs="?", default=br.DEFAULT_DATASET)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2,...")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    if not (args.dataset / "vicon").is_dir():
        print(f"bench_stance_running: {args.dataset}: not a real_foot_walks folder (no vicon/)", file=sys.stderr)
        return 2
    keys = [s.partition("=")[0] for s in args.sweep]
    grids = [s.partition("=")[2].split(",") for s in args.sweep]
    running = sorted(realdata.CATEGORIES["running"])
    clean = sorted(realdata.CATEGORIES["clean"])
    res: dict[tuple[str, ...], dict[str, dict[str, Any]]] = {}
    with ProcessPoolExecutor(max(1, args.jobs)) as ex:
        for combo in itertools.product(*grids):
            sets = args.set + [f"{k}={v}" for k, v in zip(keys, combo, strict=True)]
            out = dict(ex.map(_job, [(str(args.dataset), n, sets) for n in running + clean]))
            r = {}
            for half, pre in (("vicon", "v"), ("gcp", "g"), ("all", "")):
                r[half + "_run"] = _summ([out[n] for n in running if n.startswith(pre)])
                r[half + "_clean"] = _summ([out[n] for n in clean if n.startswith(pre)])
            res[combo] = r
            label = " ".join(f"{k}={v}" for k, v in zip(keys, combo, strict=True)) or "defaults"
            print(f"{label}\n  running  {_run_line(r['all_run'])}\n  walking  {_clean_line(r['all_clean'])}")
            for half in ("vicon", "gcp"):
                print(f"    {half:5s} running {_run_line(r[half + '_run'])}")
            sys.stdout.flush()
    if len(res) < 2:
        return 0
    base = next(iter(res))

    def objective(c: tuple[str, ...], h: str) -> tuple:
        b, w = res[base][h + "_clean"], res[c][h + "_clean"]
        worse = w["count_exact"] < b["count_exact"] or w["rms_cm"] > b["rms_cm"] + 0.1
        return (worse, round(res[c][h + "_run"]["count_err_pct"], 1), w["rms_cm"])

    for train, test in (("vicon", "gcp"), ("gcp", "vicon")):
        best = min(res, key=lambda c, h=train: objective(c, h))
        r = res[best]
        print(
            f"chosen on {train}: {dict(zip(keys, best, strict=True))} -> on {test}: running "
            f"{_run_line(r[test + '_run'])}; walking {_clean_line(r[test + '_clean'])}  "
            f"(on {train}: running count |err| {r[train + '_run']['count_err_pct']:.1f} %)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
