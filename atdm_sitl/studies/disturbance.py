"""The coupling disturbance: the wrench the arm exerts on the UAV, modelled analytically.

Two models live here.

**The complete model** (:func:`coupling_wrench`). Every body of the arm subtree (the base with the
actuators it carries, the seven MD-H links, the serial arm's actuators in the links, the atdm
capstans) is a rigid body i of mass m_i. Newton-Euler for the whole subtree gives the wrench it
exerts on the UAV, about the UAV centre of mass O (all vectors in body axes)::

    F   = sum_i m_i (g - a_i)
    tau = sum_i [ r_i x m_i (g - a_i) - dH_i/dt ],   dH_i/dt = I_i alpha_i + Omega_i x (I_i Omega_i)

with r_i the COM of body i from O, a_i its inertial acceleration, Omega_i / alpha_i its inertial
angular velocity / acceleration and I_i its inertia about its COM in body axes. Internal forces
(joint torques, tendon tensions, the coupling constraints) cancel in the sum, which is why only the
motion enters. Link poses come from the MD-H chain (:func:`atdm_sitl.arm.kinematics.mdh_transform`)
on the ACTUAL seven hinge angles (the virtual joint pairs are separate hinges held by soft
constraints), velocities and accelerations by the usual outward recursion. The gravity term is
kept apart (:class:`CouplingWrench`): without it the wrench is the pure inertial coupling of the motion.

Mass properties come from the vehicle file (:func:`arm_mass_model`), not from the MuJoCo model, so
the comparison with the measured mount wrench also checks the generated MJCF:

* links: mass and diagonal inertia of the vehicle file, COM per ``arm.link_com``
  (:func:`atdm_sitl.plant.mjcf_arm.link_com_in_frame`); link 7 includes the gripper, as in the paper's
  mass table. The plant splits two 10 g fingers off it and places them 4.5 cm beyond frame 7, 2.6 cm
  apart from the axis when open; that is the model's only approximation (measured in working
  condition 1: 0.06 % RMS with midpoint COMs, up to 1.4 % with COMs at the frame origins, where the
  fingers sit farthest from the lumped COM; with the fingers placed as the MJCF does, 1e-4);
* ``serial``: each actuator's mass and inertia at the point
  :func:`atdm_sitl.plant.mjcf.serial_actuator_sites` names; the rest of the base static;
* ``atdm``: the whole base (1.899 kg, every actuator) static at ``base.com_m``, plus the four
  capstans, whose drives' angular momentum J_rotor G psi_dot (the rotor spins G times the capstan;
  the rest of the reflected inertia J_rotor G^2 is joint-space armature that reacts nothing) turns
  about body y (the plant's capstan axis): dH/dt = J_rotor G psi_ddot y. The capstan motion is read from the
  plant (MuJoCo's capstan qvel/qacc) or, for a commanded trajectory, from the tendon geometry
  (:func:`capstan_motion`, docs/model.md §5.7; cable stretch neglected). The geometry applied to the ACTUAL
  joint accelerations is not good enough: they carry the cable-mode vibration the capstans on their
  servos do not follow, and the torque would be off by 5 % RMS (33 % without gravity).
  Note that a geared motor's housing physically feels the rotor's momentum rate J_rotor G psi_ddot,
  not J_rotor G^2 psi_ddot: the plant (and hence this model) overstates that term by the gear ratio,
  and the sign of the capstans' sense relative to the links is the plant's free choice.
  :func:`capstan_reaction_share` reports its size (working condition 1: ~1/3 of the atdm's inertial
  torque).
* the serial arm's rotor inertia is a MuJoCo joint armature in the plant: it has no body and
  exerts no reaction on the UAV, so it is not in this model either.

UAV motion (:class:`UavMotion`) is general; working condition 1 uses :meth:`UavMotion.fixed`.

**The paper's formula** (docs/model.md §7.1) (:func:`reference_disturbance`), as printed, evaluated in body axes.
With the UAV held still every term of the printed F_dis contains the UAV's angular rate or
acceleration, so F_dis vanishes identically (docs/paper-inconsistencies.md §4); the complete expression has the extra
term -(m_UAV + m_MAN) r_oc_ddot = -sum m_i a_i, reported beside it as ``force_completed``. The
printed tau_dis keeps only the manipulator's COM motion (m^2/m_MAN) r_oc x r_oc_ddot and drops the
links' own angular momentum and the spread of the masses about their common COM.

Frames: computed in MuJoCo's body FLU, returned in FRD through :mod:`atdm_sitl.frames`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atdm_sitl.arm.tendon_geometry import TendonGeometry
from atdm_sitl.frames import flu_to_frd
from atdm_sitl.plant.mjcf import CAPSTAN_ROLES, serial_actuator_sites
from atdm_sitl.plant.mjcf_arm import link_com_in_frame
from atdm_sitl.studies.body_kinematics import BodyKinematics as _BodyKinematics
from atdm_sitl.studies.body_kinematics import body_kinematics as _kinematics
from atdm_sitl.studies.body_kinematics import cross as _cross
from atdm_sitl.vehicle.config import LinkConfig, TendonsConfig, VehicleConfig

#: The atdm plant's capstans turn about body y (FLU) (:func:`atdm_sitl.plant.mjcf._build_capstans`).
CAPSTAN_AXIS_FLU = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True, slots=True)
class RigidBody:
    """One rigid body of the arm subtree.

    ``link`` 0..6 attaches it to MD-H link 1..7 (COM and inertia in that link's frame); -1 fixes it
    to the UAV (COM in body FLU about the UAV COM, inertia in body axes).
    """

    name: str
    link: int
    mass_kg: float
    com_m: np.ndarray
    inertia_kg_m2: np.ndarray


@dataclass(frozen=True, slots=True)
class ArmMassModel:
    """Everything the complete model needs to know about one arm variant."""

    variant: str
    links: tuple[LinkConfig, ...]
    mount_position_flu_m: np.ndarray
    mount_rotation_flu: np.ndarray
    bodies: tuple[RigidBody, ...]
    #: Reacting drive inertia J_rotor G of the elbow, pitch, yaw, roll capstans (atdm), else ().
    capstan_inertias_kg_m2: tuple[float, ...]
    tendons: TendonsConfig
    uav_mass_kg: float
    uav_inertia_kg_m2: np.ndarray

    @property
    def mass_kg(self) -> float:
        """m_MAN: the whole arm subtree (base, actuators, links)."""
        return float(sum(b.mass_kg for b in self.bodies))

    @property
    def moving_mass_kg(self) -> float:
        return float(sum(b.mass_kg for b in self.bodies if b.link >= 0))


def arm_mass_model(vehicle: VehicleConfig, variant: str) -> ArmMassModel:
    """Mass properties of the ``atdm`` or ``serial`` arm from the vehicle file (see module docstring)."""
    if variant not in ("atdm", "serial"):
        raise ValueError(f"variant must be 'atdm' or 'serial', got {variant!r}")
    arm = vehicle.arm
    r0 = arm.mount_rotation()
    p0 = np.asarray(arm.mount_position_m, dtype=float)
    bodies = [
        RigidBody(lk.name, i, lk.mass_kg, link_com_in_frame(vehicle, i), np.diag(lk.inertia_kg_m2))
        for i, lk in enumerate(arm.links)
    ]
    base_mass = vehicle.base.mass_kg
    caps: tuple[float, ...] = ()
    if variant == "serial":
        for role, (link, point) in serial_actuator_sites(vehicle).items():
            m_a = vehicle.actuator_mass_kg(role)
            i_a = np.diag(vehicle.actuator_inertia_kg_m2(role))
            base_mass -= m_a
            if link < 0:  # on the fixed upper-arm segment, given in MD-H frame 0
                bodies.append(RigidBody(f"{role}_actuator", -1, m_a, p0 + r0 @ point, r0 @ i_a @ r0.T))
            else:
                bodies.append(RigidBody(f"{role}_actuator", link, m_a, np.asarray(point, dtype=float), i_a))
    else:
        caps = tuple(vehicle.drive_reaction_inertia_kg_m2(role) for role in CAPSTAN_ROLES)
    bodies.append(
        RigidBody(
            "base",
            -1,
            base_mass,
            np.asarray(vehicle.base.com_m, dtype=float),
            np.diag(vehicle.base.inertia_kg_m2) * (base_mass / vehicle.base.mass_kg),
        )
    )
    return ArmMassModel(
        variant,
        arm.links,
        p0,
        r0,
        tuple(bodies),
        caps,
        vehicle.tendons,
        vehicle.uav.mass_kg,
        np.diag(vehicle.uav.inertia_kg_m2),
    )


# ---- motion inputs -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class HingeMotion:
    """Angles (MuJoCo hinge qpos: theta_i minus its MD-H offset), rates and accelerations of the seven
    hinges (n x 7), and the capstan rates/accelerations (n x 4; atdm only, else None)."""

    q_rad: np.ndarray
    qd_rad_s: np.ndarray
    qdd_rad_s2: np.ndarray
    capstan_rate_rad_s: np.ndarray | None = None
    capstan_accel_rad_s2: np.ndarray | None = None

    @property
    def count(self) -> int:
        return self.q_rad.shape[0]


@dataclass(frozen=True, slots=True)
class UavMotion:
    """The UAV's motion, all in body FLU axes (n x 3): gravity, angular rate and acceleration, the
    inertial acceleration and velocity of its COM."""

    gravity_flu_m_s2: np.ndarray
    omega_flu_rad_s: np.ndarray
    omega_dot_flu_rad_s2: np.ndarray
    accel_flu_m_s2: np.ndarray
    velocity_flu_m_s: np.ndarray

    @classmethod
    def fixed(cls, count: int, gravity_m_s2: float) -> UavMotion:
        """Held still and level (working condition 1): gravity along body -z (FLU)."""
        z = np.zeros((count, 3))
        g = np.zeros((count, 3))
        g[:, 2] = -gravity_m_s2
        return cls(g, z, z, z, z)


def capstan_motion(
    tendons: TendonsConfig, th: np.ndarray, th_dot: np.ndarray, th_ddot: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capstan angles, rates and accelerations (n x 4) that keep every cable at pretension while the
    joint moves (th ... n x 4), from the tendon geometry of docs/model.md §5.7 (the same path changes as
    :meth:`atdm_sitl.arm.tendon_geometry.TendonGeometry.capstan_angles`, differentiated analytically):

    psi_e = N_e d_e sin(th1) / r_e;  psi_p = 2 N_w w cos(th2) sin(th3) / r_w;
    psi_y = 2 N_w w sin(th2) sin(th3) / r_w;  psi_r = N_r R_roll th4 / r_r.
    """
    th, th_dot, th_ddot = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (th, th_dot, th_ddot))
    k_e, k_w, k_r = TendonGeometry.from_tendons(tendons).capstan_ratios
    t1, t2, t3, t4 = th.T
    d1, d2, d3, d4 = th_dot.T
    a1, a2, a3, a4 = th_ddot.T
    s1, c1, s2, c2, s3, c3 = np.sin(t1), np.cos(t1), np.sin(t2), np.cos(t2), np.sin(t3), np.cos(t3)
    psi = np.column_stack([k_e * s1, k_w * c2 * s3, k_w * s2 * s3, k_r * t4])
    psi_d = np.column_stack(
        [k_e * c1 * d1, k_w * (-s2 * s3 * d2 + c2 * c3 * d3), k_w * (c2 * s3 * d2 + s2 * c3 * d3), k_r * d4]
    )
    psi_dd = np.column_stack(
        [
            k_e * (c1 * a1 - s1 * d1**2),
            k_w * (-s2 * s3 * a2 + c2 * c3 * a3 - c2 * s3 * d2**2 - c2 * s3 * d3**2 - 2 * s2 * c3 * d2 * d3),
            k_w * (c2 * s3 * a2 + s2 * c3 * a3 - s2 * s3 * d2**2 - s2 * s3 * d3**2 + 2 * c2 * c3 * d2 * d3),
            k_r * a4,
        ]
    )
    return psi, psi_d, psi_dd


