"""Quaternion algebra in the autopilot's convention: (w, x, y, z), Hamilton product, ``q`` rotates
body FRD vectors into world NED (``v_ned = q * v_frd * q^-1``), the same as PX4's ``matrix::Quatf``
and :mod:`atdm_sitl.frames`. Pure functions on numpy arrays; shared by estimation and control.
"""

from __future__ import annotations

import math

import numpy as np

from atdm_sitl.frames import matrix_to_quat_wxyz, quat_wxyz_to_matrix

__all__ = ["multiply", "conjugate", "exp_map", "from_two_vectors", "yaw_of", "from_yaw", "to_matrix",
           "from_matrix", "canonical", "rotation_angle_rad"]

to_matrix = quat_wxyz_to_matrix
from_matrix = matrix_to_quat_wxyz


def multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product p (x) q (apply q first, then p)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ])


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
    a = src / np.linalg.norm(src)
    b = dst / np.linalg.norm(dst)
    cr = np.cross(a, b)
    dt = float(a @ b)
    if dt < -1.0 + 1e-9:
        # Opposite vectors: half a turn about any axis perpendicular to src.
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return np.array([0.0, *axis])
    q = np.array([1.0 + dt, *cr])
    return q / np.linalg.norm(q)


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
