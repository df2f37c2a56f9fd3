"""Frame conventions, in one place.

The MuJoCo world is **NWU** (x North, y West, z Up) and every MuJoCo body frame is **FLU**
(x Forward, y Left, z Up). MAVLink and PX4 speak **NED** (world) and **FRD** (body). NWU was chosen
over ENU because both the world and the body conversions are then the same 180-degree rotation about
x, ``D = diag(1, -1, -1)``, and yaw zero faces North in both conventions, so no heading offset exists.

    v_ned = D v_nwu        v_frd = D v_flu        R_ned_frd = D R_nwu_flu D

MuJoCo quaternions are (w, x, y, z); so are the ones returned here (MAVLink uses the same order).
No other module converts between these frames; rotation and quaternion algebra itself (matrices,
products, Euler angles) is :mod:`atdm_sitl.rotations`.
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


def rot_nwu_flu_to_ned_frd(rot_nwu_flu: np.ndarray) -> np.ndarray:
    """Attitude matrix (body FLU -> world NWU) converted to (body FRD -> world NED)."""
    return FLIP_YZ @ np.asarray(rot_nwu_flu, dtype=float) @ FLIP_YZ


def quat_nwu_flu_to_ned_frd(q_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo body quaternion (FLU in NWU) to the PX4 attitude quaternion (FRD in NED).

    Conjugating by a rotation of pi about x maps (w, x, y, z) to (w, x, -y, -z).
    """
    return np.multiply(q_wxyz, _QUAT_FLIP)


quat_ned_frd_to_nwu_flu = quat_nwu_flu_to_ned_frd  # also an involution
