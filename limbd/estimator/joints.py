"""Functional joint-centre calibration (ankle, knee) from the two adjacent sensors' motion.

Why: the paper (and our alignment) takes a segment's long axis as the gravity direction while
standing, but a standing shank leans forward and a standing thigh backward by several degrees
(the knee is slightly flexed), and the sensor sits at an unknown spot: a 7° error in the shank axis
moves the knee by 5 cm. The joint centre is the one point that moves identically with both
segments, so with both orientations known in the world frame (Seel et al., 2012, linear form):

    R1 (a1 + Γ1 o1) = R2 (a2 + Γ2 o2),   Γ = [ω̇]× + [ω]×²

(``a`` specific force, gravity cancels), linear in the joint position ``o_i`` in each sensor frame.
Samples are buffered while the leg moves and solved once by least squares (numpy, a few ms, once
per calibration: amortised O(1)). For a hinge the position along the hinge axis is not observable;
the minimum-norm solution is taken (Seel's choice: between the two sensors).

Results used by ``chain.KinematicChain``: the ankle offset in the foot sensor frame, the shank long axis
``o_knee − o_ankle`` in the shank sensor frame (and its length, a check of L1), the knee in the
thigh sensor frame.
"""

from __future__ import annotations

import numpy as np


def mean_quat(q: np.ndarray) -> tuple[float, float, float, float]:
    """A representative orientation of a buffered block of quaternions (N, 4): the sign-aligned
    mean, normalised (q and −q are the same rotation, so each row is flipped to the middle row's
    hemisphere first). Why not a proper average: the block spans ≤ a few seconds of one segment's
    motion and only an axis is carried through it."""
    ref = q[len(q) // 2]
    qq = np.where((q @ ref)[:, None] < 0, -q, q).mean(axis=0)
    qq /= np.linalg.norm(qq)
    return (float(qq[0]), float(qq[1]), float(qq[2]), float(qq[3]))


def _rotmats(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def _skew(v: np.ndarray) -> np.ndarray:
    s = np.zeros((len(v), 3, 3))
    s[:, 0, 1], s[:, 0, 2] = -v[:, 2], v[:, 1]
    s[:, 1, 0], s[:, 1, 2] = v[:, 2], -v[:, 0]
    s[:, 2, 0], s[:, 2, 1] = -v[:, 1], v[:, 0]
    return s


def solve_joint(
    q1: np.ndarray,
    w1: np.ndarray,
    a1: np.ndarray,
    q2: np.ndarray,
    w2: np.ndarray,
    a2: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Joint position in sensor 1 and sensor 2 frames, and the RMS residual (m/s²).

    ``q*`` (N, 4) sensor->world, ``w*`` (N, 3) bias-corrected rates (rad/s), ``a*`` (N, 3)
    specific force (m/s²), all sampled together at ``dt``. Rows at both ends are dropped (ω̇ is
    a central difference).
    """
    wd1 = (w1[2:] - w1[:-2]) / (2 * dt)
    wd2 = (w2[2:] - w2[:-2]) / (2 * dt)
    r1, r2 = _rotmats(q1[1:-1]), _rotmats(q2[1:-1])
    s1, s2 = _skew(w1[1:-1]), _skew(w2[1:-1])
    g1 = _skew(wd1) + s1 @ s1
    g2 = _skew(wd2) + s2 @ s2
    m1 = r1 @ g1
    m2 = r2 @ g2
    a = np.concatenate([m1, -m2], axis=2).reshape(-1, 6)
    b = (np.einsum("nij,nj->ni", r2, a2[1:-1]) - np.einsum("nij,nj->ni", r1, a1[1:-1])).reshape(-1)
    x, *_ = np.linalg.lstsq(a, b, rcond=1e-6)
    res = float(np.sqrt(np.mean((a @ x - b) ** 2)))
    return x[:3], x[3:], res


def hinge_axis(q1: np.ndarray, w1: np.ndarray, q2: np.ndarray, w2: np.ndarray) -> np.ndarray:
    """Dominant axis of the relative rotation of segment 2 w.r.t. 1, in sensor 1's frame (unit).

    The principal eigenvector of Σ ω_rel ω_relᵀ: knee flexion and ankle dorsiflexion dominate
    walking, so this is the anatomical flexion axis (sign arbitrary).
    """
    r1, r2 = _rotmats(q1), _rotmats(q2)
    w2_in_1 = np.einsum("nji,njk,nk->ni", r1, r2, w2)
    rel = w1 - w2_in_1
    vals, vecs = np.linalg.eigh(rel.T @ rel)
    return vecs[:, int(np.argmax(vals))]


class JointBuffer:
    """Per-sample buffer of (q, ω, a) for every worn segment while the leg moves."""

    __slots__ = ("data", "n", "need")

    def __init__(self, segments: tuple[str, ...], need: int) -> None:
        self.data: dict[str, list[tuple[float, ...]]] = {s: [] for s in segments}
        self.n = 0
        self.need = need

    def clear(self) -> None:
        """Drop what is buffered (the solve needs contiguous samples); ``need`` stays."""
        for rows in self.data.values():
            rows.clear()
        self.n = 0

    def push(self, rows: dict[str, tuple[float, ...]]) -> bool:
        """Add one sample (q 4 + ω 3 + a 3 floats per segment); True when enough are buffered."""
        for s, r in rows.items():
            self.data[s].append(r)
        self.n += 1
        return self.n >= self.need

    def arrays(self, seg: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = np.asarray(self.data[seg], dtype=float)
        return d[:, 0:4], d[:, 4:7], d[:, 7:10]
