"""Arm drives: what turns the four driven shafts of the arm.

A drive sees only its shafts (angle and rate at the output, after the gearbox) and returns output
torques, the interface a real servo drive has. For the atdm variant the shafts are the base capstans;
for the serial variant they are the joints themselves (elbow = full elbow angle 2 th1, wrist
direction th2, wrist bend 2 th3, roll th4).

:class:`ServoDrive` is the ideal drive used until the CAN device models are attached: a cascaded
position/velocity servo per shaft with the drive's torque limit and no speed limit (an ideal torque
source, as the issue asks for until the device models replace it). The CAN layer supplies a drive with the
same interface, backed by the byte-faithful INNFOS and Dynamixel device models.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class ArmDrive(Protocol):
    def output_torques_n_m(self, dt_s: float, shaft_angles_rad: Sequence[float],
                           shaft_rates_rad_s: Sequence[float]) -> Sequence[float]:
        """Torques (N m) on the four shafts for the next physics step (called every physics step)."""
        ...

    def set_shaft_targets(self, shaft_angles_rad: np.ndarray) -> None:
        ...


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
    """Ideal position servos (see :class:`ServoGains`), evaluated every physics step."""

    def __init__(self, gains: ServoGains, initial_targets_rad: Sequence[float]) -> None:
        self.gains = gains
        # Scalar lists: evaluated every physics step for four shafts.
        self._kp = gains.position_gain_1_s.tolist()
        self._kv = (gains.inertia_kg_m2 * gains.velocity_bandwidth_rad_s).tolist()
        self._ki = (gains.inertia_kg_m2 * gains.velocity_bandwidth_rad_s**2 / 4).tolist()
        self._limit = gains.torque_limit_n_m.tolist()
        self._decel = (0.5 * gains.torque_limit_n_m / gains.inertia_kg_m2).tolist()
        self._targets = [float(x) for x in initial_targets_rad]
        self._integral = [0.0] * len(self._targets)

    @property
    def targets_rad(self) -> np.ndarray:
        return np.array(self._targets)

    def set_shaft_targets(self, shaft_angles_rad: Sequence[float]) -> None:
        self._targets = [float(x) for x in shaft_angles_rad]

    def output_torques_n_m(self, dt_s: float, shaft_angles_rad: Sequence[float],
                           shaft_rates_rad_s: Sequence[float]) -> list[float]:
        out = []
        integral = self._integral
        for i, target in enumerate(self._targets):
            err = target - shaft_angles_rad[i]
            v_cmd = self._kp[i] * err
            v_stop = math.sqrt(2.0 * self._decel[i] * abs(err))
            if v_cmd > v_stop:
                v_cmd = v_stop
            elif v_cmd < -v_stop:
                v_cmd = -v_stop
            v_err = v_cmd - shaft_rates_rad_s[i]
            raw = self._kv[i] * v_err + self._ki[i] * integral[i]
            lim = self._limit[i]
            if raw > lim:
                raw = lim
            elif raw < -lim:
                raw = -lim
            else:
                integral[i] += v_err * dt_s  # conditional anti-windup: integrate only while unsaturated
            out.append(raw)
        return out
