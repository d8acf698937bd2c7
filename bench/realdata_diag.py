"""In-process experiments for the real-data bias (issue 12 item 2): the estimator over the very
samples ``bench_realdata.py`` streams, with ``[estimator]`` overrides and optional monkeypatches.

    python bench/realdata_diag.py [--set KEY=VALUE ...] [--trials clean] [--patch NAME]

Why in-process: a sweep of one parameter over the 20 clean walks takes ~15 s this way; the bench
proper (``bench_realdata.py``) runs ``limbd process`` as a subprocess and is the number of record.
Patches (``--patch``) are experiments on the estimator code itself, applied here only, so that the
estimator helper can see the measured effect of a change before making it (docs/realdata-findings.md).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from msgspec.structs import replace

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_realdata as br
import realdata

from limbd.estimator.config import EstimatorConfig
from limbd.estimator.limb import LimbEstimator
from limbd.estimator.types import ImuReading

PATCHES: dict[str, Callable[[], None]] = {}


def patch(fn: Callable[[], None]) -> Callable[[], None]:
    PATCHES[fn.__name__] = fn
    return fn


@patch
def lookback_400ms() -> None:
    """The look-back buffer of ``FootTrajectory._reintegrate`` holds 0.4 s instead of 2·window + 4 samples (120 ms at
    200 Hz): a heel-off roll longer than the buffer is then re-integrated too."""
    from collections import deque

    orig = LimbEstimator.__init__

    def init(self, *a, **k) -> None:
        orig(self, *a, **k)
        tr = self._traj
        tr.lookback = deque(maxlen=max(tr.lookback.maxlen or 0, round(0.4 * self.rate_hz)))

    LimbEstimator.__init__ = init  # type: ignore[method-assign]


def run_est(tr: realdata.Trial, cfg: EstimatorConfig) -> dict:
    """The estimator as ``limbd process`` runs it (t = sample / 200 Hz), strides as the bench reads them."""
    acc = tr.acc.astype(np.float64).tolist()
    gyr = tr.gyr.astype(np.float64).tolist()
    est = LimbEstimator(cfg, ["foot"], realdata.RATE_HZ)
    strides = []
    t_al = None
    for i in range(len(acc)):
        u = est.update(i / realdata.RATE_HZ, {"foot": ImuReading(tuple(acc[i]), tuple(gyr[i]), None)}, build_pose=False)
        if t_al is None and est.state == "tracking":
            t_al = i / realdata.RATE_HZ
        if u.stride is not None:
            m = u.stride.to_message()
            strides.append(
                {
                    "t_end": m["t_end"],
                    "length_m": m["length_m"],
                    "end_xy": m["end"][:2],
                    "valid": bool(m.get("valid", True)),
                    "reason": m.get("reason", ""),
                }
            )
    return {"strides": strides, "aligned": t_al is not None, "t_aligned_s": t_al}


def config_of(sets: list[str]) -> EstimatorConfig:
    kw = {}
    base = EstimatorConfig(use_magnetometer=False)
    for kv in sets:
        k, _, v = kv.partition("=")
        cur = getattr(base, k)
        kw[k] = (v.lower() == "true") if isinstance(cur, bool) else type(cur)(v)
    return replace(base, **kw)


def evaluate(names: list[str], cfg: EstimatorConfig, dataset: Path = br.DEFAULT_DATASET) -> dict:
    scores = {}
    for n in names:
        tr = realdata.load_trial(dataset, n)
        scores[n] = br.score(tr, run_est(tr, cfg))
    vic = [s for n, s in scores.items() if n.startswith("v")]
    gcp = [s for n, s in scores.items() if n.startswith("g")]
    return {
        "all": br.summarize(list(scores.values())),
        "vicon": br.summarize(vic),
        "gcp": br.summarize(gcp),
        "per_trial": scores,
    }


def line(label: str, r: dict) -> str:
    out = f"{label:42s}"
    for h in ("all", "vicon", "gcp"):
        s = r[h]
        if not s:
            continue
        out += (
            f" | {h} {s['mean_dist_err_pct']:+5.2f}% ({s['sd_dist_err_pct']:.2f}) "
            f"{s['bias_cm']:+4.1f}/{s['rms_cm']:3.1f} >15:{s['off15']:2d} n={s['count_exact']}"
        )
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--trials", default="clean")
    ap.add_argument("--patch", action="append", default=[], choices=sorted(PATCHES))
    ap.add_argument("--per-trial", action="store_true")
    ap.add_argument(
        "--sweep",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="cross-validate: best (stride count, then per-stride RMS) on Vicon reported on gcp, and back",
    )
    ap.add_argument("--synthetic", action="store_true", help="run bench_accuracy.py (ours) with these patches and keys")
    args = ap.parse_args(argv)
    if args.sweep:
        return _sweep(args)
    if args.synthetic:
        import bench_accuracy

        for p in args.patch:
            PATCHES[p]()
        sets = [x for kv in args.set for x in ("--set", kv)]
        return bench_accuracy.main(["--ours-only", "--gaitmap", "/nonexistent", *sets])
    names = sorted(realdata.CATEGORIES[args.trials]) if args.trials in realdata.CATEGORIES else args.trials.split(",")
    for p in args.patch:
        PATCHES[p]()
    r = evaluate(names, config_of(args.set))
    print(line(" ".join(args.set + args.patch) or "defaults", r), flush=True)
    if args.per_trial:
        for n, s in r["per_trial"].items():
            print(f"  {n} err {s['dist_err_pct']:+.2f}% bias {s['bias_cm']:+.1f} rms {s['rms_cm']:.1f} n {s['n']}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    import itertools

    for p in args.patch:
        PATCHES[p]()
    keys, grids = [], []
    for spec in args.sweep:
        k, _, vals = spec.partition("=")
        keys.append(k)
        grids.append(vals.split(","))
    names = sorted(realdata.CATEGORIES["clean"])
    res = {}
    for combo in itertools.product(*grids):
        sets = args.set + [f"{k}={v}" for k, v in zip(keys, combo, strict=True)]
        r = evaluate(names, config_of(sets))
        res[combo] = r
        print(line(" ".join(f"{k}={v}" for k, v in zip(keys, combo, strict=True)), r), flush=True)
    for train, test in (("vicon", "gcp"), ("gcp", "vicon")):
        best = min(res, key=lambda c, h=train: (-res[c][h]["count_exact"], res[c][h]["rms_cm"]))
        s = res[best][test]
        print(
            f"chosen on {train} ({', '.join(args.patch) or 'no patch'}; {' '.join(args.set)}): "
            f"{dict(zip(keys, best, strict=True))} -> on {test}: err {s['mean_dist_err_pct']:+.2f} % "
            f"(SD {s['sd_dist_err_pct']:.2f}), bias/RMS {s['bias_cm']:+.1f}/{s['rms_cm']:.1f} cm, "
            f">15 cm {s['off15']}, count {s['count_exact']}/{s['trials']}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


# ---------------------------------------------------------------------------------- cross-feeding
def limbd_zupt_labels(tr: realdata.Trial, cfg: EstimatorConfig) -> np.ndarray:
    """Per sample: did limbd apply a zero-velocity update (stance confirmed and the ZUPT gates passed)?"""
    from limbd.estimator import navfilter

    flags = np.zeros(tr.n, bool)
    cur = {"i": 0}
    orig = navfilter.FootNavFilter.zupt

    def zupt(self, r_extra: float = 0.0) -> None:
        flags[cur["i"]] = True
        orig(self, r_extra)

    navfilter.FootNavFilter.zupt = zupt  # type: ignore[method-assign]
    try:
        acc, gyr = tr.acc.astype(np.float64).tolist(), tr.gyr.astype(np.float64).tolist()
        est = LimbEstimator(cfg, ["foot"], realdata.RATE_HZ)
        for i in range(tr.n):
            cur["i"] = i
            est.update(i / realdata.RATE_HZ, {"foot": ImuReading(tuple(acc[i]), tuple(gyr[i]), None)}, build_pose=False)
    finally:
        navfilter.FootNavFilter.zupt = orig  # type: ignore[method-assign]
    return flags


class FixedZupts:
    """A gaitmap ZUPT detector that returns given per-sample labels (to feed limbd's stances to the peer)."""

    def __init__(self, labels: np.ndarray) -> None:
        self.labels = labels

    def clone(self) -> FixedZupts:
        return self

    def detect(self, data, *, sampling_rate_hz: float, stride_event_list=None) -> FixedZupts:
        import pandas as pd

        z = self.labels.astype(np.int8)
        d = np.diff(np.r_[0, z, 0])
        self.per_sample_zupts_ = self.labels.copy()
        self.zupts_ = pd.DataFrame({"start": np.flatnonzero(d == 1), "end": np.flatnonzero(d == -1)})
        return self


def gaitmap_with(tr: realdata.Trial, labels: np.ndarray | None) -> dict:
    import pandas as pd
    from gaitmap.trajectory_reconstruction import RtsKalman
    from gaitmap.utils.rotations import get_gravity_rotation

    acc, gyr = tr.acc.astype(np.float64), tr.gyr.astype(np.float64)
    df = pd.DataFrame(np.hstack([acc, np.rad2deg(gyr)]), columns=["acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z"])
    rot = get_gravity_rotation(acc[:100].mean(axis=0))
    kw = {} if labels is None else {"zupt_detector": FixedZupts(labels)}
    k = RtsKalman(initial_orientation=rot, level_walking=True, **kw).estimate(df, sampling_rate_hz=realdata.RATE_HZ)
    return k


def gaitmap_zupt_labels(tr: realdata.Trial) -> np.ndarray:
    return (
        gaitmap_with(tr, None)
        .zupt_detector.clone()
        .detect(pd_frame(tr), sampling_rate_hz=realdata.RATE_HZ)
        .per_sample_zupts_
    )


def pd_frame(tr: realdata.Trial):
    import pandas as pd

    return pd.DataFrame(
        np.hstack([tr.acc.astype(np.float64), np.rad2deg(tr.gyr.astype(np.float64))]),
        columns=["acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z"],
    )
