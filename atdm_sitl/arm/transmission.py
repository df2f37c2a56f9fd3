"""Joint space <-> actuator (capstan) space of the ATDM's tendon transmission. Pure.

docs/model.md §5.7 and ``[tendons.*]`` of the vehicle file. ``q`` is the
four independent angles (th1, th2, th3, th4) of the kinematics plus the gripper opening in [0, 1].
Each actuator's OUTPUT shaft carries a capstan; its angle ``phi`` (rad) pulls cable ``r_capstan phi``.

- Elbow (rolling pair, elbow angle theta = 2 th1): the antagonistic lengths change by
  ``+-N_e d_e sin(theta/2)``, so dl/dtheta = (N_e d_e / 2) cos(theta/2) and
  ``phi_elbow = N_e d_e sin(th1) / R_capstan``.
- Wrist (bending direction phi = th2, bending angle theta = 2 th3, docs/model.md §3.2):
  ``dL_pitch = 2 N_w w cos(th2) sin(th3)``, ``dL_yaw = 2 N_w w sin(th2) sin(th3)``; each is one
  capstan's travel, ``phi = dL / R_capstan``.
- Roll: tau_roll = N_r R_roll T, so the cable moves N_r R_roll per radian of th4 and the XM430's
  11 mm drive capstan turns ``phi_roll = N_r R_roll th4 / R_drive``.
- The four tendon DOFs' formulas are :mod:`atdm_sitl.arm.tendon_geometry` (the plant simulates the
  same geometry); only the motor zero and the gripper are added here.
- Gripper: the fingers' cable over an 11 mm capstan (OUR CHOICE: the vehicle file has no gripper
  capstan yet); opening 1 = ``gripper.finger_travel_m`` of cable.

Generalised forces follow from virtual work: ``tau_q = J^T tau_shaft`` with ``J = dphi/dq``; the
strand tension of actuator i is ``tau_shaft_i / r_capstan_i`` (docs/model.md §5.2).

The INNFOS counter (+-128 motor revolutions, 36:1) spans only +-22.2 rad of capstan; the elbow needs
+-26.2 rad over th1 in [-pi/4, pi/4] (N_e d_e / R_c = 37.0). So the elbow's motor zero is shifted by
``zero_offset_rad`` to keep the upper limit (the stowed pose, th1 = pi/4) reachable; th1 below
``reachable_lower_rad[0]`` (about -0.51 rad) cannot be commanded in position mode. The wrist fits
(+-20.6 rad).

The cables' stiffness, k_cable = EA / free length of a tendon (:func:`cable_stiffness_n_m`), is the one
the plant simulates and the design tool reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from atdm_sitl.arm.tendon_geometry import TendonGeometry

ROLES = ("elbow", "wrist_pitch", "wrist_yaw", "wrist_roll", "gripper")
#: OUR CHOICE: the gripper's cable capstan radius (same 11 mm as every drive capstan).
GRIPPER_CAPSTAN_RADIUS_M = 0.011
#: INNFOS position counter limit used for the fit (the driver's margin: 127 of 128 R).
INNFOS_COUNTER_R = 127.0


def cable_stiffness_n_m(vehicle, joint: Literal["elbow", "wrist", "roll"]) -> float:
    """k_cable = EA / L_free of one tendon of ``joint`` (N/m): EA = ``cable.axial_rigidity_n``, L_free =
    ``tendons.<joint>.free_length_m``, the run from the base capstan to the joint."""
    return vehicle.cable.axial_rigidity_n / getattr(vehicle.tendons, joint).free_length_m


def strand_tension_n(shaft_torque_n_m, capstan_radius_m) -> np.ndarray:
    """The tension a shaft torque puts in a strand wound on a capstan of the given radius."""
    return np.abs(np.asarray(shaft_torque_n_m, dtype=float)) / np.asarray(capstan_radius_m)


@dataclass(frozen=True, slots=True)
class Transmission:
    k_elbow: float  # N_e d_e / R_c (rad of capstan per unit sin th1)
    k_wrist: float  # 2 N_w w / R_c
    k_roll: float  # N_r R_roll / R_drive
    k_gripper: float  # finger_travel / R_gripper (rad per unit opening)
    capstan_radius_m: tuple[float, float, float, float, float]
    zero_offset_rad: tuple[float, float, float, float, float]
    lower_rad: tuple[float, float, float, float, float]
    upper_rad: tuple[float, float, float, float, float]
    reachable_lower_rad: tuple[float, float, float, float, float]
    reachable_upper_rad: tuple[float, float, float, float, float]
    geometry: TendonGeometry

    @classmethod
    def from_vehicle(cls, vehicle) -> Transmission:
        e, w, r = vehicle.tendons.elbow, vehicle.tendons.wrist, vehicle.tendons.roll
        geometry = TendonGeometry.from_tendons(vehicle.tendons)
        k_e, k_w, k_r = geometry.capstan_ratios
        k_g = vehicle.gripper.finger_travel_m / GRIPPER_CAPSTAN_RADIUS_M
        lo = tuple(vehicle.arm.joints.lower_rad) + (0.0,)
        hi = tuple(vehicle.arm.joints.upper_rad) + (1.0,)
        span = INNFOS_COUNTER_R * 2 * math.pi / vehicle.qdd.gear_ratio  # capstan rad either side
        # Elbow: phi = k_e sin th1 - offset must stay within +-span over the reachable range.
        phi_hi = k_e * math.sin(hi[0])
        offset_e = max(0.0, phi_hi - span)
        low_sin = max(-1.0, (offset_e - span) / k_e)
        reach_lo = list(lo)
        reach_hi = list(hi)
        reach_lo[0] = max(lo[0], math.asin(low_sin))
        reach_hi[0] = min(hi[0], math.asin(min(1.0, (offset_e + span) / k_e)))
        return cls(
            k_e,
            k_w,
            k_r,
            k_g,
            (
                e.capstan_radius_m,
                w.capstan_radius_m,
                w.capstan_radius_m,
                r.drive_capstan_radius_m,
                GRIPPER_CAPSTAN_RADIUS_M,
            ),
            (offset_e, 0.0, 0.0, 0.0, 0.0),
            lo,
            hi,
            tuple(reach_lo),
            tuple(reach_hi),
            geometry,
        )

    # ------------------------------------------------------------------ positions
    def capstan_angles(self, q) -> np.ndarray:
        """q = (th1, th2, th3, th4, gripper opening) -> 5 output-shaft angles (rad), motor zero applied."""
        q = np.asarray(q, dtype=float)
        phi = np.append(self.geometry.capstan_angles(q[:4]), self.k_gripper * q[4])
        return phi - np.asarray(self.zero_offset_rad)

    def joint_angles(self, phi) -> np.ndarray:
        """Inverse of :meth:`capstan_angles` (th2 in [-pi/2, pi/2]; th2 = 0 when the wrist is straight)."""
        p = np.asarray(phi, dtype=float) + np.asarray(self.zero_offset_rad)
        return np.append(self.geometry.joint_angles(p[:4]), p[4] / self.k_gripper)

    # ------------------------------------------------------------------ rates and forces
    def jacobian(self, q) -> np.ndarray:
        """dphi/dq (5 x 5)."""
        J = np.zeros((5, 5))
        J[:4, :4] = (
            self.geometry.path_change_jacobian_m(np.asarray(q, dtype=float)[:4])
            / np.array(self.geometry.capstan_radii_m)[:, None]
        )
        J[4, 4] = self.k_gripper
        return J

    def joint_rates(self, q, phi_dot) -> np.ndarray:
        """Least-squares inverse of the Jacobian (the wrist direction rate is undefined when straight)."""
        J = self.jacobian(q)
        return np.linalg.lstsq(J, np.asarray(phi_dot, dtype=float), rcond=1e-9)[0]

    def joint_forces(self, q, shaft_torque_n_m) -> np.ndarray:
        """Generalised forces on q from the actuators' output torques: J^T tau."""
        return self.jacobian(q).T @ np.asarray(shaft_torque_n_m, dtype=float)

    def strand_tension_n(self, shaft_torque_n_m) -> np.ndarray:
        return strand_tension_n(shaft_torque_n_m, self.capstan_radius_m)

    def check_reachable(self, q) -> str | None:
        """None if q can be commanded, else why not (the arm controller raises LimitError with it)."""
        for i, role in enumerate(ROLES):
            v = float(q[i])
            if not self.reachable_lower_rad[i] - 1e-12 <= v <= self.reachable_upper_rad[i] + 1e-12:
                why = "joint limit" if not self.lower_rad[i] <= v <= self.upper_rad[i] else "INNFOS position counter"
                return (
                    f"{role} target {v:.4f} is outside [{self.reachable_lower_rad[i]:.4f}, "
                    f"{self.reachable_upper_rad[i]:.4f}] ({why})"
                )
        return None
