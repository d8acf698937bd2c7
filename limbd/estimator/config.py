"""Estimator parameters, named after the paper's symbols; the ``[estimator]`` table of the config.

Two kinds of key (``USER_KEYS`` / ``EXPERT_KEYS``, grouped by component in ``GROUPS``):

* the 20 *user* keys describe the sensor, the subject or the session (datasheet values, physics,
  the subject's start-up posture): set them for your hardware and study;
* the *expert* keys are the components' internal gains and thresholds. They are still read from
  a config file (so an older file keeps working and a bench can sweep them with ``--set``), but a
  user has no reason to touch them: each one's default is justified in its comment (physics, or
  the measurement that chose it, quoting the bench command). ``limbd.config`` reads every key the
  same way; the split is documentation (``docs/estimator-config.md``), not a second parser.

Field types are limited to float, int, bool, str and tuple[float, ...] so that ``limbd.config``
can type-check the TOML generically. Validation errors are ``ValueError`` with the key's name.

Windows (``window_m``, ``window_n``) are in samples *at the paper's 100 Hz*; the estimator scales
them to the actual rate (``round(window * rate / 100)``), so the same config works at 10-512 Hz.
"""

from __future__ import annotations

import typing
from typing import Annotated, Literal

from limbd.frozen import Frozen
from limbd.typed_fields import Range, check

# world x: the direction of the first strides, or the foot sensor's x axis
ForwardMode = Literal["first_stride", "sensor_x"]
FORWARD_MODES: tuple[str, ...] = typing.get_args(ForwardMode)


