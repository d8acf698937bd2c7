"""Initial alignment (paper eqs. 1-3): standstill detection and the initial sensor orientation.

While the subject stands still (every worn sensor: ‖ω‖ small and the acceleration steady), the
means of acc, gyr and mag are accumulated. After ``align_time_s`` of uninterrupted stillness:

* roll/pitch from the mean gravity reading (eq. 1), yaw from the tilt-compensated magnetometer
  (eq. 1) when the field is usable, else 0 (the sensor's own x heading);
* the gyro bias is the mean rate (the subject is still); gravity is the configured local g, and
  each accelerometer's bias along gravity is ‖mean a‖ − g (``orientation.acc_bias_along_gravity``; with
  ``gravity = 0`` g is the foot's mean ‖a‖ instead, which hides that bias at rest but not in swing);
* the segment's long axis in its sensor frame is the gravity direction (shank and thigh are
  vertical while standing); the misplacement is removed by defining each segment's anatomical
  frame to coincide with the world frame at this instant (R_trans of eq. 2, applied as a fixed
  mounting rotation, see ``chain.py``).
"""

from __future__ import annotations

import math

from limbd.estimator.quat import Quat, from_euler_zyx, mag_yaw


class StillRun:
    """Accumulates one sensor's readings while it stays still; restarts on motion."""

    __slots__ = ("a0", "acc_dev", "gyr_max2", "n", "nm", "sa", "sg", "sm")

    def __init__(self, gyr_max: float, acc_dev: float) -> None:
        self.gyr_max2 = gyr_max * gyr_max
        self.acc_dev = acc_dev
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self.nm = 0
        self.sa = [0.0, 0.0, 0.0]
        self.sg = [0.0, 0.0, 0.0]
        self.sm = [0.0, 0.0, 0.0]
        self.a0: tuple[float, float, float] | None = None

    def push(
        self,
        acc: tuple[float, float, float],
        gyr: tuple[float, float, float],
        mag: tuple[float, float, float] | None,
    ) -> bool:
        """Add a sample; returns False (and restarts the run) if the sensor moved."""
        gx, gy, gz = gyr
        ax, ay, az = acc
        ok = gx * gx + gy * gy + gz * gz < self.gyr_max2
        a0 = self.a0
        if ok and a0 is not None:
            dx, dy, dz = ax - a0[0], ay - a0[1], az - a0[2]
            ok = dx * dx + dy * dy + dz * dz < self.acc_dev * self.acc_dev
        if not ok:
            self.reset()
            return False
        if a0 is None:
            self.a0 = (ax, ay, az)
        self.n += 1
        sa, sg = self.sa, self.sg
        sa[0] += ax
        sa[1] += ay
        sa[2] += az
        sg[0] += gx
        sg[1] += gy
        sg[2] += gz
        if mag is not None:
            sm = self.sm
            sm[0] += mag[0]
            sm[1] += mag[1]
            sm[2] += mag[2]
            self.nm += 1
        return True

    def means(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...] | None]:
        n = max(self.n, 1)
        acc = tuple(v / n for v in self.sa)
        gyr = tuple(v / n for v in self.sg)
        mag = tuple(v / self.nm for v in self.sm) if self.nm >= max(1, self.n // 2) else None
        return acc, gyr, mag


def initial_orientation(acc: tuple[float, ...], mag: tuple[float, ...] | None, use_mag: bool) -> tuple[Quat, bool]:
    """Sensor->nav quaternion from a still reading (eqs. 1-2); returns (q, magnetometer used).

    Nav frame: z up; x = magnetic north if the field was used, else the sensor's own x heading.
    """
    ax, ay, az = acc
    roll = math.atan2(ay, az)
    pitch = math.atan2(-ax, ay * math.sin(roll) + az * math.cos(roll))
    yaw = 0.0
    used = False
    if use_mag and mag is not None and math.sqrt(sum(m * m for m in mag)) > 0.0:
        yaw = mag_yaw(ax, ay, az, *mag)
        used = True
    return from_euler_zyx(roll, pitch, yaw), used