def hinge_motion_from_angles(
    model: ArmMassModel, th: np.ndarray, th_dot: np.ndarray, th_ddot: np.ndarray
) -> HingeMotion:
    """Hinge motion of a perfectly coupled arm moving the independent angles th (n x 4) — e.g. the
    commanded trajectory — with the capstans where the tendon geometry puts them."""
    s = _coupling_matrix(model.links)
    caps = capstan_motion(model.tendons, th, th_dot, th_ddot) if model.capstan_inertias_kg_m2 else None
    return HingeMotion(
        th @ s.T, th_dot @ s.T, th_ddot @ s.T, None if caps is None else caps[1], None if caps is None else caps[2]
    )


def _coupling_matrix(links: tuple[LinkConfig, ...]) -> np.ndarray:
    # d(hinge q) / d(th): the same map as kinematics.coupling_matrix, on the model's own links.
    s = np.zeros((len(links), 4))
    for i, lk in enumerate(links):
        s[i, lk.theta_source] = lk.theta_sign
    return s


# ---- the complete model --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class WrenchSeries:
    """A wrench on the UAV over time: force (N) and torque about the UAV COM (N m), body FRD (n x 3)."""

    force_frd_n: np.ndarray
    torque_frd_n_m: np.ndarray

    def minus(self, other: WrenchSeries) -> WrenchSeries:
        """Sample-wise difference (``other`` may be one sample, e.g. a static wrench)."""
        return WrenchSeries(self.force_frd_n - other.force_frd_n, self.torque_frd_n_m - other.torque_frd_n_m)

    def window(self, mask: np.ndarray) -> WrenchSeries:
        return WrenchSeries(self.force_frd_n[mask], self.torque_frd_n_m[mask])

    @property
    def force_magnitude_n(self) -> np.ndarray:
        return np.linalg.norm(self.force_frd_n, axis=1)

    @property
    def torque_magnitude_n_m(self) -> np.ndarray:
        return np.linalg.norm(self.torque_frd_n_m, axis=1)


