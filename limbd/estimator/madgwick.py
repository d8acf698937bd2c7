"""Madgwick gradient-descent orientation filter (paper eqs. 6-10), unrolled scalar Python.

One gradient step per sample, exactly the classic filter of Madgwick et al. 2011 as implemented
by ``ahrs.filters.Madgwick.updateIMU`` / ``updateMARG`` (the unit test holds us to 1e-12 against
it). Deliberate differences from ``ahrs``, both because a daemon must not fail silently:

* ``ahrs`` returns ``q`` unchanged when ‖gyr‖ = 0 (no accelerometer correction at all). We still
  apply the gravity/magnetic correction: a perfectly still, bias-compensated gyro is exactly
  when the accelerometer is most trustworthy.
* ``ahrs.updateMARG`` silently falls back to the IMU update when ‖mag‖ = 0. We never call the
  MARG step with an unusable field; the caller (``orientation.SegmentOrientation``) decides and reports
  ``mag_used`` in the pose.

Why scalar: numpy calls on 3- and 4-vectors cost ~1 µs each; this step is ~2 µs in total.
"""

from __future__ import annotations

import math

from limbd.estimator.quat import Quat


def madgwick_step(
    q: Quat,
    gx: float,
    gy: float,
    gz: float,
    ax: float,
    ay: float,
    az: float,
    beta: float,
    dt: float,
    mag: tuple[float, float, float] | None = None,
) -> Quat:
    """THE Madgwick step: gyro integration (eqs. 6-7) plus one normalised gradient step (eq. 10)
    against gravity, and against the earth field when ``mag`` is given (eq. 8, 6 rows).

    ``beta = 0`` (or a zero accelerometer reading) is the gyro integration alone. ``mag`` must be
    non-zero (the caller checks); the reference field b = [bx, 0, bz] is the measured field rotated
    into the world frame with the a-priori q, so world x = magnetic north.
    """
    qw, qx, qy, qz = q
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    qw /= n
    qx /= n
    qy /= n
    qz /= n
    dw = 0.5 * (-qx * gx - qy * gy - qz * gz)
    dx = 0.5 * (qw * gx + qy * gz - qz * gy)
    dy = 0.5 * (qw * gy - qx * gz + qz * gx)
    dz = 0.5 * (qw * gz + qx * gy - qy * gx)
    an = math.sqrt(ax * ax + ay * ay + az * az)
    if an > 0.0 and beta > 0.0:
        ax /= an
        ay /= an
        az /= an
        f1 = 2.0 * (qx * qz - qw * qy) - ax
        f2 = 2.0 * (qw * qx + qy * qz) - ay
        f3 = 2.0 * (0.5 - qx * qx - qy * qy) - az
        g0 = -2.0 * qy * f1 + 2.0 * qx * f2
        g1 = 2.0 * qz * f1 + 2.0 * qw * f2 - 4.0 * qx * f3
        g2 = -2.0 * qw * f1 + 2.0 * qz * f2 - 4.0 * qy * f3
        g3 = 2.0 * qx * f1 + 2.0 * qy * f2
        if mag is not None:
            m0, m1, m2, m3 = _field_gradient(qw, qx, qy, qz, mag)
            g0 += m0
            g1 += m1
            g2 += m2
            g3 += m3
        gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2 + g3 * g3)
        if gn > 0.0:
            gn = beta / gn
            dw -= gn * g0
            dx -= gn * g1
            dy -= gn * g2
            dz -= gn * g3
    qw += dw * dt
    qx += dx * dt
    qy += dy * dt
    qz += dz * dt
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    return (qw / n, qx / n, qy / n, qz / n)


def _field_gradient(
    qw: float, qx: float, qy: float, qz: float, mag: tuple[float, float, float]
) -> tuple[float, float, float, float]:
    """The earth-field rows' part of the objective's gradient (eq. 8, rows 4-6) at unit q."""
    mx, my, mz = mag
    mn = math.sqrt(mx * mx + my * my + mz * mz)
    mx /= mn
    my /= mn
    mz /= mn
    # h = q (0, m) q*  (field in the world frame)
    tw = -qx * mx - qy * my - qz * mz
    tx = qw * mx + qy * mz - qz * my
    ty = qw * my - qx * mz + qz * mx
    tz = qw * mz + qx * my - qy * mx
    hx = -tw * qx + tx * qw - ty * qz + tz * qy
    hy = -tw * qy + tx * qz + ty * qw - tz * qx
    hz = -tw * qz - tx * qy + ty * qx + tz * qw
    bx = math.sqrt(hx * hx + hy * hy)
    bz = hz
    qx2 = qx * qx
    qy2 = qy * qy
    qz2 = qz * qz
    f4 = 2.0 * bx * (0.5 - qy2 - qz2) + 2.0 * bz * (qx * qz - qw * qy) - mx
    f5 = 2.0 * bx * (qx * qy - qw * qz) + 2.0 * bz * (qw * qx + qy * qz) - my
    f6 = 2.0 * bx * (qw * qy + qx * qz) + 2.0 * bz * (0.5 - qx2 - qy2) - mz
    return (
        -2.0 * bz * qy * f4 + (-2.0 * bx * qz + 2.0 * bz * qx) * f5 + (2.0 * bx * qy) * f6,
        2.0 * bz * qz * f4 + (2.0 * bx * qy + 2.0 * bz * qw) * f5 + (2.0 * bx * qz - 4.0 * bz * qx) * f6,
        (-4.0 * bx * qy - 2.0 * bz * qw) * f4
        + (2.0 * bx * qx + 2.0 * bz * qz) * f5
        + (2.0 * bx * qw - 4.0 * bz * qy) * f6,
        (-4.0 * bx * qz + 2.0 * bz * qx) * f4 + (-2.0 * bx * qw + 2.0 * bz * qy) * f5 + 2.0 * bx * qx * f6,
    )


def madgwick_imu(
    q: Quat, gx: float, gy: float, gz: float, ax: float, ay: float, az: float, beta: float, dt: float
) -> Quat:
    """``ahrs.filters.Madgwick.updateIMU``'s step (``madgwick_step`` without a field)."""
    return madgwick_step(q, gx, gy, gz, ax, ay, az, beta, dt)


def madgwick_marg(
    q: Quat,
    gx: float,
    gy: float,
    gz: float,
    ax: float,
    ay: float,
    az: float,
    mx: float,
    my: float,
    mz: float,
    beta: float,
    dt: float,
) -> Quat:
    """``ahrs.filters.Madgwick.updateMARG``'s step (``madgwick_step`` with the field)."""
    return madgwick_step(q, gx, gy, gz, ax, ay, az, beta, dt, (mx, my, mz))
