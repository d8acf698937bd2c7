"""Stance detector (eqs. 16-18): running windows, hysteresis, minimum durations, rate scaling."""

from __future__ import annotations

import numpy as np
import pytest

from limbd.estimator.stance import RunningWindow, StanceDetector


def test_running_window_matches_numpy() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=10000) * 0.01 + 1.0
    w = RunningWindow(7)
    for i, v in enumerate(x):
        w.push(float(v))
        seg = x[max(0, i - 6) : i + 1]
        assert w.mean() == pytest.approx(seg.mean(), abs=1e-12)
        assert w.var() == pytest.approx(seg.var(), abs=1e-10)


def _detector(rate: float = 100.0, **kw) -> StanceDetector:
    args = dict(
        lambda_acc=3e-4,
        lambda_gyro=1600.0,
        window_m=5,
        window_n=5,
        sigma_omega=0.01,
        hysteresis=2.0,
        min_stance_s=0.03,
        min_swing_s=0.25,
    )
    args.update(kw)
    return StanceDetector(rate, **args)


def _feed(det: StanceDetector, w: np.ndarray, rate: float, a: np.ndarray | None = None):
    states, events = [], []
    for i, wi in enumerate(w):
        ai = 9.81 if a is None else a[i]
        ev = det.update(i / rate, ai, wi * wi)
        states.append(det.stance)
        events.append(ev)
    return np.array(states), np.array(events)


def test_stance_and_swing_alternate() -> None:
    rate = 100.0
    # 0.5 s still, 0.6 s swing at 4 rad/s, 0.5 s still, ...
    w = np.concatenate([np.zeros(50), np.full(60, 4.0), np.zeros(50), np.full(60, 4.0), np.zeros(50)])
    st, ev = _feed(_detector(), w, rate)
    assert (ev == 1).sum() == 3  # three stances confirmed
    assert (ev == 2).sum() == 2
    assert not st[60:110].any()  # never stance inside a swing
    assert st[120:160].all() and not st[170:210].any()


def test_hysteresis_keeps_a_noisy_stance() -> None:
    """Rates between λ and hysteresis·λ do not end a stance but cannot start one."""
    lam_rate = np.sqrt(1600.0) * 0.01  # 0.4 rad/s: the entry threshold as an RMS rate
    rate = 100.0
    w = np.concatenate([np.zeros(40), np.full(60, 1.2 * lam_rate), np.full(40, 3.0), np.full(60, 1.2 * lam_rate)])
    st, _ = _feed(_detector(), w, rate)
    assert st[35:100].all()  # entered while quiet, held through 1.2 λ
    assert not st[150:].any()  # 1.2 λ after motion: not enough to enter again
    st1, _ = _feed(_detector(hysteresis=1.0), w, rate)
    assert not st1[60:100].all()  # without hysteresis the same stance breaks up


def test_glitch_shorter_than_min_swing_is_the_same_stance() -> None:
    rate = 100.0
    w = np.concatenate([np.zeros(60), np.full(5, 3.0), np.zeros(60)])
    _, ev = _feed(_detector(), w, rate)
    assert (ev == 1).sum() == 1 and (ev == 3).sum() == 1  # resumed, not a new stride


def test_acceleration_variance_criterion() -> None:
    rate = 100.0
    a = 9.81 + np.concatenate([np.zeros(50), 2.0 * np.sin(np.arange(50)), np.zeros(50)])
    st, _ = _feed(_detector(), np.zeros(150), rate, a)
    assert st[20:50].all() and not st[60:100].any() and st[140:].all()


@pytest.mark.parametrize("rate", [10.0, 100.0, 512.0])
def test_windows_scale_with_rate(rate: float) -> None:
    det = _detector(rate)
    assert det._acc.n == max(2, round(5 * rate / 100))
    n = int(0.5 * rate)
    w = np.concatenate([np.zeros(n), np.full(n, 4.0), np.zeros(n)])
    _, ev = _feed(det, w, rate)
    assert (ev == 1).sum() == 2


# ---------------------------------------------------------------------------------- running
# A running foot built from physics, 200 Hz: a swing of 0.64 s whose rate rises to 12 rad/s and is
# clipped by the gyro at 9.1 rad/s (the real trials' plateau), with the free swing's specific force
# of 1-3 g; a heel strike of `impact_g` for 3 samples; then a flat foot of 80 ms that still rolls at
# 0.6 rad/s and rings at ±2 m/s² (40 Hz): what a real running stance looks like, and what the
# walking thresholds (RMS rate < 0.4 rad/s, acc variance < 3e-4) do not accept.
RATE = 200.0
G = 9.81