@dataclass(frozen=True, slots=True)
class CouplingWrench:
    """The complete model's wrench on the UAV, split into what gravity adds and everything else.

    ``weight``: sum m_i g and sum r_i x m_i g (the subtree's weight where its bodies are);
    ``inertial``: -sum m_i a_i and -sum (r_i x m_i a_i + dH_i/dt), with the UAV's own motion in a_i.
    """

    inertial: WrenchSeries
    weight: WrenchSeries

    @property
    def total(self) -> WrenchSeries:
        return WrenchSeries(
            self.inertial.force_frd_n + self.weight.force_frd_n,
            self.inertial.torque_frd_n_m + self.weight.torque_frd_n_m,
        )

    def with_gravity(self, include_gravity: bool) -> WrenchSeries:
        return self.total if include_gravity else self.inertial


def coupling_wrench(model: ArmMassModel, motion: HingeMotion, uav: UavMotion) -> CouplingWrench:
    """The wrench the arm subtree exerts on the UAV (FRD, about the UAV COM): the complete model."""
    return _coupling(model, motion, uav, _kinematics(model, motion))


def coupling_and_reference(
    model: ArmMassModel, motion: HingeMotion, uav: UavMotion
) -> tuple[CouplingWrench, ReferenceDisturbance]:
    """:func:`coupling_wrench` and :func:`reference_disturbance` of one motion (kinematics computed once)."""
    kin = _kinematics(model, motion)
    return _coupling(model, motion, uav, kin), _reference(model, motion, uav, kin)


