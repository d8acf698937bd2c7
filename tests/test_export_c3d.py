"""limbd export --out OUT.c3d, read back by the gait lab's readers: ezc3d and py-c3d.

The walk is the committed synthetic ``fixtures/straight.mtb`` with its truth; every export is a
real ``limbd export`` subprocess. Events are checked against the walker's heel strikes and
toe-offs, angles and joint centres against its segment frames and joints.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

import bench_export as be  # noqa: E402  (the bench's scoring: one definition for both)

from limbd.sim.recording import load_truth  # noqa: E402

STRAIGHT = REPO / "fixtures" / "straight.mtb"


def export(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "limbd", "export", *args], capture_output=True, text=True,
                          timeout=300)


@pytest.fixture(scope="module")
def straight_c3d(tmp_path_factory: pytest.TempPathFactory) -> dict:
    out = tmp_path_factory.mktemp("c3d") / "straight.c3d"
    r = export(str(STRAIGHT), "--out", str(out))
    assert r.returncode == 0, r.stderr
    return be.read_c3d(out)


def test_both_readers_see_the_same_frames_labels_and_rate(straight_c3d: dict) -> None:
    truth = load_truth(STRAIGHT.with_suffix(".truth.npz"))
    e, p = straight_c3d["ezc3d"], straight_c3d["py-c3d"]
    assert e["labels"] == p["labels"]
    assert e["frames"] == p["frames"] == len(truth.t)  # frame 1 = the first sample, every sample
    assert e["rate"] == p["rate"] == 100.0
    assert p["first_frame"] == 1
    assert {"RHJC", "RKJC", "RAJC", "RFootIMU", "RHipAngles", "RKneeAngles", "RAnkleAngles"} <= set(e["labels"])
    # the same numbers through both readers (py-c3d: x, y, z, residual per point and frame;
    # where the residual is -1, ezc3d gives NaN and py-c3d 0)
    valid = straight_c3d["residuals"].T >= 0
    assert np.array_equal(straight_c3d["py_points"][:, :, 3] >= 0, valid)
    pts = straight_c3d["points"][:3].transpose(2, 1, 0)
    assert np.allclose(straight_c3d["py_points"][:, :, :3][valid], pts[valid], atol=1e-3)


def test_no_estimate_before_alignment_is_residual_minus_one(straight_c3d: dict) -> None:
    res = straight_c3d["residuals"]
    first = np.flatnonzero(res[0] >= 0)[0]
    assert 40 <= first <= 60  # aligned after the 0.5 s standstill (align_time_s)
    assert (res[:, :first] == -1).all()
    assert (res[straight_c3d["ezc3d"]["labels"].index("RKJC"), first:] >= 0).all()


def test_events_match_the_walkers_heel_strikes_and_toe_offs(straight_c3d: dict) -> None:
    truth = load_truth(STRAIGHT.with_suffix(".truth.npz"))
    ev = be.events_vs_truth(straight_c3d["events"], truth)
    for label in ("Foot Strike", "Foot Off"):
        assert abs(ev[label]["n"] - ev[label]["true"]) <= 1, ev
        assert ev[label]["median_ms"] <= 30.0, ev  # measured 14 / 18 ms on held-out walks
    assert set(straight_c3d["contexts"]) == {"Right"}


def test_angles_and_joint_centres_match_the_truth(straight_c3d: dict) -> None:
    truth = load_truth(STRAIGHT.with_suffix(".truth.npz"))
    rmse = be.c3d_angles_rmse(straight_c3d, truth)
    assert (rmse <= 1.0).all(), rmse  # hip, knee, ankle x (flexion / dorsiflexion)
    labels = straight_c3d["ezc3d"]["labels"]
    after = np.arange(len(truth.t)) / 100.0 >= be.after_third_stride(truth)
    for label, true in (("RKJC", truth.knee), ("RAJC", truth.ankle), ("RHJC", truth.hip)):
        got = straight_c3d["points"][:3, labels.index(label)].T / 1000.0
        err = np.linalg.norm(got[after] - true[after], axis=1)
        assert np.sqrt(np.mean(err**2)) < 0.05, label  # m; the foot trajectory's drift included


def test_the_ankle_angle_has_no_offset(straight_c3d: dict) -> None:
    """RAnkleAngles x against the walker's own segment frames: its mean error after the 3rd stride,
    not only its RMSE. The shank rolls forward over the flat foot at 1-2.5 rad/s, so a tilt
    correction one sample late (the Madgwick gradient at the last sample's attitude against this
    sample's gravity) holds the shank ω·dt ≥ 0.57° behind and offsets the ankle by that (0.57°
    measured here before the fix, 0.08° after); 0.3° is half the smallest such lag."""
    truth = load_truth(STRAIGHT.with_suffix(".truth.npz"))
    labels = straight_c3d["ezc3d"]["labels"]
    k = labels.index("RAnkleAngles")
    x = straight_c3d["points"][0, k].copy()
    x[straight_c3d["residuals"][k] < 0] = np.nan
    after = (np.arange(len(x)) / 100.0 >= be.after_third_stride(truth)) & ~np.isnan(x)
    bias = float(np.mean(x[after] - truth.angles_deg()[after, 2]))
    assert abs(bias) < 0.3, bias


def test_groups_say_who_wrote_it_the_subject_and_the_strides(straight_c3d: dict) -> None:
    params = straight_c3d["ezc3d_obj"]["parameters"]
    assert params["MANUFACTURER"]["SOFTWARE"]["value"] == ["limbd export"]
    assert params["SUBJECTS"]["USED"]["value"][0] == 1
    assert params["PROCESSING"]["RightLegLength"]["value"][0] == pytest.approx(950.0)  # 0.43 + 0.52 m
    assert params["TRIAL"]["CAMERA_RATE"]["value"][0] == 100.0
    limbd = params["LIMBD"]
    n = len(limbd["R_STRIDE_INDEX"]["value"])
    assert n >= 19 and len(limbd["R_STRIDE_REASON"]["value"]) == n
    config = "".join(limbd["R_CONFIG_JSON"]["value"])
    assert '"side": "right"' in config
    units = params["ANALOG"]["UNITS"]["value"]
    assert "m/s^2" in units and "rad/s" in units
    analogs = straight_c3d["ezc3d_obj"]["data"]["analogs"]
    assert analogs.shape[2] == straight_c3d["ezc3d"]["frames"]  # at the sample rate
    acc_z = params["ANALOG"]["LABELS"]["value"].index("RFootACCZ")
    assert analogs[0, acc_z, :40].mean() == pytest.approx(9.81, abs=0.2)  # standing: gravity on z


def test_an_invalid_strides_events_are_written_with_its_reason(tmp_path: Path) -> None:
    """Lose 8 samples in the 6th swing: that stride is invalid (``gap``); its events stay in the
    file and say so, and LIMBD:R_STRIDE_REASON names it."""
    from limbd.sim.gait import generate
    from limbd.sim.mtb import mtb_frames

    rec = generate("straight", seed=0)
    to = rec.truth.strides[5]["t_toe_off"]
    drop = set(range(round(to * 100) + 10, round(to * 100) + 18))
    frames = mtb_frames(rec)
    src = tmp_path / "gap.mtb"
    src.write_bytes(b"".join(f for i, f in enumerate(frames) if i - 1 not in drop))
    out = tmp_path / "gap.c3d"
    r = export(str(src), "--out", str(out))
    assert r.returncode == 0, r.stderr
    c = be.read_c3d(out)
    limbd = c["ezc3d_obj"]["parameters"]["LIMBD"]
    reasons = limbd["R_STRIDE_REASON"]["value"]
    assert "gap" in reasons
    bad = int(limbd["R_STRIDE_INDEX"]["value"][reasons.index("gap")])
    descriptions = c["ezc3d_obj"]["parameters"]["EVENT"]["DESCRIPTIONS"]["value"]
    assert f"limbd stride {bad}, invalid: gap" in descriptions
    assert c["residuals"][:, [round(to * 100) + 12]].max() == -1  # the lost samples have no estimate


def test_two_legs_go_into_one_file(tmp_path: Path) -> None:
    left = tmp_path / "left.toml"
    left.write_text('[body]\nside = "left"\n')
    right = tmp_path / "right.toml"
    right.write_text('[body]\nside = "right"\n')
    out = tmp_path / "both.c3d"
    r = export(str(STRAIGHT), str(STRAIGHT), "--config", str(left), "--config", str(right), "--out", str(out))
    assert r.returncode == 0, r.stderr
    c = be.read_c3d(out)
    assert {"LKJC", "RKJC", "LKneeAngles", "RKneeAngles"} <= set(c["ezc3d"]["labels"])
    assert c["ezc3d"]["labels"] == c["py-c3d"]["labels"]
    assert set(c["contexts"]) == {"Left", "Right"}
    labels = c["ezc3d"]["labels"]
    assert np.allclose(c["points"][:, labels.index("LKneeAngles")], c["points"][:, labels.index("RKneeAngles")],
                       equal_nan=True)  # the same file as either leg: the same angles


def test_same_leg_twice_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "both.c3d"
    r = export(str(STRAIGHT), str(STRAIGHT), "--out", str(out))
    assert r.returncode == 2 and "side" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_without_ezc3d_one_line_says_what_to_install(tmp_path: Path) -> None:
    """ezc3d is the [c3d] extra: hidden from this child (``sys.modules['ezc3d'] = None`` makes
    its import fail as if it were not installed)."""
    out = tmp_path / "x.c3d"
    code = ("import sys; sys.modules['ezc3d'] = None; from limbd.cli import main; "
            f"sys.exit(main(['export', {str(STRAIGHT)!r}, '--out', {str(out)!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "pip install ezc3d" in lines[0], r.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("case", ["same_as_input", "no_directory", "unknown_suffix"])
def test_bad_out_is_one_line_and_leaves_nothing(tmp_path: Path, case: str) -> None:
    src = tmp_path / "walk.mtb"
    src.write_bytes(STRAIGHT.read_bytes())
    out = {"same_as_input": [str(src), "--format", "c3d"], "no_directory": [str(tmp_path / "no" / "x.c3d")],
           "unknown_suffix": [str(tmp_path / "x.csv")]}[case]
    r = export(str(src), "--out", *out)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("limbd export: --out"), r.stderr
    assert src.read_bytes() == STRAIGHT.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.mtb"]


def test_a_recording_is_re_processed_to_every_sample(tmp_path: Path, straight_c3d: dict) -> None:
    """A recording keeps /limb/pose at 25 Hz: export re-runs the estimator over its raw frames,
    so the C3D of the recording has every sample and the same estimates as the .mtb's."""
    rec = tmp_path / "straight.mcap"
    r = subprocess.run([sys.executable, "-m", "limbd", "process", str(STRAIGHT), "--out", str(rec)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "from-mcap.c3d"
    r = export(str(rec), "--out", str(out))
    assert r.returncode == 0, r.stderr
    c = be.read_c3d(out)
    assert c["ezc3d"]["frames"] == straight_c3d["ezc3d"]["frames"]
    assert c["ezc3d"]["labels"] == straight_c3d["ezc3d"]["labels"]
    assert np.array_equal(c["residuals"], straight_c3d["residuals"])
    assert np.allclose(c["points"], straight_c3d["points"], equal_nan=True)


def test_the_second_leg_goes_on_the_first_legs_clock() -> None:
    """Two recordings of one session start at different moments: the second leg's rows are put
    where its session clock says (here it started 0.5 s later: 50 rows of NaN first)."""
    import dataclasses

    from limbd.config import Config
    from limbd.export.session import load_leg, on_grid

    leg = load_leg(STRAIGHT, Config(), is_mcap=False, size=STRAIGHT.stat().st_size)
    later = dataclasses.replace(leg, start_ns=leg.start_ns + 500_000_000)
    moved = on_grid(leg, later)
    assert moved.n == leg.n
    assert np.isnan(moved.angles[:50]).all()
    assert np.array_equal(moved.angles[50:], leg.angles[:-50], equal_nan=True)
    assert moved.strides[0]["t_start"] == pytest.approx(leg.strides[0]["t_start"] + 0.5)
