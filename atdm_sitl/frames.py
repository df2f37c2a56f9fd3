"""Frame conventions, in one place.

The MuJoCo world is **NWU** (x North, y West, z Up) and every MuJoCo body frame is **FLU**
(x Forward, y Left, z Up). MAVLink and PX4 speak **NED** (world) and **FRD** (body). NWU was chosen
over ENU because both the world and the body conversions are then the same 180-degree rotation about
x, ``D = diag(1, -1, -1)``, and yaw zero faces North in both conventions, so no heading offset exists.

    v_ned = D v_nwu        v_frd = D v_flu        R_ned_frd = D R_nwu_flu D

MuJoCo quaternions are (w, x, y, z); so are the ones returned here (MAVLink uses the same order).
No other module converts between these frames.
"""

from __future__ import annotations

import numpy as np

#: The 180-degree rotation about x that maps NWU->NED and FLU->FRD (it is its own inverse).
FLIP_YZ = np.diag([1.0, -1.0, -1.0])
_FLIP_YZ_DIAG = np.array([1.0, -1.0, -1.0])
_FLIP_YZ_DIAG.flags.writeable = False
_QUAT_FLIP = np.array([1.0, 1.0, -1.0, -1.0])
_QUAT_FLIP.flags.writeable = False


def nwu_to_ned(v_nwu: np.ndarray) -> np.ndarray:
    """A world vector (or stack of vectors, last axis 3) from MuJoCo NWU to NED (a new array).

    Called several times per sensor tick: one ufunc on a read-only constant, no intermediate arrays."""
    return np.multiply(v_nwu, _FLIP_YZ_DIAG)  # float64: the constant is


ned_to_nwu = nwu_to_ned  # the map is an involution
flu_to_frd = nwu_to_ned
frd_to_flu = nwu_to_ned


def quat_wxyz_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat_wxyz(rot: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    m = np.asarray(rot, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def rot_nwu_flu_to_ned_frd(rot_nwu_flu: np.ndarray) -> np.ndarray:
    """Attitude matrix (body FLU -> world NWU) converted to (body FRD -> world NED)."""
    return FLIP_YZ @ np.asarray(rot_nwu_flu, dtype=float) @ FLIP_YZ


def quat_nwu_flu_to_ned_frd(q_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo body quaternion (FLU in NWU) to the PX4 attitude quaternion (FRD in NED).

    Conjugating by a rotation of pi about x maps (w, x, y, z) to (w, x, -y, -z).
    """
    return np.multiply(q_wxyz, _QUAT_FLIP)


quat_ned_frd_to_nwu_flu = quat_nwu_flu_to_ned_frd  # also an involution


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