def _coupling(model: ArmMassModel, motion: HingeMotion, uav: UavMotion, kin: list[_BodyKinematics]) -> CouplingWrench:
    w, dw, a_b, g = uav.omega_flu_rad_s, uav.omega_dot_flu_rad_s2, uav.accel_flu_m_s2, uav.gravity_flu_m_s2
    force, torque = np.zeros_like(g), np.zeros_like(g)
    f_weight, t_weight = np.zeros_like(g), np.zeros_like(g)
    for k in kin:
        a_in = a_b + _cross(dw, k.r) + _cross(w, _cross(w, k.r)) + 2 * _cross(w, k.v) + k.a
        f = -k.mass_kg * a_in
        big_omega = w + k.omega
        big_alpha = dw + k.alpha + _cross(w, k.omega)
        dh = np.einsum("nij,nj->ni", k.inertia, big_alpha) + _cross(
            big_omega, np.einsum("nij,nj->ni", k.inertia, big_omega)
        )
        force += f
        torque += _cross(k.r, f) - dh
        fw = k.mass_kg * g
        f_weight += fw
        t_weight += _cross(k.r, fw)
    if model.capstan_inertias_kg_m2:
        if motion.capstan_accel_rad_s2 is None or motion.capstan_rate_rad_s is None:
            raise ValueError("the atdm model needs the capstan motion (HingeMotion.capstan_*)")
        torque -= _capstan_momentum_rate(model, motion, w, dw)
    return CouplingWrench(
        WrenchSeries(flu_to_frd(force), flu_to_frd(torque)), WrenchSeries(flu_to_frd(f_weight), flu_to_frd(t_weight))
    )