class EstimatorConfig(Frozen):
    # --- orientation (Madgwick gradient descent, eqs. 6-10) ---
    # Madgwick gain ζ (eq. 10) of shank and thigh, MARG / IMU-only, when no foot sensor is worn.
    # Below ahrs' 0.041 / 0.033: a swinging thigh's accelerometer is far from gravity, and the
    # gyro bias is re-estimated
    beta_marg: Annotated[float, Range(0.0, 5.0)] = 0.01
    beta_imu: Annotated[float, Range(0.0, 5.0)] = 0.01
    # ... with a foot sensor, their gain while the foot is not flat: 0, because the leg's own
    # acceleration biases any correction against gravity then (over a gait cycle it does not
    # average out in the sensor frame: ~2° of shank tilt mid-walk, 1.7 cm at the knee, even with
    # perfect sensors); they are corrected while the foot is flat instead (beta_chain)
    beta_chain_swing: Annotated[float, Range(0.0, 5.0)] = 0.0
    swing_tilt_correction: bool = True  # remove ε × Δp, the tilt error's lever on each stride (see strapdown.py)
    # ... only for a tilt a levelling error can make (else: not a tilt)
    max_tilt_correction_deg: Annotated[float, Range(0.0, 90.0)] = 0.5
    stance_end_attitude: bool = True  # re-integrate the attitude of the late-detected push-off samples by the gyro
    # foot Madgwick gain while the foot is flat (0 in swing). 0: the navigation filter levels the
    # foot from its zero-velocity updates and weighs the field's heading (navfilter.py); a gain
    # on top levels it a second time, against an accelerometer that also feels the foot's sway.
    # Real walks (python bench/bench_realdata.py DATASET --category clean --set beta_stance=X):
    # 0.1 -> 0: -2.1 -> -1.9 %, 3.4 -> 3.2 cm; a first standstill fidgeting at 8 °/s (bench
    # --variant fidget): 2 invalid strides -> 0
    beta_stance: Annotated[float, Range(0.0, 5.0)] = 0.0
    # shank/thigh gain while the foot is flat, with the chain-compensated gravity
    beta_chain: Annotated[float, Range(0.0, 5.0)] = 0.05
    use_magnetometer: bool = True
    # MARG step on every n-th sample (IMU step between): heading is slow and MARG costs 2x; and
    # the gyro's heading is better than the field's over a turn (a hard-iron offset turns the
    # measured heading by 1-2.5°, heading-dependent, until the foot's fit has seen enough turns):
    # 2 -> 6 cut the turn-heavy synthetic walks' foot RMSE; re-measured 2026-12-20 on held-out
    # seeds 5-9 (bench_accuracy.py --scenarios rectangle,figure8,mixed --seeds 5-9 --set mag_every=2|6):
    # 2.08/2.25, 1.91/1.65, 4.47/2.72 cm (2/6). The real set has no magnetometer: synthetic only
    mag_every: Annotated[int, Range(1, 1000)] = 6
    # skip the gravity correction when |‖a‖/g - 1| exceeds this (swing)
    acc_reject: Annotated[float, Range(0.0, 10.0)] = 0.15
    # field disturbed if ‖m‖ deviates from the aligned norm by this fraction
    mag_norm_tol: Annotated[float, Range(0.0, 1.0)] = 0.15
    mag_dip_tol_deg: Annotated[float, Range(0.0, 90.0)] = 8.0  # ... or the dip angle by this many degrees
    # ... or it disagrees with the gyro-propagated heading by this much
    mag_heading_tol_deg: Annotated[float, Range(0.0, 180.0)] = 5.0
    # fit the foot magnetometer's hard-iron offset from the stances' fields (circle fit over the
    # headings walked); applied once the headings spread enough: smallest eigenvalue of their
    # horizontal-field scatter above this fraction of the field² (~100° of turning), and the
    # offset known to 0.3 % of the field
    mag_calib: bool = True
    # ... and until it is fitted, the foot field is used only this close to the alignment heading (0: always)
    mag_prefit_turn_deg: Annotated[float, Range(0.0, 180.0)] = 30.0
    mag_calib_spread: Annotated[float, Range(0.0, 1.0)] = 0.01
    # a steady field rejected only for its heading this long is trusted again
    mag_recover_s: Annotated[float, Range(0.0, 3600.0)] = 10.0
    # re-estimate a sensor's gyro bias after this long perfectly still
    bias_still_s: Annotated[float, Range(0.0, 600.0)] = 1.0
    # an earlier standstill's bias estimate fades with this time constant (0: forget it)
    bias_memory_s: Annotated[float, Range(0.0, 1e6)] = 300.0
    # rad/s: "perfectly still" for the bias estimate (after bias removal)
    bias_gyro_max: Annotated[float, Range(0.0, 10.0)] = 0.05
    # --- initial alignment (eqs. 1-3) ---
    align_time_s: Annotated[float, Range(0.0, 60.0)] = 0.5  # standstill needed before tracking starts
    align_gyro_max: Annotated[float, Range(0.0, 10.0)] = 0.2  # rad/s: max ‖ω‖ during the alignment standstill
    # m/s²: max change of the acceleration during it. A foot still by its gyro cannot tilt by more
    # than ~0.1 rad in 0.5 s (≤ 1 m/s² of gravity's projection); real standstills wander by
    # 0.3-1.0 m/s² (weight shifts, real trials v14/v18/v19/v54), a step's impact by > 3 m/s²
    align_acc_dev: Annotated[float, Range(0.0, 20.0)] = 1.5
    forward: ForwardMode = "first_stride"  # world x: direction of the first stride, or the foot sensor's x axis
    # ... averaged over this many first strides while they go straight
    forward_strides: Annotated[int, Range(1, 1000)] = 6
    # m/s², local gravity: calibrates each accelerometer's bias along gravity at every standstill
    # (‖a‖ − g); 0 = take g from the foot's mean ‖a‖ at alignment and calibrate nothing
    gravity: Annotated[float, Range(0.0, 20.0)] = 9.81
    # --- stance / ZUPT detection (eqs. 16-18) ---
    # threshold on the moving variance of ‖a‖/g (eq. 17), stance detection
    lambda_acc: Annotated[float, Range(0.0, 1e6)] = 1e-3
    # threshold on the angular-rate energy (eq. 18), in units of σ_ω²
    lambda_gyro: Annotated[float, Range(0.0, 1e12)] = 3000.0
    window_m: Annotated[int, Range(1, 1000)] = 5  # eq. 17 window, samples at 100 Hz
    window_n: Annotated[int, Range(1, 1000)] = 5  # eq. 18 window, samples at 100 Hz
    sigma_omega: Annotated[float, Range(1e-09, 10.0)] = 0.01  # σ_ω, gyro noise (rad/s) normalising eq. 18
    hysteresis: Annotated[float, Range(1.0, 100.0)] = 2.0  # leave stance only when a statistic exceeds hysteresis × λ
    min_stance_s: Annotated[float, Range(0.0, 10.0)] = 0.03  # a stance must last this long (ZUPT and stride boundary)
    min_swing_s: Annotated[float, Range(0.0, 10.0)] = 0.25  # shorter swings are glitches inside one stance
    # rad/s: a stance sample rotating faster counts as the foot leaving (the push-off
    # re-integration restarts after the last slower one). A real foot sways 0.03-0.1 rad/s while
    # flat; its heel-off roll rises through 0.3-1 rad/s. 0.05 (synthetic) marked most real stances
    # moving; 0.4 (cross-validated on the real walks, python bench/bench_realdata.py DATASET
    # --category clean, chosen with wt-12bench's sweep): Vicon -2.85 -> -1.86 %, gcp -5.92 ->
    # -4.23 % (with zupt_var_max = 0); synthetic bench unchanged
    move_gyro: Annotated[float, Range(0.0, 100.0)] = 0.4
    # m/s²: ... or with ‖a‖ this far from g (look-back re-integration)
    move_acc: Annotated[float, Range(0.0, 100.0)] = 0.1
    # rad/s on the foot's sagittal rate for toe-off / heel-strike
    phase_gyro_threshold: Annotated[float, Range(0.0, 50.0)] = 0.6
    # --- trajectory (strapdown eqs. 14-15 + ZUPT Kalman filter) ---
    # m/s²/√Hz, process noise of the velocity random walk (the navigation filter's model error):
    # the smaller, the more of a landing's velocity the filter puts on the tilt and the biases.
    # 0.5 -> 0.2 with the 15-state filter (python bench/bench_accuracy.py --no-sim --set
    # sigma_acc=X; python bench/bench_realdata.py DATASET --category clean --set sigma_acc=X):
    # gaitmap example 3.84 -> 3.32 cm MAE, real clean walks 3.2 -> 3.3 cm RMS (-2.0 % both); 0.1:
    # 3.13 cm, but 3.4 cm on the real walks
    sigma_acc: Annotated[float, Range(1e-09, 100.0)] = 0.2
    # extra process noise, fraction of the gravity-free acceleration
    sigma_acc_rel: Annotated[float, Range(0.0, 10.0)] = 0.5
    sigma_zupt: Annotated[float, Range(1e-09, 10.0)] = 0.01  # m/s, zero-velocity pseudo-measurement noise
    # rad/s: inside a stance, no ZUPT on samples rotating faster
    zupt_gyro_max: Annotated[float, Range(0.0, 100.0)] = 1.0
    # ... or with the eq. 17 variance above this (0 = off). Off: on real feet the gate skipped the
    # ZUPTs of heel-strike ringing inside detected stances and let velocity error through (real
    # clean walks: strides > 15 cm off 13 -> 0 on Vicon, 1 -> 0 on gcp; python
    # bench/bench_realdata.py DATASET --category clean); the synthetic bench is unchanged
    zupt_var_max: Annotated[float, Range(0.0, 1e6)] = 0.0
    # m: ZUPT noise grows by (lever·‖ω‖)² (a rolling foot moves its sensor)
    zupt_lever_m: Annotated[float, Range(0.0, 2.0)] = 0.0
    # m/s², accelerometer full scale (MTx ±50, datasheet): over-range samples inflate P_vv
    acc_range: Annotated[float, Range(1.0, 10000.0)] = 50.0
    # °/s, gyro full scale (MTx ±1200, datasheet): a clipped stride is invalid
    gyro_range_dps: Annotated[float, Range(1.0, 100000.0)] = 1200.0
    # --- stride validity (a stride failing these is published with valid = false, never counted) ---
    # s: longest time the foot may move between two stances. A swing lasts ≤ 0.6 s at any walking
    # or running speed (≈ 40 % of a ≤ 1.5 s gait cycle), plus the detector's push-off lag
    # (≤ 0.2 s); twice that is a stance the detector missed (two strides integrated as one)
    max_swing_s: Annotated[float, Range(0.1, 3600.0)] = 1.6
    # m/s: a stride faster than this is not a gait (running ≤ 6 m/s; the drift of a missed stance
    # shows as 10-90 m "strides" in a few seconds on real running trials)
    max_speed_mps: Annotated[float, Range(0.1, 1000.0)] = 7.0
    # longer gaps: no acceleration integrated across, velocity zeroed
    max_gap_s: Annotated[float, Range(0.0, 3600.0)] = 1.0
    # --- kinematic chain (§III-D) ---
    # foot sensor -> ankle joint centre in the foot frame (x fwd, y left, z up); default: instep
    # sensor 7 cm in front of the ankle at ankle height (measure it on the subject)
    ankle_offset_m: tuple[float, ...] = (-0.07, 0.0, 0.0)
    # s of walking buffered to locate ankle/knee centres (0 = off)
    joint_calib_s: Annotated[float, Range(0.0, 600.0)] = 1.5
    # ... and solved again on this much (≤ joint_calib_s: no refinement)
    joint_refine_s: Annotated[float, Range(0.0, 600.0)] = 6.0
    # a longer stance is a standstill: the next stride starts at heel-off
    max_foot_flat_s: Annotated[float, Range(0.0, 3600.0)] = 1.5

    def __post_init__(self) -> None:
        # every key of its annotated type and in its declared range, however the object is built
        # (not only from TOML)
        check(self)
        if len(self.ankle_offset_m) != 3:
            raise ValueError(f"ankle_offset_m needs 3 numbers (x, y, z), got {len(self.ankle_offset_m)}")

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        return cls.__struct_fields__


