"""What a flexed start-up posture costs: the knee angles before and after the joint calibration.

    python bench/bench_posture.py [--seeds 0,1]

The estimator defines each segment's anatomical frame at the alignment standstill as upright
(legs straight, as in an N-pose): a subject who starts with a flexed knee gets provisional knee
angles off by that flexion until the joint centres are located from the motion (``joint_calib_s``
of walking; ``LimbPose.joints_calibrated`` says when). This runs the synthetic ``straight`` walk
with the walker's standing knee flexed by more and more (its private ``_D_REST``: hip-ankle
distance = leg length − d while standing) and prints, per posture, the true standing flexion, the
flexion RMSE before the calibration (provisional) and after it, the knee − ankle error after it,
the stride by which the joints were calibrated, and the distance error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_accuracy as b

import limbd.sim.gait as gait


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    print("standing knee flexion | provisional flexion RMSE | calibrated flexion RMSE | knee-ankle (calibrated) "
          "| calibrated by stride | distance error")
    default = gait._D_REST
    try:
        for d in (default, 0.02, 0.05, 0.10):
            gait._D_REST = d
            rows = []
            for seed in seeds:
                rec = gait.generate("straight", seed=seed)
                res = b.run_ours(rec)
                sc = b.score(rec, res)
                idx = res["idx"]
                qt, qs = rec.truth.q_segment["thigh"][idx], rec.truth.q_segment["shank"][idx]
                true_flex = np.degrees(
                    np.arctan2(np.sum(b._col(qt, 0) * b._col(qs, 2), 1), np.sum(b._col(qt, 2) * b._col(qs, 2), 1))
                )
                k0 = res["calib_at"]
                pre = res["flex"][:k0] - true_flex[:k0]
                rows.append((true_flex[0], float(np.sqrt(np.nanmean(pre**2))), sc["flex_after_calib_deg"],
                             100 * sc["knee_rel_after_calib_m"], sc["calib_stride"], sc["dist_err_pct"]))
            o = np.array(rows, dtype=float).mean(axis=0)
            print(f"{o[0]:5.1f}° | {o[1]:5.2f}° | {o[2]:4.2f}° | {o[3]:4.2f} cm | {max(r[4] for r in rows)} | "
                  f"{o[5]:+.2f} %", flush=True)
    finally:
        gait._D_REST = default


if __name__ == "__main__":
    main()