def _capstan_momentum_rate(model: ArmMassModel, motion: HingeMotion, w: np.ndarray, dw: np.ndarray) -> np.ndarray:
    # Isotropic capstan inertia J (as the plant builds it): dH/dt = J (w_dot + psi_ddot y + w x psi_dot y).
    j = np.asarray(model.capstan_inertias_kg_m2)
    y = CAPSTAN_AXIS_FLU
    spin_rate = motion.capstan_rate_rad_s @ j
    spin_acc = motion.capstan_accel_rad_s2 @ j
    return dw * j.sum() + spin_acc[:, None] * y + _cross(w, spin_rate[:, None] * y)


def capstan_reaction_share(model: ArmMassModel, motion: HingeMotion) -> np.ndarray:
    """Magnitude (n,) of the capstans' reaction torque J_out psi_ddot on a still UAV (N m); zero for serial."""
    if not model.capstan_inertias_kg_m2:
        return np.zeros(motion.count)
    z = np.zeros((motion.count, 3))
    return np.linalg.norm(_capstan_momentum_rate(model, motion, z, z), axis=1)


# ---- the paper's formula (docs/model.md §7.1) ------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ReferenceDisturbance:
    """The paper's formula (docs/model.md §7.1) evaluated in body axes (FRD): the printed F_dis and tau_dis, and the force with the
    missing -(m_UAV + m_MAN) r_oc_ddot term added (``force_completed``). Also r_oc (FRD, m)."""

    force_printed_frd_n: np.ndarray
    force_completed_frd_n: np.ndarray
    torque_printed_frd_n_m: np.ndarray
    #: The gravity term of the printed tau_dis, m r_oc x R_B^T g e3 (subtract it to exclude gravity).
    torque_gravity_frd_n_m: np.ndarray
    r_oc_frd_m: np.ndarray