def _running(n_strides: int, impact_g: float = 7.0, peak: float = 12.0, stance_s: float = 0.08):
    """(|ω| rad/s, |a| m/s², index ranges of the flat feet) for a standing start then n strides."""
    w = [np.full(100, 0.01)]  # 0.5 s standing
    a = [np.full(100, G)]
    flats = []
    n = 100
    ts = np.arange(round(0.64 * RATE)) / RATE
    phase = np.sin(np.pi * ts / 0.64)
    for _ in range(n_strides):
        sw = np.minimum(0.6 + peak * phase, 9.1)
        sa = G * (1.0 + 2.0 * phase)
        sa[-3:] = impact_g * G
        k = round(stance_s * RATE)
        fw = np.full(k, 0.6)
        fa = G + 2.0 * np.sin(2 * np.pi * 40.0 * np.arange(k) / RATE)
        w += [sw, fw]
        a += [sa, fa]
        flats.append((n + len(sw), n + len(sw) + k))
        n += len(sw) + k
    return np.concatenate(w), np.concatenate(a), flats


def _stances(w: np.ndarray, a: np.ndarray):
    det = _detector(RATE)
    st, ev, missed = [], [], []
    for i in range(len(w)):
        e = det.update(i / RATE, float(a[i]), float(w[i]) ** 2)
        st.append(det.stance)
        ev.append(e)
        missed.append(getattr(det, "missed", False) if e == 1 else False)  # (absent before the running path)
    return np.array(st), np.array(ev), np.array(missed)


def test_short_stance_between_saturated_swings_is_detected() -> None:
    w, a, flats = _running(8)
    st, ev, missed = _stances(w, a)
    # every 80 ms flat foot is a confirmed stance, each a new stride (event 1), none inside a swing
    for lo, hi in flats:
        assert st[lo:hi].any(), (lo, hi)
    assert (ev == 1).sum() == 1 + len(flats)  # the standing start, then one per landing
    in_flat = np.zeros(len(w), bool)
    for lo, hi in flats:
        in_flat[lo : hi + 10] = True  # the trailing window notices the push-off up to 10 samples late
    assert not st[110:][~in_flat[110:]].any()  # (the standing start, too, ends ≤ 10 samples late)
    assert not missed.any()  # the hard landings engaged the path before the first flat foot


def test_walking_thresholds_alone_miss_the_running_stances(monkeypatch: pytest.MonkeyPatch) -> None:
    """The same feet without the swing-relative path: not one stance (what limbd did before)."""
    import limbd.estimator.stance as stance

    monkeypatch.setattr(stance, "RUN_RATIO", 0.0)
    w, a, flats = _running(8)
    st, ev, _ = _stances(w, a)
    assert (ev == 1).sum() == 1  # only the standing start
    assert not st[flats[0][0] :].any()


def test_a_standing_foot_is_stance() -> None:
    rng = np.random.default_rng(3)
    n = 400
    w = np.abs(rng.normal(0.0, 0.01, n))  # gyro noise of a still foot
    a = G + rng.normal(0.0, 0.02, n)
    st, ev, missed = _stances(w, a)
    assert st[20:].all() and (ev == 1).sum() == 1 and not (ev == 2).any() and not missed.any()


def test_a_slow_swing_is_left_to_the_walking_thresholds() -> None:
    """A swing peaking at 5 rad/s (a walker's) never engages the swing-relative path, even with a
    hard landing: the rolling, ringing foot-flat after it is not taken for a stance."""
    w, a, flats = _running(6, peak=4.4)  # 0.6 + 4.4 = 5 rad/s
    st, ev, _ = _stances(w, a)
    assert (ev == 1).sum() == 1 and not st[flats[0][0] :].any()


def test_a_missed_stance_is_reported_at_the_next_one() -> None:
    """Soft landings (3 g: below the engaging impact) and flat feet too short for anything: the
    foot moves for more than RUN_ENGAGE_S, the path engages, and the first stance it confirms says
    that the stride it closes spans a missed one; later stances do not."""
    from limbd.estimator.stance import RUN_ENGAGE_S

    w, a, flats = _running(6, impact_g=3.0)
    st, ev, missed = _stances(w, a)
    confirmed = np.flatnonzero(ev == 1)
    assert len(confirmed) >= 3
    first = confirmed[1]  # after the standing start
    assert first / RATE - 0.5 >= RUN_ENGAGE_S  # nothing before the path engaged
    assert missed[first] and not missed[confirmed[2:]].any()
    later = [k for k, (lo, hi) in enumerate(flats) if lo > first]
    assert all(st[flats[k][0] : flats[k][1] + 10].any() for k in later)
