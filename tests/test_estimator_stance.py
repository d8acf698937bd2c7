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
