"""The vehicle description: frozen dataclasses, one per TOML table, and what follows from them.

:mod:`.loader` reads a vehicle file into them (strictly: every key required, none unknown). The
packaged default is ``atdm_sitl/vehicle/atdm.toml``; users pass their own with ``--vehicle``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

Vec3 = tuple[float, float, float]
ActuatorKind = Literal["qdd_ne30_36", "xm430_w350"]
#: The five arm actuators in the order the plant, drivers and studies use.
ACTUATOR_ROLES = ("elbow", "wrist_pitch", "wrist_yaw", "wrist_roll", "gripper")


@dataclass(frozen=True, slots=True)
class UavConfig:
    mass_kg: float
    inertia_kg_m2: Vec3
    body_half_size_m: Vec3
    gear_foot_positions_m: tuple[Vec3, ...]
    gear_foot_radius_m: float


@dataclass(frozen=True, slots=True)
class RotorConfig:
    arm_length_m: float
    angles_deg: tuple[float, ...]
    directions: tuple[int, ...]
    height_m: float
    max_thrust_n: float
    max_omega_rad_s: float
    moment_coefficient_m: float
    time_constant_up_s: float
    time_constant_down_s: float
    propeller_radius_m: float

    @property
    def count(self) -> int:
        return len(self.angles_deg)

    @property
    def thrust_coefficient_n_s2(self) -> float:
        """k_f in thrust = k_f omega^2."""
        return self.max_thrust_n / self.max_omega_rad_s**2

    def positions_frd_m(self) -> np.ndarray:
        """Rotor hub positions (count x 3) in body FRD about the UAV COM (what CA_ROTORn_P* hold)."""
        a = np.radians(self.angles_deg)
        return np.column_stack(
            [self.arm_length_m * np.cos(a), self.arm_length_m * np.sin(a), np.full(len(a), -self.height_m)]
        )

    def positions_flu_m(self) -> np.ndarray:
        return self.positions_frd_m() * np.array([1.0, -1.0, -1.0])


@dataclass(frozen=True, slots=True)
class BaseConfig:
    mass_kg: float
    inertia_kg_m2: Vec3
    com_m: Vec3
    half_size_m: Vec3


@dataclass(frozen=True, slots=True)
class LinkConfig:
    """One modified D-H row; theta_i = theta_sign * th[theta_source] + theta_offset_rad."""

    name: str
    alpha_rad: float
    a_m: float
    d_m: float
    theta_source: int
    theta_sign: int
    theta_offset_rad: float
    mass_kg: float
    inertia_kg_m2: Vec3


@dataclass(frozen=True, slots=True)
class JointsConfig:
    names: tuple[str, ...]
    lower_rad: tuple[float, ...]
    upper_rad: tuple[float, ...]
    damping_n_m_s_rad: float


@dataclass(frozen=True, slots=True)
class ArmConfig:
    mount_position_m: Vec3
    mount_x_axis: Vec3
    mount_z_axis: Vec3
    link_com: Literal["midpoint", "origin"]
    theta6_sign: int
    links: tuple[LinkConfig, ...]
    joints: JointsConfig
    stow_angles_rad: tuple[float, ...]

    def mount_rotation(self) -> np.ndarray:
        """Rotation of MD-H frame 0 in the UAV body frame (columns x0, y0, z0 in FLU)."""
        x = np.asarray(self.mount_x_axis, dtype=float)
        z = np.asarray(self.mount_z_axis, dtype=float)
        return np.column_stack([x, np.cross(z, x), z])


@dataclass(frozen=True, slots=True)
class GripperConfig:
    finger_travel_m: float
    finger_mass_kg: float
    max_force_n: float


@dataclass(frozen=True, slots=True)
class CableConfig:
    diameter_m: float
    breaking_load_n: float
    axial_rigidity_n: float
    working_load_n: float
    pretension_n: float


@dataclass(frozen=True, slots=True)
class ElbowTendonConfig:
    windings: int
    rolling_radius_m: float
    offset_m: float
    capstan_radius_m: float
    free_length_m: float


@dataclass(frozen=True, slots=True)
class WristTendonConfig:
    windings: int
    offset_m: float
    capstan_radius_m: float
    free_length_m: float


@dataclass(frozen=True, slots=True)
class RollTendonConfig:
    capstan_radius_m: float
    drive_capstan_radius_m: float
    planetary_ratio: int
    free_length_m: float


@dataclass(frozen=True, slots=True)
class TendonsConfig:
    elbow: ElbowTendonConfig
    wrist: WristTendonConfig
    roll: RollTendonConfig


@dataclass(frozen=True, slots=True)
class ActuatorAssignment:
    role: str
    kind: ActuatorKind
    bus: str
    device_id: int


@dataclass(frozen=True, slots=True)
class QddModelConfig:
    variant: Literal["standard", "lite"]
    mass_kg: float
    inertia_kg_m2: Vec3
    gear_ratio: float
    torque_constant_n_m_a: float
    rated_torque_n_m: float
    peak_torque_n_m: float
    rotor_inertia_kg_m2: float


@dataclass(frozen=True, slots=True)
class Xm430ModelConfig:
    mass_kg: float
    inertia_kg_m2: Vec3
    gear_ratio: float
    stall_torque_n_m: float
    rotor_inertia_kg_m2: float


@dataclass(frozen=True, slots=True)
class SerialArmConfig:
    actuator_placement: Literal["link_com", "joint"]


@dataclass(frozen=True, slots=True)
class EnvironmentConfig:
    gravity_m_s2: float
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float


@dataclass(frozen=True, slots=True)
class VehicleConfig:
    source: str
    uav: UavConfig
    rotors: RotorConfig
    base: BaseConfig
    arm: ArmConfig
    gripper: GripperConfig
    cable: CableConfig
    tendons: TendonsConfig
    actuators: tuple[ActuatorAssignment, ...]
    qdd: QddModelConfig
    xm430: Xm430ModelConfig
    serial_arm: SerialArmConfig
    environment: EnvironmentConfig

    def actuator(self, role: str) -> ActuatorAssignment:
        for a in self.actuators:
            if a.role == role:
                return a
        raise KeyError(f"no actuator role {role!r}; roles: {', '.join(ACTUATOR_ROLES)}")

    def drive_model(self, role: str) -> QddModelConfig | Xm430ModelConfig:
        """The actuator model (QDD or XM430) that drives ``role``."""
        return self.qdd if self.actuator(role).kind == "qdd_ne30_36" else self.xm430

    def reflected_inertia_kg_m2(self, role: str) -> float:
        """Rotor inertia seen at the output shaft, J_rotor G^2: what the driven shaft must accelerate."""
        mdl = self.drive_model(role)
        return mdl.rotor_inertia_kg_m2 * mdl.gear_ratio**2

    def drive_reaction_inertia_kg_m2(self, role: str) -> float:
        """J_rotor G: the rotor's angular momentum per unit output rate (it spins G times faster than the
        output). Accelerating the drive reacts J_rotor G psi_ddot on the housing, not J_rotor G^2."""
        mdl = self.drive_model(role)
        return mdl.rotor_inertia_kg_m2 * mdl.gear_ratio

    def actuator_mass_kg(self, role: str) -> float:
        return self.qdd.mass_kg if self.actuator(role).kind == "qdd_ne30_36" else self.xm430.mass_kg

    def actuator_inertia_kg_m2(self, role: str) -> Vec3:
        return self.qdd.inertia_kg_m2 if self.actuator(role).kind == "qdd_ne30_36" else self.xm430.inertia_kg_m2

    @property
    def moving_arm_mass_kg(self) -> float:
        return sum(link.mass_kg for link in self.arm.links)

    @property
    def total_mass_kg(self) -> float:
        """UAV + base (with every actuator) + moving links: the same for the atdm and serial variants."""
        return self.uav.mass_kg + self.base.mass_kg + self.moving_arm_mass_kg
