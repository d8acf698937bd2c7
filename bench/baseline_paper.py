"""The reference paper's method as published, for side-by-side numbers: bare velocity reset.

Qiu et al. (IEEE TIM 2016) §III: initial alignment from the first standstill (eqs. 1-3),
Madgwick gradient descent with a fixed gain on every sample (eqs. 6-10, right-endpoint gyro;
ζ = 0.041 MARG / 0.033 IMU, Madgwick's values: the paper gives none — ``--paper-beta`` in the
accuracy bench shows the sensitivity),
stance from the acceleration-magnitude moving variance and the angular-rate energy (eqs. 16-18,
one threshold each, no hysteresis), trapezoidal strapdown (eqs. 14-15) with v := 0 during stance
and no position correction; knee = ankle + L1 · shank axis (the chain of §III-D, written cleanly).
One generosity so the comparison isolates the trajectory method: the gyro bias measured during
the alignment standstill is removed (the paper only levels the sensors).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from limbd.estimator.alignment import StillRun, initial_orientation
from limbd.estimator.config import EstimatorConfig
from limbd.estimator.madgwick import madgwick_imu, madgwick_marg
from limbd.estimator.quat import qconj, qmul, qrot
from limbd.estimator.stance import StanceDetector
from limbd.estimator.types import ImuReading


class PaperBaseline:
    """Per-sample like ``LimbEstimator`` (``update`` returns (foot_pos, knee, stride_len) or None)."""

    def __init__(
        self,
        config: EstimatorConfig,
        segments: Sequence[str],
        rate_hz: float,
        shank_length_m: float = 0.43,
        thigh_length_m: float = 0.52,
        beta_marg: float = 0.041,
        beta_imu: float = 0.033,
    ) -> None:
        self.c = config
        # the paper gives no value for ζ: Madgwick's (and ahrs') defaults, on every sample
        self.beta_marg, self.beta_imu = beta_marg, beta_imu
        self.segs = tuple(segments)
        self.dt = 1.0 / rate_hz
        self.l1 = shank_length_m
        self.det = StanceDetector(
            rate_hz,
            config.lambda_acc,
            config.lambda_gyro,
            config.window_m,
            config.window_n,
            config.sigma_omega,
            1.0,
            0.0,
            config.min_swing_s,
        )
        self.runs = {s: StillRun(config.align_gyro_max, config.align_acc_dev) for s in self.segs}
        self.align_n = max(2, round(config.align_time_s * rate_hz))
        self.aligned = False
        self.q: dict[str, tuple] = {}
        self.q0: dict[str, tuple] = {}
        self.bias: dict[str, tuple] = {}
        self.mag = False
        self.g = 9.81
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.a_prev = (0.0, 0.0, 0.0)
        self.stance_pos: tuple | None = None
        self.strides: list[dict] = []
        self.onset = 0.0
        self.yaw0 = 0.0

    def update(self, t: float, readings: Mapping[str, ImuReading]) -> dict | None:
        if not self.aligned:
            ready = True
            for s in self.segs:
                r = readings[s]
                self.runs[s].push(r.acc, r.gyr, r.mag)
                ready = ready and self.runs[s].n >= self.align_n
            f = readings.get("foot")
            if f is not None:
                self.det.update(t, math.sqrt(sum(a * a for a in f.acc)), sum(g * g for g in f.gyr))
            if ready:
                self._align(t)
            return None
        c = self.c
        out: dict = {"t": t}
        for s in self.segs:
            r = readings[s]
            b = self.bias[s]
            g = (r.gyr[0] - b[0], r.gyr[1] - b[1], r.gyr[2] - b[2])
            if self.mag and r.mag is not None:
                self.q[s] = madgwick_marg(self.q[s], *g, *r.acc, *r.mag, self.beta_marg, self.dt)
            else:
                self.q[s] = madgwick_imu(self.q[s], *g, *r.acc, self.beta_imu, self.dt)
        if "foot" in self.segs:
            r = readings["foot"]
            b = self.bias["foot"]
            g2 = sum((r.gyr[i] - b[i]) ** 2 for i in range(3))
            ev = self.det.update(t, math.sqrt(sum(a * a for a in r.acc)), g2)
            a = qrot(self.q["foot"], r.acc)
            a = (a[0], a[1], a[2] - self.g)
            v0 = list(self.v)
            for i in range(3):
                self.v[i] += 0.5 * (self.a_prev[i] + a[i]) * self.dt
            self.a_prev = a
            if self.det.stance:
                self.v = [0.0, 0.0, 0.0]  # the bare velocity reset
            for i in range(3):
                self.p[i] += 0.5 * (v0[i] + self.v[i]) * self.dt
            if ev == 1:
                if self.stance_pos is not None:
                    self.strides.append(
                        {"t_start": self.onset, "t_end": self.det.onset, "start": self.stance_pos, "end": tuple(self.p)}
                    )
                self.onset = self.det.onset
            if ev in (1, 3) or self.det.stance:
                self.stance_pos = tuple(self.p)
            out["foot"] = tuple(self.p)
            if "shank" in self.segs:
                qf = qmul(self.q["foot"], qconj(self.q0["foot"]))
                off = qrot(qf, c.ankle_offset_m)
                ankle = (self.p[0] + off[0], self.p[1] + off[1], self.p[2] + off[2])
                qs = self.q["shank"]
                axis = qrot(qs, self.u_shank)
                out["knee"] = tuple(ankle[i] + self.l1 * axis[i] for i in range(3))
                out["ankle"] = ankle
        return out

    def _align(self, t: float) -> None:
        means = {s: self.runs[s].means() for s in self.segs}
        self.mag = self.c.use_magnetometer and all(means[s][2] is not None for s in self.segs)
        for s in self.segs:
            acc, gyr, mag = means[s]
            q, _ = initial_orientation(acc, mag if self.mag else None, self.mag)
            self.q[s] = self.q0[s] = q
            self.bias[s] = gyr
        if "foot" in self.segs:
            acc = means["foot"][0]
            self.g = math.sqrt(sum(a * a for a in acc))
            w, x, y, z = self.q["foot"]
            self.yaw0 = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        if "shank" in self.segs:
            acc = means["shank"][0]
            n = math.sqrt(sum(a * a for a in acc))
            self.u_shank = tuple(a / n for a in acc)
        self.onset = t
        self.aligned = True

    def set_forward(self, yaw: float) -> None:
        self.yaw0 = yaw

    def _world(self, p: tuple) -> tuple:
        c, s = math.cos(self.yaw0), math.sin(self.yaw0)
        return (c * p[0] + s * p[1], -s * p[0] + c * p[1], p[2])