def reference_disturbance(model: ArmMassModel, motion: HingeMotion, uav: UavMotion) -> ReferenceDisturbance:
    """F_dis and tau_dis exactly as the paper prints them (docs/model.md §7.1), in body axes.

    Readings of the printed symbols (the rest verbatim): m = m_UAV + m_MAN with m_MAN the whole arm
    subtree (base included, so r_oc is the COM of UAV + arm from the UAV COM); R_B is dropped (the
    result stays in body axes, where the mount sensor measures); R_B^T (g e3 - vdot_b) is the gravity
    minus the UAV's inertial acceleration in body axes; R_B pdot_B is the UAV's velocity in body axes.
    """
    return _reference(model, motion, uav, _kinematics(model, motion))


def _reference(
    model: ArmMassModel, motion: HingeMotion, uav: UavMotion, kin: list[_BodyKinematics]
) -> ReferenceDisturbance:
    m_man = model.mass_kg
    m = model.uav_mass_kg + m_man
    # np.asarray: sum() of arrays is an array (the chain has bodies), typed as possibly the int 0.
    r_oc = np.asarray(sum(k.mass_kg * k.r for k in kin)) / m
    r_oc_d = np.asarray(sum(k.mass_kg * k.v for k in kin)) / m
    r_oc_dd = np.asarray(sum(k.mass_kg * k.a for k in kin)) / m
    eye = np.eye(3)
    i_man = np.zeros((motion.count, 3, 3))
    i_man_dot = np.zeros((motion.count, 3, 3))
    for k in kin:
        rr = np.einsum("ni,ni->n", k.r, k.r)[:, None, None]
        rv = np.einsum("ni,ni->n", k.r, k.v)[:, None, None]
        i_man += k.inertia + k.mass_kg * (rr * eye - np.einsum("ni,nj->nij", k.r, k.r))
        wx = _skew(k.omega)
        i_man_dot += (
            wx @ k.inertia
            - k.inertia @ wx
            + k.mass_kg * (2 * rv * eye - np.einsum("ni,nj->nij", k.v, k.r) - np.einsum("ni,nj->nij", k.r, k.v))
        )
    w, dw = uav.omega_flu_rad_s, uav.omega_dot_flu_rad_s2
    v_b = uav.velocity_flu_m_s
    cross = _cross
    f_printed = -m * (cross(w, cross(w, r_oc)) + cross(dw, r_oc) + 2 * cross(w, r_oc_d))
    f_completed = f_printed - m * r_oc_dd
    mv = lambda mat, vec: np.einsum("nij,nj->ni", mat, vec)
    tau = (
        m * (cross(r_oc, uav.gravity_flu_m_s2 - uav.accel_flu_m_s2) + cross(r_oc_dd, v_b))
        - mv(np.broadcast_to(model.uav_inertia_kg_m2, i_man.shape), dw)
        - cross(w, mv(i_man, w))
        - mv(i_man_dot, w)
        - (m**2 / m_man)
        * (cross(r_oc, r_oc_dd) + cross(w, cross(r_oc, r_oc_d)) + cross(v_b, r_oc_d) + cross(v_b, cross(w, r_oc_d)))
    )
    tau_g = m * cross(r_oc, uav.gravity_flu_m_s2)
    return ReferenceDisturbance(
        flu_to_frd(f_printed), flu_to_frd(f_completed), flu_to_frd(tau), flu_to_frd(tau_g), flu_to_frd(r_oc)
    )


def _skew(v: np.ndarray) -> np.ndarray:
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


__all__ = [
    "ArmMassModel",
    "CouplingWrench",
    "HingeMotion",
    "ReferenceDisturbance",
    "RigidBody",
    "UavMotion",
    "WrenchSeries",
    "arm_mass_model",
    "capstan_motion",
    "capstan_reaction_share",
    "coupling_and_reference",
    "coupling_wrench",
    "hinge_motion_from_angles",
    "reference_disturbance",
]
