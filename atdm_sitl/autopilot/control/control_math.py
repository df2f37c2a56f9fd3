"""PX4's ``ControlMath`` and ``AttitudeControl`` pieces the cascade uses: tilt limit, body z + yaw to
attitude, the attitude error to a body-rate setpoint, and the first-order low-pass factor.

The ``*_components`` forms (plain floats in and out) are what the controller calls per frame; the
array forms are for callers and tests.
"""

from __future__ import annotations

import math

import numpy as np

from atdm_sitl import rotations as quat
from atdm_sitl.autopilot.control import kernel as kn


def lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    if cutoff_hz <= 0.0:
        return 1.0
    return dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))


def limit_tilt_components(zx: float, zy: float, zz: float, max_angle_rad: float) -> tuple[float, float, float]:
    angle = math.acos(min(1.0, max(-1.0, zz)))
    if angle <= max_angle_rad:
        return zx, zy, zz
    n = math.hypot(zx, zy)
    if n < 1e-9:
        return 0.0, 0.0, 1.0
    s = math.sin(max_angle_rad) / n
    return zx * s, zy * s, math.cos(max_angle_rad)


def limit_tilt(body_z: np.ndarray, max_angle_rad: float) -> np.ndarray:
    """PX4 ``ControlMath::limitTilt`` about world down (0, 0, 1): body z within max_angle of it."""
    zx, zy, zz = body_z.tolist()
    return np.array(limit_tilt_components(zx, zy, zz, max_angle_rad))


def body_z_to_attitude_components(zx: float, zy: float, zz: float, yaw_rad: float) -> tuple:
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    cx, cy = -math.sin(yaw_rad), math.cos(yaw_rad)  # y_C = (-sin yaw, cos yaw, 0)
    xx, xy, xz = cy * zz, -cx * zz, cx * zy - cy * zx  # y_C x body_z
    if zz < 0.0:
        xx, xy, xz = -xx, -xy, -xz
    if abs(zz) < 1e-6:
        xx, xy, xz = 0.0, 0.0, 1.0
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx  # body_z x body_x
    return quat.from_rows(xx, yx, zx, xy, yy, zy, xz, yz, zz)  # the matrix with columns x, y, z


def body_z_to_attitude(body_z: np.ndarray, yaw_rad: float) -> np.ndarray:
    """PX4 ``ControlMath::bodyzToAttitude``: the attitude (quaternion) with this body z axis and yaw."""
    zx, zy, zz = body_z.tolist()
    return np.array(body_z_to_attitude_components(zx, zy, zz, yaw_rad))


def _xyz(v: np.ndarray) -> tuple[float, float, float]:
    x, y, z = np.asarray(v, dtype=float).tolist()
    return x, y, z


def attitude_rate_setpoint(
    q: np.ndarray,
    q_sp: np.ndarray,
    gains: np.ndarray,
    yaw_weight: float,
    e_z: np.ndarray | None = None,
    e_z_d: np.ndarray | None = None,
) -> np.ndarray:
    """PX4 ``AttitudeControl::update``: body rate setpoint (rad/s) from the attitude error, correcting
    the thrust direction first and the heading with weight ``yaw_weight``. ``e_z``/``e_z_d`` (the body
    z axes of q and q_sp in NED) may be passed when the caller has them."""
    q0, q1, q2, q3 = np.asarray(q, dtype=float).tolist()
    s0, s1, s2, s3 = np.asarray(q_sp, dtype=float).tolist()
    if e_z is None:
        e_z = quat.to_matrix(q)[:, 2]
    if e_z_d is None:
        e_z_d = quat.to_matrix(q_sp)[:, 2]
    return np.array(
        kn.attitude_rate_setpoint(
            q0,
            q1,
            q2,
            q3,
            s0,
            s1,
            s2,
            s3,
            *_xyz(e_z),
            *_xyz(e_z_d),
            *_xyz(gains),
            float(yaw_weight),
        )
    )