# Every key by the component that uses it (one algorithm per file, see limbd/estimator/).
# User keys: the sensor, the subject, the session. Expert keys: the components' own tuning.
GROUPS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # component: (user keys, expert keys)
    "sensor": (("acc_range", "gyro_range_dps", "sigma_omega"), ()),
    "orientation (orientation.py, madgwick.py)": (
        ("use_magnetometer", "gravity"),
        ("beta_marg", "beta_imu", "beta_stance", "beta_chain", "beta_chain_swing", "acc_reject",
         "stance_end_attitude"),
    ),
    "gyro bias (orientation.py)": ((), ("bias_still_s", "bias_memory_s", "bias_gyro_max")),
    "magnetometer gating and hard-iron fit (orientation.py, hardiron.py)": (
        (),
        ("mag_every", "mag_norm_tol", "mag_dip_tol_deg", "mag_heading_tol_deg", "mag_recover_s",
         "mag_calib", "mag_prefit_turn_deg", "mag_calib_spread"),
    ),
    "alignment (alignment.py)": (("align_time_s", "align_gyro_max", "align_acc_dev"), ()),
    "stance / ZUPT detector (stance.py)": (
        ("lambda_acc", "lambda_gyro", "min_stance_s", "min_swing_s"),
        ("window_m", "window_n", "hysteresis", "move_gyro", "move_acc"),
    ),
    "gait phase (phase.py)": ((), ("phase_gyro_threshold",)),
    "foot navigation filter (strapdown.py, navfilter.py)": (
        ("max_gap_s",),
        ("sigma_acc", "sigma_acc_rel", "sigma_zupt", "zupt_gyro_max", "zupt_var_max", "zupt_lever_m",
         "swing_tilt_correction", "max_tilt_correction_deg"),
    ),
    "strides and their validity (strides.py, validity.py)": (("max_swing_s", "max_speed_mps", "max_foot_flat_s"), ()),
    "world frame (frame.py)": (("forward", "forward_strides"), ()),
    "kinematic chain and joint calibration (chain.py, joints.py)": (
        ("ankle_offset_m", "joint_calib_s"),
        ("joint_refine_s",),
    ),
}
USER_KEYS: tuple[str, ...] = tuple(k for user, _ in GROUPS.values() for k in user)
EXPERT_KEYS: tuple[str, ...] = tuple(k for _, expert in GROUPS.values() for k in expert)
