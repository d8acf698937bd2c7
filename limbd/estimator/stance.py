"""Zero-velocity (stance) detection, paper eqs. 16-18, causal and O(1) per sample.

Two statistics on trailing windows (the paper's eq. 18 window looks N samples ahead; a daemon
cannot, so both windows end at the current sample and the stance onset is back-dated by the
window length when durations are computed):

* acceleration-magnitude moving variance (eq. 17) over M samples, A = ‖a‖/g (eq. 16);
* angular-rate energy (eq. 18) over N samples, (1/(σ_ω² N)) Σ ‖ω‖².

Both come from running sums over ring buffers (a few float operations per sample). The sums are
rebuilt from the buffer every 4096 samples so rounding cannot accumulate over a long session.

Decisions: enter stance when both statistics are below λ; leave when either exceeds
``hysteresis`` × λ; a stance counts (ZUPT applied, stride boundary) only after it lasted
``min_stance_s``; a swing shorter than ``min_swing_s`` is a glitch inside one stance (no new stride).
"""

from __future__ import annotations


class RunningWindow:
    """Mean and variance of the last ``n`` values with O(1) updates."""

    __slots__ = ("_buf", "_i", "_k", "count", "n", "s", "s2")

    def __init__(self, n: int) -> None:
        self.n = n
        self._buf = [0.0] * n
        self._i = 0
        self._k = 0
        self.count = 0
        self.s = 0.0
        self.s2 = 0.0

    def push(self, x: float) -> None:
        i = self._i
        old = self._buf[i]
        self._buf[i] = x
        self._i = i + 1 if i + 1 < self.n else 0
        if self.count < self.n:
            self.count += 1
            self.s += x
            self.s2 += x * x
        else:
            self.s += x - old
            self.s2 += x * x - old * old
        self._k += 1
        if self._k >= 4096:
            self._k = 0
            buf = self._buf[: self.count] if self.count < self.n else self._buf
            self.s = sum(buf)
            self.s2 = sum(v * v for v in buf)

    @property
    def full(self) -> bool:
        return self.count >= self.n

    def mean(self) -> float:
        return self.s / self.count if self.count else 0.0

    def var(self) -> float:
        c = self.count
        if c < 2:
            return 0.0
        m = self.s / c
        v = self.s2 / c - m * m
        return v if v > 0.0 else 0.0

    def reset(self) -> None:
        self._buf = [0.0] * self.n
        self._i = 0
        self.count = 0
        self.s = 0.0
        self.s2 = 0.0


class StanceDetector:
    """Causal foot-flat detector with hysteresis and minimum durations (see module docstring)."""

    __slots__ = (
        "_acc",
        "_cand_since",
        "_gyr",
        "_in_cand",
        "e_gyro",
        "g",
        "hyst",
        "inv_sigma2",
        "lambda_acc",
        "lambda_gyro",
        "last_end_t",
        "min_stance",
        "min_swing",
        "onset_delay",
        "stance",
        "var_acc",
    )

    def __init__(
        self,
        rate_hz: float,
        lambda_acc: float,
        lambda_gyro: float,
        window_m: int,
        window_n: int,
        sigma_omega: float,
        hysteresis: float,
        min_stance_s: float,
        min_swing_s: float,
        gravity: float = 9.81,
    ) -> None:
        m = max(2, round(window_m * rate_hz / 100.0))
        n = max(1, round(window_n * rate_hz / 100.0))
        self._acc = RunningWindow(m)
        self._gyr = RunningWindow(n)
        self.g = gravity
        self.lambda_acc = lambda_acc
        self.lambda_gyro = lambda_gyro
        self.inv_sigma2 = 1.0 / (sigma_omega * sigma_omega)
        self.hyst = hysteresis
        self.min_stance = min_stance_s
        self.min_swing = min_swing_s
        # the trailing windows see a stance start this late (half the longer window)
        self.onset_delay = 0.5 * (max(m, n) - 1) / rate_hz
        self.stance = False  # confirmed stance
        self._in_cand = False  # statistics say still (before the min-duration check)
        self._cand_since = 0.0
        self.last_end_t = -1e9
        self.var_acc = 0.0
        self.e_gyro = 0.0

    def update(self, t: float, a_norm: float, w2: float) -> int:
        """Feed ‖a‖ (m/s²) and ‖ω‖² ((rad/s)²) of one sample.

        Returns 0 (no change), 1 (a stance was just confirmed; its back-dated onset time is
        ``self.onset``), 2 (the confirmed stance just ended), 3 (a confirmed stance resumed
        after a glitch shorter than ``min_swing_s``: still the same stance).
        """
        acc = self._acc
        gyr = self._gyr
        acc.push(a_norm / self.g - 1.0)
        gyr.push(w2)
        va = acc.var()
        eg = gyr.s / gyr.count * self.inv_sigma2
        self.var_acc = va
        self.e_gyro = eg
        if self._in_cand:
            h = self.hyst
            still = va < h * self.lambda_acc and eg < h * self.lambda_gyro
        else:
            still = acc.full and va < self.lambda_acc and eg < self.lambda_gyro
        if still:
            if not self._in_cand:
                self._in_cand = True
                self._cand_since = t
            if not self.stance and t - self._cand_since >= self.min_stance:
                self.stance = True
                if self._cand_since - self.onset_delay - self.last_end_t < self.min_swing:
                    return 3
                return 1
            return 0
        self._in_cand = False
        if self.stance:
            self.stance = False
            self.last_end_t = t
            return 2
        return 0

    @property
    def onset(self) -> float:
        """Back-dated start time of the current (candidate) stance."""
        return self._cand_since - self.onset_delay
