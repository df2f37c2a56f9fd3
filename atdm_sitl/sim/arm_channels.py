"""The one mapping from PX4 output channels to the plant's commands (motors, arm joints, gripper).

HIL_ACTUATOR_CONTROLS carries 16 channels (0-based here; PX4 numbers outputs from 1):

======== ============= ============================== =========================================
channel  PX4 output    airframe function              meaning
======== ============= ============================== =========================================
0..5     MAIN 1..6     101..106 (Motor 1..6)          rotor commands in [0, 1], PX4 motor order
6..9     MAIN 7..10    301..304 (Offboard Actuator    joint targets th1..th4 (elbow, wrist pitch,
                       Set 1..4)                      wrist yaw, wrist roll), u in [-1, 1]
10       MAIN 11       305 (Offboard Actuator Set 5)  gripper opening, u in [-1, 1]
======== ============= ============================== =========================================

Joint mapping, piecewise linear with **u = 0 at the stow pose** (``vehicle.arm.stow_angles_rad``):
``th = stow + u (upper - stow)`` for u >= 0 and ``th = stow + u (stow - lower)`` for u < 0, so
u = -1 / +1 reach the joint limits. PX4 sends zeros while disarmed (and offboard actuators default
to zero), so a disarmed or idle vehicle holds the stowed arm that clears the ground; zero is never
"arm straight down into the ground". Gripper: ``opening = (u + 1) / 2`` (0 closed, 1 open).
Non-finite values (unassigned outputs) count as 0; values are clipped to their ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atdm_sitl.vehicle.config import VehicleConfig

MOTOR_CHANNELS = slice(0, 6)
JOINT_CHANNELS = slice(6, 10)
GRIPPER_CHANNEL = 10
#: First PX4 output (1-based) that carries the arm; the airframe file uses these numbers.
FIRST_ARM_OUTPUT = JOINT_CHANNELS.start + 1
#: PX4 output functions of the arm channels: Offboard Actuator Set 1..5.
ARM_OUTPUT_FUNCTIONS = (301, 302, 303, 304, 305)
_INF = float("inf")


@dataclass(frozen=True, slots=True)
class PlantCommand:
    rotor_commands: np.ndarray  # (6,), [0, 1]
    joint_targets_rad: np.ndarray  # (4,)
    gripper_opening: float  # [0, 1]


class ArmChannelMap:
    """Turns one 16-channel control vector into motor, joint and gripper commands."""

    def __init__(self, vehicle: VehicleConfig) -> None:
        joints = vehicle.arm.joints
        self.lower_rad = np.asarray(joints.lower_rad, dtype=float)
        self.upper_rad = np.asarray(joints.upper_rad, dtype=float)
        self.stow_rad = np.asarray(vehicle.arm.stow_angles_rad, dtype=float)
        self.rotor_count = vehicle.rotors.count
        self._span_up = self.upper_rad - self.stow_rad
        self._span_down = self.stow_rad - self.lower_rad

    def joint_targets(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if not np.isfinite(u).all():
            u = np.nan_to_num(u, nan=0.0, posinf=0.0, neginf=0.0)
        u = np.clip(u, -1.0, 1.0)
        return self.stow_rad + u * np.where(u >= 0, self._span_up, self._span_down)

    def channels_for(self, joint_targets_rad: np.ndarray, gripper_opening: float) -> np.ndarray:
        """The inverse: channel values (6..10) that command the given targets (for peers and tests)."""
        th = np.clip(np.asarray(joint_targets_rad, dtype=float), self.lower_rad, self.upper_rad)
        up, down = self.upper_rad - self.stow_rad, self.stow_rad - self.lower_rad
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(
                th >= self.stow_rad,
                np.where(up > 0, (th - self.stow_rad) / up, 0.0),
                np.where(down > 0, (th - self.stow_rad) / down, 0.0),
            )
        return np.concatenate([u, [2.0 * float(np.clip(gripper_opening, 0.0, 1.0)) - 1.0]])

    def rotor_commands(self, controls: np.ndarray, armed: bool) -> np.ndarray:
        """Channels 0..5 clipped to [0, 1]; zeros while disarmed or where not finite."""
        if not armed:
            return np.zeros(self.rotor_count)
        # Scalar Python on six values (once per tick): numpy's nan_to_num/clip cost more than the work.
        # Finite values clip to [0, 1]; NaN and +-inf become 0 (an unassigned output is off).
        return np.array(
            [
                (v if v <= 1.0 else (1.0 if v != _INF else 0.0)) if v >= 0.0 else 0.0
                for v in controls[MOTOR_CHANNELS].tolist()
            ]
        )

    def arm_command(self, controls: np.ndarray) -> tuple[np.ndarray, float]:
        """(joint targets in rad, gripper opening in [0, 1]) from channels 6..10."""
        g = float(controls[GRIPPER_CHANNEL])
        grip = (min(1.0, max(-1.0, g)) + 1.0) / 2.0 if np.isfinite(g) else 0.5
        return self.joint_targets(controls[JOINT_CHANNELS]), grip

    def command(self, controls: np.ndarray, armed: bool) -> PlantCommand:
        c = np.asarray(controls, dtype=float)
        targets, grip = self.arm_command(c)
        return PlantCommand(self.rotor_commands(c, armed), targets, grip)
