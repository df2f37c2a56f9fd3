"""Rotations and quaternions, the one module for Python code.

Convention (the same as PX4's ``matrix::Quatf`` and MuJoCo's quaternion order): quaternions are
(w, x, y, z), the Hamilton product, and a quaternion ``q`` rotates vectors of the frame it describes
into the reference frame (``v_ned = q * v_frd * q^-1`` for the autopilot's attitude). Which frames
those are (NED/FRD, MuJoCo's NWU/FLU) and the conversions between them are :mod:`atdm_sitl.frames`.

Pure functions on short numpy arrays (or sequences), written in scalar arithmetic: the autopilot's
loops call several of them every tick. The numba kernels that need one of these keep a private scalar
copy named ``_..._scalar`` beside them; tests/test_rotations.py checks every copy against this module
and this module against ``scipy.spatial.transform.Rotation``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "canonical",
    "conjugate",
    "cross",
    "euler_zyx_from_matrix",
    "exp_map",
    "from_matrix",
    "from_rows",
    "from_two_vectors",
    "from_yaw",
    "matrix_from_euler_zyx",
    "multiply",
    "norm",
    "rotation_angle_rad",
    "skew",
    "to_matrix",
    "yaw_matrix",
    "yaw_of",
]


def from_matrix(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method, :func:`from_rows`)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(rot, dtype=float).tolist()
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
    return (sign * q[0] / n, sign * q[1] / n, sign * q[2] / n, sign * q[3] / n)


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z), normalised here."""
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
    """a x b for 3-vectors (scalar arithmetic: the autopilot's 250 Hz loop calls it)."""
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


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    """Rz(yaw): the attitude of a level body with heading ``yaw_rad``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_zyx_from_matrix(rot: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a ZYX (yaw-pitch-roll) rotation matrix."""
    m = np.asarray(rot, dtype=float)
    pitch = float(np.arcsin(np.clip(-m[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(m[2, 1], m[2, 2]))
    yaw = float(np.arctan2(m[1, 0], m[0, 0]))
    return roll, pitch, yaw


def matrix_from_euler_zyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix: skew(a) @ b == np.cross(a, b)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
