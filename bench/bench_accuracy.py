"""Accuracy benchmark: limbd's estimator vs the paper's bare velocity-reset method, side by side.

    python bench/bench_accuracy.py [--gaitmap PATH] [--scenarios straight,stairs_up,...] [--seeds 0-4 | --seed N]

Synthetic walker (``limbd.sim.generate``, thigh + shank + foot with magnetometers, noise, bias,
quantisation, misplacement): per scenario, over the walks of seeds 0–4 (each seed draws its own
sensor biases, misplacement and stride variation; one seed alone is a lottery of how its biases
happen to cancel), strides detected / true (summed), and as means over the seeds: distance error (sum of 3-D
stride lengths vs truth), stride-length MAE (horizontal, eq. 23), knee-position RMSE over
every tracked sample and from the joint-centre calibration on (before it, the standing shank is
assumed along gravity: its ~5° lean is unobservable from a standstill), the chain's own error
(knee − ankle vs truth; over all samples and from the calibration on), the live foot RMSE, the
worst seed's knee RMSE, the RMS error of each stride's height change (stairs: the step height),
and the "standstill floor": what the initial standstill alone (before the leg first moves, while
the standing lean is unobservable by any method) contributes to the whole-run knee RMSE.
Real data (gaitmap example, foot only, 204.8 Hz, no magnetometer): stride count and
stride-length MAE against the mocap heel strides of ``position_sample.csv``.

    --set KEY=VALUE   override an EstimatorConfig field (repeatable), e.g. --set beta_marg=0.01

The baseline (``baseline_paper.py``) has no first-stride heading of its own; for the knee RMSE its
trajectory is rotated post hoc so its first stride points along +x, like ours does causally.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
from msgspec.structs import replace as replace_struct

sys.path.insert(0, str(Path(__file__).resolve().parent))

from baseline_paper import PaperBaseline
from gaitmap_data import load_gaitmap
from matching import match_strides

from limbd.estimator.config import EstimatorConfig
from limbd.estimator.limb import LimbEstimator
from limbd.estimator.types import ImuReading
from limbd.sim.imu import ImuSpec

SCENARIOS = ("straight", "rectangle", "figure8", "stairs_up", "stairs_down", "stops", "speed_changes", "mixed")
DEFAULT_GAITMAP = Path(__file__).resolve().parent.parent / ".." / "shared" / "datasets" / "gaitmap_example"
GAITMAP_ACC_RANGE = 16 * 9.806  # NilsPod ±16 g: its heel strikes do saturate (|a_z| reaches 158 m/s²)


def readings_of(rec, segments: tuple[str, ...], mag: bool = True) -> list[dict[str, ImuReading]]:
    cols = {s: (rec.acc[s].tolist(), rec.gyr[s].tolist(), rec.mag[s].tolist() if mag else None) for s in segments}
    out = []
    for i in range(rec.n):
        out.append(
            {
                s: ImuReading(tuple(a[i]), tuple(g[i]), tuple(m[i]) if m is not None else None)
                for s, (a, g, m) in cols.items()
            }
        )
    return out


def run_ours(rec, segments=("thigh", "shank", "foot"), config: EstimatorConfig | None = None, mag: bool = True):
    est = LimbEstimator(
        config or EstimatorConfig(),
        segments,
        rec.rate_hz,
        rec.info.get("shank_length_m", 0.43),
        rec.info.get("thigh_length_m", 0.52),
    )
    strides, idx, foot, knee, ankle, flex = [], [], [], [], [], []
    calib_at = calib_stride = None
    for i, r in enumerate(readings_of(rec, segments, mag)):
        u = est.update(float(rec.t[i]), r)
        if u.pose is not None:
            idx.append(i)
            foot.append(u.pose.foot_position)
            knee.append(u.pose.knee)
            ankle.append(u.pose.ankle)
            kf = u.pose.angles_deg[1]
            flex.append(math.nan if kf is None else kf)
            if u.pose.joints_calibrated and calib_at is None and "shank" in segments:
                calib_at = len(idx) - 1
                calib_stride = len(strides)  # strides completed before the joints were calibrated
        if u.stride is not None:
            strides.append(u.stride.to_message())
    return {
        "strides": strides,
        "idx": np.array(idx),
        "foot": np.array(foot, dtype=float),
        "knee": np.array([k if k is not None else (np.nan,) * 3 for k in knee], dtype=float),
        "ankle": np.array([k if k is not None else (np.nan,) * 3 for k in ankle], dtype=float),
        "calib_at": calib_at,
        "calib_stride": calib_stride,
        "flex": np.array(flex, dtype=float),
    }


PAPER_BETA = [0.041, 0.033]  # MARG, IMU (--paper-beta)


def run_paper(rec, segments=("thigh", "shank", "foot"), config: EstimatorConfig | None = None, mag: bool = True):
    cfg = config or EstimatorConfig()
    b = PaperBaseline(cfg, segments, rec.rate_hz, beta_marg=PAPER_BETA[0], beta_imu=PAPER_BETA[1])
    idx, foot, knee, ankle = [], [], [], []
    for i, r in enumerate(readings_of(rec, segments, mag)):
        o = b.update(float(rec.t[i]), r)
        if o is not None:
            idx.append(i)
            foot.append(o["foot"])
            knee.append(o.get("knee", (np.nan,) * 3))
            ankle.append(o.get("ankle", (np.nan,) * 3))
    strides = []
    for k, s in enumerate(b.strides):
        st, en = s["start"], s["end"]
        strides.append(
            {
                "index": k,
                "t_start": s["t_start"],
                "t_end": s["t_end"],
                "length_m": math.hypot(en[0] - st[0], en[1] - st[1]),
                "length_3d_m": math.dist(st, en),
                "start": st,
                "end": en,
            }
        )
    foot_a, knee_a = np.array(foot, dtype=float), np.array(knee, dtype=float)
    ankle_a = np.array(ankle, dtype=float)
    # post-hoc forward direction = first stride (ours does this causally)
    for s in strides:
        d = np.subtract(s["end"], s["start"])
        if math.hypot(d[0], d[1]) > 0.3:
            yaw = math.atan2(d[1], d[0])
            c, si = math.cos(yaw), math.sin(yaw)
            rot = np.array([[c, si, 0], [-si, c, 0], [0, 0, 1]])
            foot_a, knee_a, ankle_a = foot_a @ rot.T, knee_a @ rot.T, ankle_a @ rot.T
            break
    return {"strides": strides, "idx": np.array(idx), "foot": foot_a, "knee": knee_a, "ankle": ankle_a}


def score(rec, res) -> dict[str, float]:
    truth = rec.truth.strides
    est = res["strides"]
    m = match_strides([s["t_end"] for s in est], [s["t_end"] for s in truth])
    pairs = [(est[j], t) for j, t in zip(m, truth, strict=True) if j is not None]
    d_est = sum(s["length_3d_m"] for s in est)
    d_true = sum(s["length_3d_m"] for s in truth)
    mae = float(np.mean([abs(e["length_m"] - t["length_m"]) for e, t in pairs])) if pairs else math.nan
    dzs = [(e["end"][2] - e["start"][2]) - (t["end"][2] - t["start"][2]) for e, t in pairs]
    dz_rms = float(np.sqrt(np.mean(np.square(dzs)))) if pairs else math.nan
    idx = res["idx"]
    ke = res["knee"] - rec.truth.knee[idx]
    knee_rmse = float(np.sqrt(np.nanmean(np.sum(ke**2, axis=1)))) if len(idx) else math.nan
    # the chain's own error: knee relative to the ankle (free of the foot's trajectory drift)
    re_ = (res["knee"] - res["ankle"]) - (rec.truth.knee[idx] - rec.truth.ankle[idx])
    rel_rmse = float(np.sqrt(np.nanmean(np.sum(re_**2, axis=1)))) if len(idx) else math.nan
    k0 = res.get("calib_at")
    rel_after = float(np.sqrt(np.nanmean(np.sum(re_[k0:] ** 2, axis=1)))) if k0 is not None else math.nan
    knee_after = float(np.sqrt(np.nanmean(np.sum(ke[k0:] ** 2, axis=1)))) if k0 is not None else math.nan
    # what the initial standstill alone contributes to the whole-run knee RMSE: before the leg
    # has moved, the standing lean (and the ankle's true offset) is unobservable by any method
    p_true = rec.truth.foot_sensor[idx]
    moved = np.linalg.norm(p_true - p_true[0], axis=1) > 0.001 if len(idx) else np.zeros(0, bool)
    k_move = int(np.argmax(moved)) if moved.any() else len(idx)
    ke2 = np.sum(ke**2, axis=1)
    floor = float(np.sqrt(np.nansum(ke2[:k_move]) / len(ke2))) if len(idx) else math.nan
    # knee flexion against the walker's segment frames (same convention as LimbPose: atan2 of the
    # shank long axis on the thigh's x and z axes), from the joint calibration on
    flex_after = math.nan
    flex = res.get("flex")
    if flex is not None and k0 is not None and len(idx):
        qt, qs = rec.truth.q_segment["thigh"][idx], rec.truth.q_segment["shank"][idx]
        xt, zt, zs = _col(qt, 0), _col(qt, 2), _col(qs, 2)
        true_flex = np.degrees(np.arctan2(np.sum(xt * zs, axis=1), np.sum(zt * zs, axis=1)))
        d = flex - true_flex
        flex_after = float(np.sqrt(np.nanmean(d[k0:] ** 2)))
    fe = res["foot"] - rec.truth.foot_sensor[idx]
    foot_rmse = float(np.sqrt(np.nanmean(np.sum(fe**2, axis=1)))) if len(idx) else math.nan
    return {
        "detected": len(pairs),
        "extra": len(est) - len(pairs),
        "true": len(truth),
        "dist_err_pct": 100.0 * (d_est - d_true) / d_true if d_true else math.nan,
        "mae_m": mae,
        "dz_rms_m": dz_rms,
        "knee_rmse_m": knee_rmse,
        "knee_rel_rmse_m": rel_rmse,
        "knee_rel_after_calib_m": rel_after,
        "knee_after_calib_m": knee_after,
        "knee_standstill_floor_m": floor,
        "foot_rmse_m": foot_rmse,
        "flex_after_calib_deg": flex_after,
        "calib_stride": res.get("calib_stride"),
    }


def _col(q: np.ndarray, k: int) -> np.ndarray:
    """Column ``k`` of the rotation matrices of the quaternions ``q`` (N, 4) [w, x, y, z]."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    if k == 0:
        return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=1)
    if k == 2:
        return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)
    raise ValueError(k)


