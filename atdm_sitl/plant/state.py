"""Typed values the plant hands to the layers above it (sensors, bridge, recording, studies).

All world quantities are NED and all body quantities FRD (converted once, in :mod:`atdm_sitl.frames`),
so nothing above the plant ever sees MuJoCo's NWU/FLU frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(slots=True)
class VehicleTruth:
    """Ground truth of the UAV body at one instant of simulation time. Treat it as immutable; it is
    not frozen because one is built every sensor tick, and a frozen dataclass's ``__init__`` (one
    ``object.__setattr__`` per field) is several times dearer than a plain one (bench/RESULTS.md).

    ``position_ned_m`` is the IMU site relative to the world origin (the home position, on the
    ground); ``specific_force_frd_m_s2`` is what an ideal accelerometer at the IMU site reads
    (about (0, 0, -9.81) level at rest); rates are the body's angular velocity in FRD.
    """

    time_us: int
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    acceleration_ned_m_s2: np.ndarray
    quat_ned_frd: np.ndarray  # (w, x, y, z): rotates FRD vectors into NED
    angular_velocity_frd_rad_s: np.ndarray
    specific_force_frd_m_s2: np.ndarray
    on_ground: bool

    @property
    def rotation_ned_frd(self) -> np.ndarray:
        from atdm_sitl.rotations import to_matrix

        return to_matrix(self.quat_ned_frd)


@dataclass(frozen=True, slots=True)
class ArmState:
    """The arm's four independent angles (rad) and rates, and the gripper opening in [0, 1]."""

    angles_rad: np.ndarray
    rates_rad_s: np.ndarray
    gripper_opening: float


@dataclass(frozen=True, slots=True)
class MountWrench:
    """The interaction wrench at the arm mount, as the UAV feels it (the coupling disturbance).

    Measured by MuJoCo force/torque sensors at the mount site; expressed in body FRD about the
    UAV's centre of mass: ``force_frd_n`` is the force the arm exerts on the UAV, ``torque_frd_n_m``
    its moment about the UAV COM.
    """

    time_us: int
    force_frd_n: np.ndarray
    torque_frd_n_m: np.ndarray


@dataclass(frozen=True, slots=True)
class RotorState:
    """Per-rotor angular speed (rad/s), thrust (N) and yaw reaction moment (N m, about body z FRD)."""

    omega_rad_s: np.ndarray
    thrust_n: np.ndarray
    yaw_moment_frd_n_m: np.ndarray
