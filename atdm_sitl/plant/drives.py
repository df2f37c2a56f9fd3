"""Arm drives: what turns the four driven shafts of the arm.

A drive sees only its shafts (angle and rate at the output, after the gearbox) and returns output
torques, the interface a real servo drive has. For the atdm variant the shafts are the base capstans;
for the serial variant they are the joints themselves (elbow = full elbow angle 2 th1, wrist
direction th2, wrist bend 2 th3, roll th4).

:class:`ServoDrive` is the ideal drive used until the CAN device models are attached: a cascaded
position/velocity servo per shaft with the drive's torque limit and no speed limit (an ideal torque
source, as the issue asks for until the device models replace it). The CAN layer supplies a drive with the
same interface, backed by the byte-faithful INNFOS and Dynamixel device models.

The servo law is one compiled function (:func:`atdm_sitl.plant.step_kernel.servo_torques_n_m`) on the
drive's per-shaft records of gains and state (:attr:`ServoDrive.shafts`): the plant's compiled step
calls it directly for a :class:`ServoDrive`, and :meth:`ServoDrive.output_torques_n_m` (the
:class:`ArmDrive` interface) calls the same function.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from atdm_sitl.plant.step_kernel import SERVO, plain, servo_torques_n_m


class ArmDrive(Protocol):
    def output_torques_n_m(
        self, dt_s: float, shaft_angles_rad: Sequence[float], shaft_rates_rad_s: Sequence[float]
    ) -> Sequence[float]:
        """Torques (N m) on the four shafts for the next physics step (called every physics step)."""
        ...

    def set_shaft_targets(self, shaft_angles_rad: np.ndarray) -> None: ...


@dataclass(frozen=True, slots=True)
class ServoGains:
    """Cascaded position -> velocity servo per shaft.

    ``position_gain_1_s`` (rad/s per rad) turns the position error into a velocity command; the
    velocity loop (``inertia_kg_m2`` x ``velocity_bandwidth_rad_s``, plus an integrator for steady
    loads such as gravity) turns it into torque, limited to ``torque_limit_n_m``. The velocity command
    is also limited to what the torque limit can stop within the remaining error,
    v <= sqrt(2 a |e|) with a = half the torque-limited deceleration: a saturated move then arrives
    without overshoot, as a drive's profile generator would make it.
    """

    position_gain_1_s: np.ndarray
    velocity_bandwidth_rad_s: np.ndarray
    inertia_kg_m2: np.ndarray
    torque_limit_n_m: np.ndarray

    @classmethod
    def for_inertia(cls, inertia_kg_m2: np.ndarray, bandwidth_hz: float, torque_limit_n_m: np.ndarray) -> ServoGains:
        """Velocity loop at ``bandwidth_hz``, position loop a quarter of it (well damped cascade)."""
        w = 2 * np.pi * bandwidth_hz
        j = np.asarray(inertia_kg_m2, dtype=float)
        return cls(np.full_like(j, w / 4), np.full_like(j, w), j, np.asarray(torque_limit_n_m, dtype=float))


class ServoDrive:
    """Ideal position servos (see :class:`ServoGains`), evaluated every physics step.

    ``shafts``: one :data:`~atdm_sitl.plant.step_kernel.SERVO` record per shaft, the gains the servo law
    reads and its state (``target_rad``, ``integral_rad``), which :func:`servo_torques_n_m` and the
    plant's compiled step update in place."""

    def __init__(self, gains: ServoGains, initial_targets_rad: Sequence[float] | np.ndarray) -> None:
        self.gains = g = gains
        self.shafts = np.zeros(len(g.position_gain_1_s), SERVO)
        self.shafts["kp_1_s"] = g.position_gain_1_s
        self.shafts["kv_n_m_s"] = g.inertia_kg_m2 * g.velocity_bandwidth_rad_s
        self.shafts["ki_n_m"] = g.inertia_kg_m2 * g.velocity_bandwidth_rad_s**2 / 4
        self.shafts["limit_n_m"] = g.torque_limit_n_m
        self.shafts["decel_rad_s2"] = 0.5 * g.torque_limit_n_m / g.inertia_kg_m2
        self._shaft_bytes = plain(self.shafts)
        self.set_shaft_targets(initial_targets_rad)

    @property
    def targets_rad(self) -> np.ndarray:
        return self.shafts["target_rad"].copy()

    def set_shaft_targets(self, shaft_angles_rad: Sequence[float] | np.ndarray) -> None:
        self.shafts["target_rad"] = shaft_angles_rad

    def output_torques_n_m(
        self, dt_s: float, shaft_angles_rad: Sequence[float], shaft_rates_rad_s: Sequence[float]
    ) -> list[float]:
        return servo_torques_n_m(
            self._shaft_bytes,
            dt_s,
            np.asarray(shaft_angles_rad, dtype=float),
            np.asarray(shaft_rates_rad_s, dtype=float),
        ).tolist()
