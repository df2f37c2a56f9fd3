"""What the controller knows of the vehicle: mass, inertia and rotor geometry, from the vehicle file.

The controller never reads the plant; it uses the same vehicle description a real autopilot's
airframe configuration would hold (PX4: CA_ROTORn_P*, CA_ROTORn_KM, and the hover thrust).

Inertia: the UAV's, the base's and the arm's links are combined about the SYSTEM centre of mass
(parallel-axis theorem) with the arm in its stow pose and each link as a point mass at its MD-H
frame origin. That ignores the links' own small inertias and the pose dependence (the arm moves the
system COM by centimetres); the rate loop's integrator, or the disturbance observer, takes up the
rest. Body axes are FRD about the UAV centre of mass (where the rotor positions are given).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atdm_sitl.arm import kinematics
from atdm_sitl.vehicle.config import VehicleConfig

_FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True, slots=True)
class VehicleModel:
    mass_kg: float
    inertia_frd_kg_m2: np.ndarray  # 3x3 about the system COM
    com_frd_m: np.ndarray  # system COM relative to the UAV COM (stow pose)
    rotor_positions_frd_m: np.ndarray  # count x 3
    rotor_directions: np.ndarray  # +1 CCW seen from above (PX4 KM > 0)
    moment_coefficient_m: float
    max_thrust_n: float  # per rotor
    gravity_m_s2: float

    @property
    def rotor_count(self) -> int:
        return len(self.rotor_directions)

    @property
    def hover_thrust_normalised(self) -> float:
        """Collective thrust / full thrust in a level hover (PX4 MPC_THR_HOVER)."""
        return self.mass_kg * self.gravity_m_s2 / (self.rotor_count * self.max_thrust_n)

    @classmethod
    def from_vehicle(cls, v: VehicleConfig) -> VehicleModel:
        masses: list[float] = []
        points: list[np.ndarray] = []
        inertias: list[np.ndarray] = []
        masses.append(v.uav.mass_kg)
        points.append(np.zeros(3))
        inertias.append(np.diag(v.uav.inertia_kg_m2))
        masses.append(v.base.mass_kg)
        points.append(_FLU_TO_FRD @ np.asarray(v.base.com_m))
        inertias.append(np.diag(v.base.inertia_kg_m2))
        mount = np.asarray(v.arm.mount_position_m)
        rot = v.arm.mount_rotation()
        for lk, frame in zip(v.arm.links, kinematics.frames(v.arm, np.asarray(v.arm.stow_angles_rad))):
            masses.append(lk.mass_kg)
            points.append(_FLU_TO_FRD @ (mount + rot @ frame[:3, 3]))
            inertias.append(np.zeros((3, 3)))
        m = np.asarray(masses)
        r = np.asarray(points)
        com = (m[:, None] * r).sum(axis=0) / m.sum()
        inertia = np.zeros((3, 3))
        for mi, ri, ii in zip(m, r, inertias):
            d = ri - com
            inertia += ii + mi * (float(d @ d) * np.eye(3) - np.outer(d, d))
        rotors = v.rotors
        return cls(
            mass_kg=float(m.sum()),
            inertia_frd_kg_m2=inertia,
            com_frd_m=com,
            rotor_positions_frd_m=rotors.positions_frd_m(),
            rotor_directions=np.asarray(rotors.directions, dtype=float),
            moment_coefficient_m=rotors.moment_coefficient_m,
            max_thrust_n=rotors.max_thrust_n,
            gravity_m_s2=v.environment.gravity_m_s2,
        )
