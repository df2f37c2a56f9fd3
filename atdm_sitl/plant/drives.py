"""Arm drives: what turns the four driven shafts of the arm.

A drive sees only its shafts (angle and rate at the output, after the gearbox) and returns output
torques, the interface a real servo drive has. For the atdm variant the shafts are the base capstans;
for the serial variant they are the joints themselves (elbow = full elbow angle 2 th1, wrist
direction th2, wrist bend 2 th3, roll th4).

:class:`ServoDrive` is the ideal drive used until the CAN device models are attached: a PID
position servo per shaft with the drive's torque limit. The CAN layer supplies a drive with the
same interface, backed by the byte-faithful INNFOS and Dynamixel device models.
"""

from __future__ import annotations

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
    """PID position loop per shaft; torque_limit_n_m is the drive's (or the cable's) output limit."""

    kp_n_m_rad: np.ndarray
    ki_n_m_rad_s: np.ndarray
    kd_n_m_s_rad: np.ndarray
    torque_limit_n_m: np.ndarray

    @classmethod
    def for_inertia(cls, inertia_kg_m2: np.ndarray, bandwidth_hz: float, torque_limit_n_m: np.ndarray) -> ServoGains:
        """Critically damped PD at the given bandwidth plus a slow integrator (a fifth of it)."""
        w = 2 * np.pi * bandwidth_hz
        j = np.asarray(inertia_kg_m2, dtype=float)
        return cls(j * w**2, j * w**3 / 5, 2 * j * w, np.asarray(torque_limit_n_m, dtype=float))


class ServoDrive:
    """Ideal position servos: torque = clip(kp e + ki int(e) - kd rate), with anti-windup."""

    def __init__(self, gains: ServoGains, initial_targets_rad: Sequence[float]) -> None:
        self.gains = gains
        # Scalar lists: evaluated every physics step for four shafts.
        self._kp = gains.kp_n_m_rad.tolist()
        self._ki = gains.ki_n_m_rad_s.tolist()
        self._kd = gains.kd_n_m_s_rad.tolist()
        self._limit = gains.torque_limit_n_m.tolist()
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
            raw = self._kp[i] * err + self._ki[i] * integral[i] - self._kd[i] * shaft_rates_rad_s[i]
            lim = self._limit[i]
            if raw > lim:
                raw = lim
            elif raw < -lim:
                raw = -lim
            else:
                integral[i] += err * dt_s  # conditional anti-windup: integrate only while unsaturated
            out.append(raw)
        return out