def gaitmap_score(root: Path, side: str, method: str, config: EstimatorConfig | None = None) -> dict:
    d = load_gaitmap(root, side)
    cfg = config or EstimatorConfig(acc_range=GAITMAP_ACC_RANGE)
    rs = [{"foot": ImuReading(tuple(a), tuple(g), None)} for a, g in zip(d.acc.tolist(), d.gyr.tolist(), strict=True)]
    if method == "ours":
        est = LimbEstimator(cfg, ["foot"], d.rate_hz)
        strides = []
        for i, r in enumerate(rs):
            u = est.update(i / d.rate_hz, r)
            if u.stride is not None:
                strides.append((u.stride.t_end, u.stride.length_m))
    else:
        b = PaperBaseline(cfg, ["foot"], d.rate_hz, beta_marg=PAPER_BETA[0], beta_imu=PAPER_BETA[1])
        for i, r in enumerate(rs):
            b.update(i / d.rate_hz, r)
        strides = [
            (s["t_end"], math.hypot(s["end"][0] - s["start"][0], s["end"][1] - s["start"][1])) for s in b.strides
        ]
    # gaitmap strides end at mid-stance (min_vel), ours at the foot-flat onset: a looser tolerance
    m = match_strides([s[0] for s in strides], [s["t_end"] for s in d.strides], tol_s=0.45)
    errs = [strides[j][1] - t["length_m"] for j, t in zip(m, d.strides, strict=True) if j is not None]
    return {
        "detected": len(errs),
        "true": len(d.strides),
        "abs_errs": [abs(e) for e in errs],
        "bias_m": float(np.mean(errs)) if errs else math.nan,
    }


