"""Quaternion algebra in the autopilot's convention: (w, x, y, z), Hamilton product, ``q`` rotates
body FRD vectors into world NED (``v_ned = q * v_frd * q^-1``), the same as PX4's ``matrix::Quatf``
and :mod:`atdm_sitl.frames`. Pure functions on numpy arrays; shared by estimation and control.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "canonical",
    "conjugate",
    "cross",
    "exp_map",
    "from_matrix",
    "from_rows",
    "from_two_vectors",
    "from_yaw",
    "multiply",
    "norm",
    "rotation_angle_rad",
    "to_matrix",
    "yaw_of",
]


def from_matrix(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix: :func:`atdm_sitl.frames.matrix_to_quat_wxyz`
    (Shepperd's method) in scalar arithmetic (:func:`from_rows`)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = rot.tolist()
    return np.array(from_rows(m00, m01, m02, m10, m11, m12, m20, m21, m22))


def from_rows(
    m00: float, m01: float, m02: float, m10: float, m11: float, m12: float, m20: float, m21: float, m22: float
) -> tuple[float, float, float, float]:
    """:func:`from_matrix` of the matrix given row by row as floats, as a (w, x, y, z) tuple (the
    controller calls it on every position-loop update: no arrays)."""
    tr = m00 + m11 + m22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    n = math.sqrt(sum(c * c for c in q))
    sign = 1.0 if q[0] >= 0 else -1.0
    return tuple(sign * c / n for c in q)


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (normalised here), the same as
    :func:`atdm_sitl.frames.quat_wxyz_to_matrix` in scalar arithmetic (this runs several times a tick)."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors; scalar arithmetic (``np.cross`` costs ~20 us a call in the 250 Hz loop)."""
    ax, ay, az = a.tolist()
    bx, by, bz = b.tolist()
    return np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])


def norm(v: np.ndarray) -> float:
    """Euclidean norm of a short vector (``math.hypot``: no numpy dispatch)."""
    return math.hypot(*v)


def multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p (x) q (apply q first, then p)."""
    pw, px, py, pz = p.tolist()
    qw, qx, qy, qz = q.tolist()
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]])


def canonical(q: np.ndarray) -> np.ndarray:
    """The same rotation with w >= 0 (the shorter way round)."""
    return -q if q[0] < 0 else q


def exp_map(rotation_vector: np.ndarray) -> np.ndarray:
    """Unit quaternion of a rotation vector (axis * angle, rad)."""
    angle = math.sqrt(float(rotation_vector @ rotation_vector))
    if angle < 1e-9:
        # Second-order series: exact to float precision for the per-tick increments we integrate.
        q = np.array([1.0, *(0.5 * rotation_vector)])
        return q / math.sqrt(float(q @ q))
    s = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), *(s * rotation_vector)])


def from_two_vectors(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The shortest rotation taking direction ``src`` onto direction ``dst`` (PX4 ``Quatf(src, dst)``)."""
    a = src / norm(src)
    b = dst / norm(dst)
    cr = cross(a, b)
    dt = float(a @ b)
    if dt < -1.0 + 1e-9:
        # Opposite vectors: half a turn about any axis perpendicular to src.
        axis = cross(a, np.array([1.0, 0.0, 0.0]))
        if norm(axis) < 1e-6:
            axis = cross(a, np.array([0.0, 1.0, 0.0]))
        axis /= norm(axis)
        return np.array([0.0, *axis])
    q = np.array([1.0 + dt, *cr])
    return q / norm(q)


def yaw_of(q: np.ndarray) -> float:
    """ZYX yaw (rad) of q."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def from_yaw(yaw_rad: float) -> np.ndarray:
    return np.array([math.cos(0.5 * yaw_rad), 0.0, 0.0, math.sin(0.5 * yaw_rad)])


def rotation_angle_rad(p: np.ndarray, q: np.ndarray) -> float:
    """The angle of the rotation between two attitudes (rad, in [0, pi])."""
    d = abs(float(np.dot(p, q))) / (np.linalg.norm(p) * np.linalg.norm(q))
    return 2.0 * math.acos(min(1.0, d))
