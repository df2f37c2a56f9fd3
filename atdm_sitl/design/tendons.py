"""Tension-amplification tendon (TAT) transmission: geometry, torque limits and stiffness (docs/model.md §5).

Two kinds of functions live here:

* **Geometry** in the design's physical angles: tendon lengths and their derivatives as functions of
  the joint angles (:func:`elbow_tendon_lengths_m`, :func:`elbow_moment_arm_m`,
  :func:`elbow_tendon_stiffnesses_n_m`, :func:`wrist_tendon_length_changes_m`,
  :func:`wrist_tendon_jacobian_m`, :func:`roll_tendon_length_change_m`). The path-change formulas
  are those of :mod:`atdm_sitl.arm.tendon_geometry` (the geometry the plant simulates), called with
  the design's angles. Lengths already contain the N windings, so a length change is what the cable
  between the base capstan and the joint sees.
* **Analytics** for ``atdm-sitl design tendons``: per joint (elbow, 2-DOF wrist, roll) the
  amplification N, the torque limit (cable- or motor-limited), the stiffness across the joint range
  and the tension per strand, each beside the single-wrap (N = 1) baseline (:func:`analyse`).

Conventions and the choices the paper leaves open (each one used once, here):

* Joint angles. The elbow angle is ``theta = 2 th1`` (each of the two virtual joints carries half);
  the wrist bends by ``theta = 2 th3`` in the direction ``phi = th2`` (docs/model.md §3.2); the roll angle is
  ``th4``. :func:`elbow_angle_rad` and :func:`wrist_bend` map the four independent angles.
* Cable stiffness. ``k_cable = EA / L_free`` per tendon, with EA = ``cable.axial_rigidity_n`` and
  L_free = ``tendons.<joint>.free_length_m`` (the run from the base capstan to the joint):
  :func:`atdm_sitl.arm.transmission.cable_stiffness_n_m`, the one the plant simulates too. A tendon of
  N windings then acts on the joint side as a spring N^2 k_cable (docs/model.md §5.2): N strands share the load and a
  joint-side displacement x stretches the cable by N x.
* Maximum tension. ``T_max`` is ``cable.working_load_n`` (the limit the drivers enforce; the breaking
  load is reported beside it as the safety margin). Antagonistic tendons carry the pretension T0;
  a tension difference dT raises one by dT/2 and lowers the other by dT/2 until it goes slack. The
  agonist reaches T_max at dT = T_max when T0 <= T_max / 2 (the paper's pretension of half the
  maximum load is exactly that edge: the antagonist goes slack as the agonist reaches T_max), else at
  dT = 2 (T_max - T0). This is the paper's ``dT = min(T_max_cable, tau_motor / R_capstan)``.
* Elbow stiffness (docs/paper-inconsistencies.md §6). The paper prints
  ``k_elbow = (N_e d_e cos(theta/2))^2 k_cable R / (4R^2 - d_e^2 sin^2(theta/2))``, which has units of N,
  not N m / rad, when k_cable is in N/m. Its denominator is ``1/L_ago + 1/L_ant`` with
  ``L = 2R -/+ d_e sin(theta/2)``: each tendon's stiffness is inversely proportional to its length in
  the joint. We keep that model and normalise it so each tendon has stiffness k_cable at theta = 0:
  ``k_i(theta) = k_cable L_i(0) / L_i(theta)``, ``k_elbow = sum_i k_i (dL_i/dtheta)^2``
  ``= (N_e d_e cos(theta/2))^2 k_cable 2R^2 / (4R^2 - d_e^2 sin^2(theta/2))`` — the printed formula times
  2R. At theta = 0 it equals the constant-stiffness result (N_e d_e)^2 k_cable / 2.
* Wrist and roll stiffness are the paper's formulas verbatim (they are dimensionally sound and
  equal ``sum_i k_cable (dL_i/dtheta)^2`` over the exported tendon geometry; a test checks that).
* The single-wrap baseline is the same formulas with N = 1: one winding on the elbow and wrist, and no
  planetary stage (N_r = 1) on the roll.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from atdm_sitl.arm import tendon_geometry as geo
from atdm_sitl.arm.transmission import cable_stiffness_n_m
from atdm_sitl.vehicle.config import (
    ElbowTendonConfig,
    RollTendonConfig,
    VehicleConfig,
    WristTendonConfig,
)

ArrayLike = float | np.ndarray
RatingLevel = Literal["peak", "rated"]


# --------------------------------------------------------------------------------------------------
# Joint-angle conventions
# --------------------------------------------------------------------------------------------------


def elbow_angle_rad(th1: ArrayLike) -> ArrayLike:
    """Elbow angle theta of the rolling pair from the independent angle th1 (each virtual joint: th1)."""
    return 2.0 * np.asarray(th1, dtype=float)


def wrist_bend(th2: ArrayLike, th3: ArrayLike) -> tuple[ArrayLike, ArrayLike]:
    """(phi, theta) of the 2-DOF wrist: bending direction phi = th2, bending angle theta = 2 th3 (docs/model.md §3.2)."""
    return np.asarray(th2, dtype=float), 2.0 * np.asarray(th3, dtype=float)


# --------------------------------------------------------------------------------------------------
# Tendon geometry in the design's physical angles (formulas: atdm_sitl.arm.tendon_geometry)
# --------------------------------------------------------------------------------------------------


def _half(theta_rad: ArrayLike) -> ArrayLike:
    """theta / 2 (the independent angle of a doubled joint), a float for a scalar."""
    half = np.asarray(theta_rad, dtype=float) / 2
    return float(half) if half.ndim == 0 else half


def elbow_tendon_lengths_m(theta_rad: ArrayLike, tendon: ElbowTendonConfig) -> tuple[ArrayLike, ArrayLike]:
    """In-joint lengths (L_ago, L_ant) of the elbow's antagonistic pair at elbow angle theta.

    ``L_ago = N_e (2R - d_e sin(theta/2))``, ``L_ant = N_e (2R + d_e sin(theta/2))`` (docs/model.md §5.3): a
    positive elbow angle shortens the agonist by the path change N_e d_e sin(theta/2)
    (:func:`~atdm_sitl.arm.tendon_geometry.elbow_path_change_m` at th1 = theta/2). The changes
    cancel, so one capstan drives both.
    """
    dl = geo.elbow_path_change_m(geo.elbow_factor_m(tendon), _half(theta_rad))
    l_0 = tendon.windings * 2 * tendon.rolling_radius_m
    return l_0 - dl, l_0 + dl


def elbow_moment_arm_m(theta_rad: ArrayLike, tendon: ElbowTendonConfig) -> ArrayLike:
    """dl/dtheta = (N_e d_e / 2) cos(theta/2) = -dL_ago/dtheta = +dL_ant/dtheta.

    Joint torque of the pair: ``tau = elbow_moment_arm_m * (T_ago - T_ant)`` (virtual work).
    """
    return geo.elbow_path_partial_m(geo.elbow_factor_m(tendon), _half(theta_rad)) / 2


def elbow_tendon_stiffnesses_n_m(
    theta_rad: ArrayLike, tendon: ElbowTendonConfig, k_cable_n_m: float
) -> tuple[ArrayLike, ArrayLike]:
    """Axial stiffness (k_ago, k_ant) of the two elbow tendons at elbow angle theta.

    Inversely proportional to each tendon's in-joint length and equal to ``k_cable_n_m`` at theta = 0
    (the model behind the paper's ``4R^2 - d_e^2 sin^2`` denominator; see the module docstring).
    """
    l_ago, l_ant = elbow_tendon_lengths_m(theta_rad, tendon)
    l_0 = 2 * tendon.windings * tendon.rolling_radius_m
    return k_cable_n_m * l_0 / l_ago, k_cable_n_m * l_0 / l_ant


def wrist_tendon_length_changes_m(
    phi_rad: ArrayLike, theta_rad: ArrayLike, tendon: WristTendonConfig
) -> tuple[ArrayLike, ArrayLike]:
    """(dL_pitch, dL_yaw): length change of the pitch and yaw tendons for bend (phi, theta).

    ``dL_pitch = 2 N_w w cos(phi) sin(theta/2)``, ``dL_yaw = 2 N_w w sin(phi) sin(theta/2)`` (docs/model.md §5.4;
    :func:`~atdm_sitl.arm.tendon_geometry.wrist_path_changes_m` at th2 = phi, th3 = theta/2).
    Each pair is antagonistic: one tendon shortens by dL, its partner on the opposite side lengthens
    by dL.
    """
    phi = np.asarray(phi_rad, dtype=float)
    return geo.wrist_path_changes_m(geo.wrist_factor_m(tendon), float(phi) if phi.ndim == 0 else phi, _half(theta_rad))


def wrist_tendon_jacobian_m(phi_rad: float, theta_rad: float, tendon: WristTendonConfig) -> np.ndarray:
    """d(dL_pitch, dL_yaw) / d(phi, theta) (2x2, rows pitch/yaw, columns phi/theta)."""
    dp_d2, dp_d3, dy_d2, dy_d3 = geo.wrist_path_partials_m(
        geo.wrist_factor_m(tendon), float(phi_rad), float(theta_rad) / 2
    )
    return np.array([[dp_d2, dp_d3 / 2], [dy_d2, dy_d3 / 2]])  # d/dtheta = (1/2) d/dth3


def roll_tendon_length_change_m(roll_rad: ArrayLike, tendon: RollTendonConfig) -> ArrayLike:
    """Length change of the roll capstan's tendon: the capstan turns N_r times the joint (planetary)."""
    return geo.roll_path_change_m(geo.roll_factor_m(tendon), np.asarray(roll_rad, dtype=float))


# --------------------------------------------------------------------------------------------------
# Stiffness and torque formulas (docs/model.md §5.3-§5.6)
# --------------------------------------------------------------------------------------------------


def elbow_stiffness_n_m_rad(theta_rad: ArrayLike, tendon: ElbowTendonConfig, k_cable_n_m: float) -> ArrayLike:
    """k_elbow = (N_e d_e cos(theta/2))^2 k_cable 2R^2 / (4R^2 - d_e^2 sin^2(theta/2)) (N m / rad).

    Equals ``sum_i k_i (dL_i/dtheta)^2`` with :func:`elbow_tendon_stiffnesses_n_m`; it is the paper's
    expression times 2R (module docstring).
    """
    theta = np.asarray(theta_rad, dtype=float)
    r, d, n = tendon.rolling_radius_m, tendon.offset_m, tendon.windings
    return (n * d * np.cos(theta / 2)) ** 2 * k_cable_n_m * 2 * r**2 / (4 * r**2 - d**2 * np.sin(theta / 2) ** 2)


def wrist_stiffness_n_m_rad(theta_rad: ArrayLike, tendon: WristTendonConfig, k_cable_n_m: float) -> ArrayLike:
    """k_wrist2 = 2 N_w^2 w^2 cos^2(theta/2) k_cable, in the bending direction (N m / rad)."""
    theta = np.asarray(theta_rad, dtype=float)
    return 2 * tendon.windings**2 * tendon.offset_m**2 * np.cos(theta / 2) ** 2 * k_cable_n_m


def roll_stiffness_n_m_rad(tendon: RollTendonConfig, k_cable_n_m: float) -> float:
    """k_roll = 2 (N_r R_roll)^2 k_cable (N m / rad)."""
    return 2 * (tendon.planetary_ratio * tendon.capstan_radius_m) ** 2 * k_cable_n_m


def elbow_torque_n_m(theta_rad: ArrayLike, delta_tension_n: float, tendon: ElbowTendonConfig) -> ArrayLike:
    """tau_elbow = (N_e d_e / 2) cos(theta/2) dT."""
    return elbow_moment_arm_m(theta_rad, tendon) * delta_tension_n


def wrist_torque_n_m(
    phi_rad: ArrayLike,
    theta_rad: ArrayLike,
    delta_tension_pitch_n: float,
    delta_tension_yaw_n: float,
    tendon: WristTendonConfig,
) -> ArrayLike:
    """tau_wrist2 = N_w w cos(theta/2) (dT_pitch |sin phi| + dT_yaw |cos phi|), as the paper prints it (docs/paper-inconsistencies.md §8)."""
    phi = np.asarray(phi_rad, dtype=float)
    theta = np.asarray(theta_rad, dtype=float)
    return (
        tendon.windings
        * tendon.offset_m
        * np.cos(theta / 2)
        * (delta_tension_pitch_n * np.abs(np.sin(phi)) + delta_tension_yaw_n * np.abs(np.cos(phi)))
    )


def roll_torque_n_m(delta_tension_n: float, tendon: RollTendonConfig) -> float:
    """tau_roll = N_r R_roll dT."""
    return tendon.planetary_ratio * tendon.capstan_radius_m * delta_tension_n


def max_delta_tension_n(max_tension_n: float, pretension_n: float) -> float:
    """Largest tension difference dT of an antagonistic pair before the agonist exceeds ``max_tension_n``."""
    if pretension_n <= max_tension_n / 2:
        return max_tension_n
    return 2 * (max_tension_n - pretension_n)


def antagonistic_tensions_n(delta_tension_n: float, pretension_n: float) -> tuple[float, float]:
    """Per-strand (agonist, antagonist) tensions carrying the difference dT from pretension T0.

    Both taut: T0 +/- dT/2. Past dT = 2 T0 the antagonist is slack and the agonist carries dT alone.
    """
    if delta_tension_n <= 2 * pretension_n:
        return pretension_n + delta_tension_n / 2, pretension_n - delta_tension_n / 2
    return delta_tension_n, 0.0


# --------------------------------------------------------------------------------------------------
# The analysis behind ``atdm-sitl design tendons``
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class MotorRating:
    """One torque rating of the actuator driving a tendon (output shaft, after its gearbox)."""

    role: str
    kind: str
    level: RatingLevel
    torque_n_m: float


@dataclass(frozen=True, slots=True)
class TorqueLimit:
    """The joint torque one motor rating can produce through the transmission.

    ``delta_tension_n = min(cable_delta_tension_n, motor_delta_tension_n)``; ``torque_min_n_m`` is the
    worst case over the joint range (what is guaranteed everywhere), ``torque_max_n_m`` the best.
    Strand tensions are per strand at that dT, from the pretension.
    """

    level: RatingLevel
    motor_torque_n_m: float
    motor_delta_tension_n: float
    cable_delta_tension_n: float
    delta_tension_n: float
    limited_by: Literal["cable", "motor"]
    torque_min_n_m: float
    torque_max_n_m: float
    agonist_tension_n: float
    antagonist_tension_n: float
    breaking_safety_factor: float


@dataclass(frozen=True, slots=True)
class JointTransmission:
    """One joint's transmission at one amplification (the TAT design or its N = 1 baseline)."""

    joint: Literal["elbow", "wrist", "roll"]
    amplification: int
    capstan_radius_m: float
    k_cable_n_m: float
    theta_rad: tuple[float, ...]
    stiffness_n_m_rad: tuple[float, ...]
    torque_limits: tuple[TorqueLimit, ...]

    @property
    def stiffness_min_n_m_rad(self) -> float:
        return min(self.stiffness_n_m_rad)

    @property
    def stiffness_max_n_m_rad(self) -> float:
        return max(self.stiffness_n_m_rad)


@dataclass(frozen=True, slots=True)
class JointComparison:
    tat: JointTransmission
    baseline: JointTransmission
    motors: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class TransmissionAnalysis:
    breaking_load_n: float
    max_tension_n: float
    pretension_n: float
    axial_rigidity_n: float
    joints: tuple[JointComparison, ...]


def motor_ratings(vehicle: VehicleConfig, role: str) -> dict[RatingLevel, MotorRating]:
    """Torque ratings of the actuator ``role`` per the ``[actuators]`` allocation.

    QDD-NE30-36: peak and rated output torque. XM430-W350: only the stall torque is known; it is
    reported as the "peak" level and the XM430 has no "rated" level.
    """
    kind = vehicle.actuator(role).kind
    if kind == "qdd_ne30_36":
        return {
            "peak": MotorRating(role, kind, "peak", vehicle.qdd.peak_torque_n_m),
            "rated": MotorRating(role, kind, "rated", vehicle.qdd.rated_torque_n_m),
        }
    return {"peak": MotorRating(role, kind, "peak", vehicle.xm430.stall_torque_n_m)}


def _limit(
    vehicle: VehicleConfig, level: RatingLevel, motor_torque_n_m: float, capstan_radius_m: float, torque_of_dt
) -> TorqueLimit:
    cable = vehicle.cable
    motor_dt = motor_torque_n_m / capstan_radius_m
    cable_dt = max_delta_tension_n(cable.working_load_n, cable.pretension_n)
    dt = min(motor_dt, cable_dt)
    t_min, t_max = torque_of_dt(dt)
    ago, ant = antagonistic_tensions_n(dt, cable.pretension_n)
    return TorqueLimit(
        level=level,
        motor_torque_n_m=motor_torque_n_m,
        motor_delta_tension_n=motor_dt,
        cable_delta_tension_n=cable_dt,
        delta_tension_n=dt,
        limited_by="cable" if cable_dt <= motor_dt else "motor",
        torque_min_n_m=float(t_min),
        torque_max_n_m=float(t_max),
        agonist_tension_n=ago,
        antagonist_tension_n=ant,
        breaking_safety_factor=cable.breaking_load_n / ago,
    )


def _one_motor_joint(
    vehicle: VehicleConfig,
    joint: Literal["elbow", "roll"],
    ratings: dict[RatingLevel, MotorRating],
    amplification: int,
    capstan_radius_m: float,
    k_cable_n_m: float,
    theta_rad: np.ndarray,
    stiffness_n_m_rad: Sequence[float],
    torque,
) -> JointTransmission:
    """A joint one motor drives through its capstan: its limits at each of the motor's ratings."""
    limits = tuple(_limit(vehicle, lv, m.torque_n_m, capstan_radius_m, torque) for lv, m in ratings.items())
    theta = tuple(theta_rad.tolist())
    return JointTransmission(
        joint, amplification, capstan_radius_m, k_cable_n_m, theta, tuple(stiffness_n_m_rad), limits
    )


def _grid(lo: float, hi: float, points: int) -> np.ndarray:
    return np.unique(np.concatenate([np.linspace(lo, hi, points), [0.0] if lo < 0 < hi else []]))


def analyse(vehicle: VehicleConfig, *, points: int = 9) -> TransmissionAnalysis:
    """TAT analysis of every tendon-driven joint, each beside its single-wrap (N = 1) baseline.

    ``points`` samples each joint's range for the stiffness (plus theta = 0 when inside the range).
    """
    lo, hi = vehicle.arm.joints.lower_rad, vehicle.arm.joints.upper_rad
    t = vehicle.tendons
    out = []

    # Elbow: one capstan drives the antagonistic pair; cos(theta/2) is smallest at the range ends.
    elbow_theta = _grid(float(elbow_angle_rad(lo[0])), float(elbow_angle_rad(hi[0])), points)
    k_e = cable_stiffness_n_m(vehicle, "elbow")
    elbow_motor = motor_ratings(vehicle, "elbow")

    def elbow(cfg: ElbowTendonConfig) -> JointTransmission:
        def torque(dt: float) -> tuple[float, float]:
            tau = np.asarray(elbow_torque_n_m(elbow_theta, dt, cfg))
            return tau.min(), tau.max()

        stiffness = np.asarray(elbow_stiffness_n_m_rad(elbow_theta, cfg, k_e)).tolist()
        return _one_motor_joint(
            vehicle, "elbow", elbow_motor, cfg.windings, cfg.capstan_radius_m, k_e, elbow_theta, stiffness, torque
        )

    out.append(JointComparison(elbow(t.elbow), elbow(dataclasses.replace(t.elbow, windings=1)), ("elbow",)))

    # Wrist: pitch and yaw motors each drive one antagonistic pair. The torque about the bending
    # direction depends on phi through |sin phi| and |cos phi|; min/max over the phi and theta ranges.
    phi_range, _ = wrist_bend(np.linspace(lo[1], hi[1], 4 * points + 1), 0.0)
    phi_range = np.unique(
        np.concatenate(
            [
                phi_range,
                [0.0] if lo[1] < 0 < hi[1] else [],
                [p for p in (-math.pi / 4, math.pi / 4) if lo[1] <= p <= hi[1]],
            ]
        )
    )
    _, wrist_theta = wrist_bend(0.0, _grid(lo[2], hi[2], points))
    k_w = cable_stiffness_n_m(vehicle, "wrist")
    pitch, yaw = motor_ratings(vehicle, "wrist_pitch"), motor_ratings(vehicle, "wrist_yaw")

    def wrist(cfg: WristTendonConfig) -> JointTransmission:
        limits = []
        for level in ("peak", "rated"):
            if level not in pitch or level not in yaw:
                continue
            cable_dt = max_delta_tension_n(vehicle.cable.working_load_n, vehicle.cable.pretension_n)
            dt_yaw = min(cable_dt, yaw[level].torque_n_m / cfg.capstan_radius_m)

            def torque(dt_pitch: float) -> tuple[float, float]:
                p, th = np.meshgrid(phi_range, wrist_theta)
                tau = np.asarray(wrist_torque_n_m(p, th, dt_pitch, dt_yaw, cfg))
                return tau.min(), tau.max()

            # Reported for the pitch motor; the yaw motor's dT enters the torque through dt_yaw.
            limits.append(_limit(vehicle, level, pitch[level].torque_n_m, cfg.capstan_radius_m, torque))
        return JointTransmission(
            "wrist",
            cfg.windings,
            cfg.capstan_radius_m,
            k_w,
            tuple(np.asarray(wrist_theta).tolist()),
            tuple(np.asarray(wrist_stiffness_n_m_rad(wrist_theta, cfg, k_w)).tolist()),
            tuple(limits),
        )

    out.append(
        JointComparison(wrist(t.wrist), wrist(dataclasses.replace(t.wrist, windings=1)), ("wrist_pitch", "wrist_yaw"))
    )

    # Roll: the motor's capstan (R_capstan) pulls the tendon that turns the roll capstan (R_roll),
    # which drives the joint through the planetary stage N_r. Stiffness is the same at every angle.
    roll_theta = np.array([lo[3], 0.0, hi[3]])
    k_r = cable_stiffness_n_m(vehicle, "roll")
    roll_motor = motor_ratings(vehicle, "wrist_roll")

    def roll(cfg: RollTendonConfig) -> JointTransmission:
        def torque(dt: float) -> tuple[float, float]:
            tau = roll_torque_n_m(dt, cfg)
            return tau, tau

        stiffness = (roll_stiffness_n_m_rad(cfg, k_r),) * len(roll_theta)
        radius_m = cfg.drive_capstan_radius_m
        return _one_motor_joint(
            vehicle, "roll", roll_motor, cfg.planetary_ratio, radius_m, k_r, roll_theta, stiffness, torque
        )

    out.append(JointComparison(roll(t.roll), roll(dataclasses.replace(t.roll, planetary_ratio=1)), ("wrist_roll",)))

    c = vehicle.cable
    return TransmissionAnalysis(
        breaking_load_n=c.breaking_load_n,
        max_tension_n=c.working_load_n,
        pretension_n=c.pretension_n,
        axial_rigidity_n=c.axial_rigidity_n,
        joints=tuple(out),
    )