def gaitmap_stairs(root: Path, name: str, side: str, config: EstimatorConfig) -> list:
    """Strides of one foot on ``imu_sample_healthy_<name>.csv`` (one staircase, 204.8 Hz)."""
    from gaitmap_data import _load_multiheader

    _, c = _load_multiheader(Path(root) / f"imu_sample_healthy_{name}.csv")
    acc = np.stack([c[(f"{side}_sensor", "acc_" + a)] for a in "xyz"], 1)
    gyr = np.deg2rad(np.stack([c[(f"{side}_sensor", "gyr_" + a)] for a in "xyz"], 1))
    est = LimbEstimator(config, ["foot"], 204.8)
    out = []
    for i, (a, g) in enumerate(zip(acc.tolist(), gyr.tolist(), strict=True)):
        u = est.update(i / 204.8, {"foot": ImuReading(tuple(a), tuple(g), None)})
        if u.stride is not None:
            out.append(u.stride)
    return out


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` → [0, 1, 2, 3, 4]; ``"0,3,7"`` → [0, 3, 7]."""
    if "-" in text and "," not in text:
        a, b = text.split("-", 1)
        return list(range(int(a), int(b) + 1))
    return [int(x) for x in text.split(",") if x.strip()]


def imu_spec(pairs: list[str]) -> ImuSpec:
    """The walker's sensor model with ``KEY=VALUE`` overrides (``--imu``); a bad key is a usage error."""
    spec = ImuSpec()
    for kv in pairs:
        k, sep, v = kv.partition("=")
        if not sep or not hasattr(spec, k):
            raise SystemExit(f"bench_accuracy: --imu {kv!r}: expected FIELD=NUMBER, FIELD one of "
                             f"{', '.join(f.name for f in fields(ImuSpec))}")
        cur = getattr(spec, k)
        spec = replace(spec, **{k: int(v) if isinstance(cur, int) else float(v)})
    return spec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gaitmap", type=Path, default=DEFAULT_GAITMAP, help="gaitmap_example folder")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--seeds", default="0-4", help="walker seeds: a range A-B or a list 0,3,7 (default 0-4)")
    ap.add_argument("--seed", type=int, default=None, help="one seed only (same as --seeds N)")
    ap.add_argument("--no-sim", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="EstimatorConfig override")
    ap.add_argument("--imu", action="append", default=[], metavar="KEY=VALUE",
                    help="what-if: override a field of the walker's sensor model (limbd.sim.imu.ImuSpec), e.g. "
                    "--imu acc_bias=0 (an error budget: which sensor error the remaining error comes from)")
    ap.add_argument("--ours-only", action="store_true", help="skip the paper baseline")
    ap.add_argument("--paper-beta", type=float, default=None, help="ζ of the paper baseline (default 0.041/0.033)")
    args = ap.parse_args(argv)
    if args.paper_beta is not None:
        PAPER_BETA[:] = [args.paper_beta, args.paper_beta]
    overrides = {}
    for kv in args.set:
        k, v = kv.split("=", 1)
        cur = getattr(EstimatorConfig(), k)
        if isinstance(cur, bool):
            overrides[k] = v.strip().lower() in ("1", "true", "yes", "on")
        elif isinstance(cur, tuple):
            overrides[k] = tuple(float(x) for x in v.split(","))
        else:
            overrides[k] = type(cur)(v)
    cfg = EstimatorConfig(**overrides)
    imu = imu_spec(args.imu)
    t0 = time.perf_counter()
    if not args.no_sim:
        from limbd.sim.gait import generate

        seeds = [args.seed] if args.seed is not None else parse_seeds(args.seeds)
        which = args.seeds if args.seed is None else args.seed
        what_if = f"; sensor model what-if: {', '.join(args.imu)}" if args.imu else ""
        print(f"synthetic walks, seeds {which}: strides summed, errors the mean{what_if}")
        print(
            f"{'scenario':14s} {'method':6s} {'strides':>9s} {'dist err %':>10s} {'SL MAE cm':>9s} "
            f"{'knee flex °':>11s} {'knee-ankle cm':>13s} {'knee cm':>8s} {'calib stride':>12s} "
            f"{'foot RMSE cm':>12s} {'stride dz mm':>12s}"
        )
        print(f"{'':31s}(knee columns from the joint calibration on; targets: flexion RMSE ≤ 1°, "
              "knee − ankle ≤ 1 cm, calibrated by stride 3; whole-run knee RMSE is not a target: the "
              "standing posture is not observable before the leg moves)")
        for name in [s for s in args.scenarios.split(",") if s]:
            recs = [generate(name, seed=seed, imu=imu) for seed in seeds]
            methods = (("ours", run_ours),) if args.ours_only else (("ours", run_ours), ("paper", run_paper))
            for method, fn in methods:
                sc = [score(rec, fn(rec, config=cfg)) for rec in recs]

                def mean(key: str, sc: list = sc) -> float:
                    return float(np.mean([x[key] for x in sc]))

                det, true, extra = (sum(x[k] for x in sc) for k in ("detected", "true", "extra"))
                plus = f"+{extra}" if extra else ""
                cs = [x["calib_stride"] for x in sc if x.get("calib_stride") is not None]
                calib = f"{max(cs):d} (worst)" if cs else "-"
                print(
                    f"{name:14s} {method:6s} {det:>4d}/{true:<3d}{plus:>2s} "
                    f"{mean('dist_err_pct'):+10.2f} {100 * mean('mae_m'):9.2f} "
                    f"{mean('flex_after_calib_deg'):11.2f} {100 * mean('knee_rel_after_calib_m'):13.2f} "
                    f"{100 * mean('knee_after_calib_m'):8.2f} {calib:>12s} "
                    f"{100 * mean('foot_rmse_m'):12.2f} {1000 * mean('dz_rms_m'):12.2f}",
                    flush=True,
                )
    if args.gaitmap and (args.gaitmap / "imu_sample.csv").exists():
        print(
            f"\ngaitmap_example ({args.gaitmap}): foot only, 204.8 Hz, no magnetometer; bar: gaitmap RTS-Kalman 4.2 cm"
        )
        for method in ("ours", "paper"):
            allerr, det, tru = [], 0, 0
            parts = []
            for side in ("left", "right"):
                g = gaitmap_score(args.gaitmap, side, method, replace_struct(cfg, acc_range=GAITMAP_ACC_RANGE))
                allerr += g["abs_errs"]
                det += g["detected"]
                tru += g["true"]
                parts.append(
                    f"{side} {g['detected']}/{g['true']} MAE {100 * np.mean(g['abs_errs']):.2f} cm "
                    f"bias {100 * g['bias_m']:+.2f} cm"
                )
            print(f"  {method:6s} strides {det}/{tru}  MAE {100 * np.mean(allerr):.2f} cm   (" + "; ".join(parts) + ")")
        print("  real stairs (no truth; one staircase, both feet should agree):")
        for name in ("stair_up", "stair_down"):
            parts = []
            for side in ("left", "right"):
                st = gaitmap_stairs(args.gaitmap, name, side, replace_struct(cfg, acc_range=GAITMAP_ACC_RANGE))
                dz = sum(s.height_change_m for s in st)
                parts.append(f"{side} {len(st)} strides, height {dz:+.2f} m")
            print(f"    {name:10s} " + "; ".join(parts))
    else:
        print(f"\ngaitmap_example not found at {args.gaitmap} (pass --gaitmap PATH)")
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
