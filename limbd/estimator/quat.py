"""Scalar quaternion helpers ([w, x, y, z], Hamilton, body->world) used on the per-sample path.

Plain tuples of floats on purpose: a numpy call on a 4-vector costs ~1 µs, the scalar
expression ~0.1 µs, and the whole 3-sensor update has a 25 µs budget.
"""

from __future__ import annotations

import math

Quat = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


def qmul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a ⊗ b (apply b first, then a, for body->world chains)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def qconj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def qnormalize(q: Quat) -> Quat:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:  # canonical hemisphere: messages compare cleanly, q and -q are the same rotation
        n = -n
    return (w / n, x / n, y / n, z / n)


def qrot(q: Quat, v: Vec3) -> Vec3:
    """Rotate v by q (q v q*), i.e. body->world for a body->world quaternion."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 q_v × v ; v' = v + w t + q_v × t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + y * tz - z * ty,
        vy + w * ty + z * tx - x * tz,
        vz + w * tz + x * ty - y * tx,
    )


def qrot_inv(q: Quat, v: Vec3) -> Vec3:
    """Rotate v by q* (world->body)."""
    return qrot((q[0], -q[1], -q[2], -q[3]), v)


def qturn(q: Quat, ix: float, iy: float, iz: float) -> Quat:
    """``q`` turned by the rotation vector (ix, iy, iz) in its own (body) frame, exactly
    (q ⊗ exp(i/2)); a rotation below 1e-12 rad leaves ``q`` as it is."""
    a = math.sqrt(ix * ix + iy * iy + iz * iz)
    if a < 1e-12:
        return q
    s = math.sin(0.5 * a) / a
    return qmul(q, (math.cos(0.5 * a), ix * s, iy * s, iz * s))


def qcol_x(q: Quat) -> Vec3:
    """First column of R(q): the body x axis in the world frame."""
    w, x, y, z = q
    return (1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y))


def qrow_z(q: Quat) -> Vec3:
    """Third row of R(q): the world z axis expressed in the body frame."""
    w, x, y, z = q
    return (2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y))


def qz(angle: float) -> Quat:
    """Rotation by ``angle`` rad about the world z axis."""
    return (math.cos(0.5 * angle), 0.0, 0.0, math.sin(0.5 * angle))


def qexp(rx: float, ry: float, rz: float) -> Quat:
    """Quaternion of the rotation vector (rx, ry, rz) (axis × angle, rad)."""
    a = math.sqrt(rx * rx + ry * ry + rz * rz)
    if a < 1e-12:
        return qnormalize((1.0, 0.5 * rx, 0.5 * ry, 0.5 * rz))
    s = math.sin(0.5 * a) / a
    return (math.cos(0.5 * a), rx * s, ry * s, rz * s)


def from_euler_zyx(roll: float, pitch: float, yaw: float) -> Quat:
    """q of R = Rz(yaw) Ry(pitch) Rx(roll) (paper eq. 2, R_trans), sensor->world."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return qnormalize(
        (
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        )
    )


def to_euler_zyx(q: Quat) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of q for R = Rz(yaw) Ry(pitch) Rx(roll)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(max(-1.0, min(1.0, s)))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def yaw_of(q: Quat) -> float:
    """Heading of the body x axis projected on the horizontal plane (rad, about world z)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def tilt_quat(ax: float, ay: float, az: float, yaw: float = 0.0) -> Quat:
    """Sensor->world q from a gravity reading (paper eq. 1 roll/pitch) and a given yaw."""
    roll = math.atan2(ay, az)
    pitch = math.atan2(-ax, ay * math.sin(roll) + az * math.cos(roll))
    return from_euler_zyx(roll, pitch, yaw)


def mag_yaw(ax: float, ay: float, az: float, mx: float, my: float, mz: float) -> float:
    """Tilt-compensated magnetic heading of the sensor x axis (paper eq. 1, z-up convention).

    Returns ψ such that Rz(ψ)Ry(θ)Rx(φ) maps the horizontal field onto +x (world x = magnetic north).
    """
    roll = math.atan2(ay, az)
    pitch = math.atan2(-ax, ay * math.sin(roll) + az * math.cos(roll))
    sr, cr, sp, cp = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch)
    return math.atan2(mz * sr - my * cr, mx * cp + my * sr * sp + mz * cr * sp)
