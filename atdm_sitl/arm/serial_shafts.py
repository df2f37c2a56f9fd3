"""Joint space <-> drive shafts of the SERIAL arm, as the host sees them: the same interface as
:class:`atdm_sitl.arm.transmission.Transmission` (what :class:`atdm_sitl.can.arm.ArmController`
calls), for the comparison arm whose drives sit in the joints. Pure.

The serial arm's shafts are the joints themselves (the plant's ``SERIAL_SHAFT_RATIO``): the elbow
drive turns the full elbow angle 2 th1, the wrist drives th2 and 2 th3, the roll servo th4; no motor
zero is shifted (the elbow's +-pi/2 fits the INNFOS counter). The gripper is the same cable drive as
the ATDM's. There is no tendon: a drive's current limit is its own peak torque, not a cable's
working load. ``capstan_radius_m`` is therefore the lever that turns the drive's rated (continuous)
torque into the working load :class:`~atdm_sitl.can.drivers.innfos.TensionLimit` is given
(``rated / working_load``: the current limit the host programs is the rated torque's; the peak's
is the device's own ceiling, which a limit set at it exceeds by rounding), and ``strand_tension_n``
reports shaft torque over that lever (a "tension" at the rated torque's scale).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atdm_sitl.arm.transmission import GRIPPER_CAPSTAN_RADIUS_M, ROLES, strand_tension_n

#: Shaft angle per joint angle (th1..th4) of the serial arm; the plant's serial variant steps with
#: these too (plant/plant.py SERIAL_SHAFT_RATIO).
SHAFT_RATIO = (2.0, 1.0, 2.0, 1.0)


@dataclass(frozen=True, slots=True)
class SerialShafts:
    k_gripper: float
    capstan_radius_m: tuple[float, float, float, float, float]
    lower_rad: tuple[float, float, float, float, float]
    upper_rad: tuple[float, float, float, float, float]
    zero_offset_rad: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @classmethod
    def from_vehicle(cls, vehicle) -> SerialShafts:
        lever = vehicle.qdd.rated_torque_n_m / vehicle.cable.working_load_n
        return cls(
            vehicle.gripper.finger_travel_m / GRIPPER_CAPSTAN_RADIUS_M,
            (lever, lever, lever, GRIPPER_CAPSTAN_RADIUS_M, GRIPPER_CAPSTAN_RADIUS_M),
            tuple(vehicle.arm.joints.lower_rad) + (0.0,),
            tuple(vehicle.arm.joints.upper_rad) + (1.0,),
        )

    @property
    def _ratio(self) -> np.ndarray:
        return np.array((*SHAFT_RATIO, self.k_gripper))

    def capstan_angles(self, q) -> np.ndarray:
        """q = (th1..th4, gripper opening) -> the five shaft angles (rad)."""
        return np.asarray(q, dtype=float) * self._ratio

    def joint_angles(self, phi) -> np.ndarray:
        return np.asarray(phi, dtype=float) / self._ratio

    def jacobian(self, q) -> np.ndarray:
        return np.diag(self._ratio)

    def joint_rates(self, q, phi_dot) -> np.ndarray:
        return np.asarray(phi_dot, dtype=float) / self._ratio

    def joint_forces(self, q, shaft_torque_n_m) -> np.ndarray:
        return self._ratio * np.asarray(shaft_torque_n_m, dtype=float)

    def strand_tension_n(self, shaft_torque_n_m) -> np.ndarray:
        return strand_tension_n(shaft_torque_n_m, self.capstan_radius_m)

    def check_reachable(self, q) -> str | None:
        for i, role in enumerate(ROLES):
            v = float(q[i])
            if not self.lower_rad[i] - 1e-12 <= v <= self.upper_rad[i] + 1e-12:
                return (
                    f"{role} target {v:.4f} is outside [{self.lower_rad[i]:.4f}, {self.upper_rad[i]:.4f}] (joint limit)"
                )
        return None
