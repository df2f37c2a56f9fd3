"""The simulated TAT transmission of the atdm plant against the design formulas: stiffness measured by
loading the joints, the torque limit, slack (no push), the latched break, and the elbow's decoupling
of the wrist and roll tendons. Everything runs the real plant with the UAV welded (fix_uav=True).

Conventions (docs/model.md §3.2, docs/paper-inconsistencies.md §1; atdm_sitl.design.tendons): the elbow angle is 2 th1 and the wrist bend
2 th3, so a generalised force Q on th1 (th3) is 2 x the physical joint torque and a deflection of th1
(th3) is half the physical one: k_physical = Q / (4 d_th). The roll angle is th4 itself.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from atdm_sitl.arm.transmission import cable_stiffness_n_m
from atdm_sitl.design import tendons as td
from atdm_sitl.plant.cables import CABLE_NAMES, Cables
from atdm_sitl.plant.plant import Plant

#: Physical angle per independent angle (elbow 2 th1, bend 2 th3, roll th4); th2 is not loaded here.
SCALE = (2.0, 1.0, 2.0, 1.0)


@pytest.fixture(scope="module")
def plant(vehicle):
    return Plant(vehicle, "atdm", fix_uav=True)


def _gravity_generalised(plant: Plant, th: np.ndarray) -> np.ndarray:
    """Generalised gravity load on th1..th4 at rest in pose th (to cancel it in the limit tests)."""
    m, d = plant.model, plant.data
    plant.reset(th)
    mujoco.mj_forward(m, d)
    hinges = [m.jnt_dofadr[m.joint(f"j{i}").id] for i in range(1, 8)]
    s = np.zeros((7, 4))
    for i, lk in enumerate(plant.vehicle.arm.links):
        s[i, lk.theta_source] = lk.theta_sign
    return s.T @ d.qfrc_bias[hinges]  # the force that holds the arm still against gravity


def _deflection(plant: Plant, th: np.ndarray, torques: np.ndarray) -> np.ndarray:
    """Joint angles minus where the capstans put the joint, averaged over 0.1 s after the load has
    settled (the cable mode rings at ~100 Hz with a damping ratio ~0.2)."""
    plant.reset(th)
    plant.step(200)
    plant.step_with_joint_torques(torques, 300)
    acc = []
    for _ in range(100):
        plant.step_with_joint_torques(torques, 1)
        acc.append(plant.arm_state().angles_rad - plant.transmission.geometry.joint_angles(plant.shaft_state()[0]))
    assert not any(plant.tendon_state().broken)
    return np.mean(acc, axis=0)


def _measured_stiffness(plant: Plant, th: np.ndarray, k: int, q_n_m: float, base: np.ndarray | None = None) -> float:
    """Physical joint stiffness from +/- q on angle k (the difference removes gravity and ``base``)."""
    base = np.zeros(4) if base is None else base
    e = np.zeros(4)
    e[k] = q_n_m
    d = _deflection(plant, th, base + e)[k] - _deflection(plant, th, base - e)[k]
    return 2 * q_n_m / d / SCALE[k] ** 2


# ---- stiffness --------------------------------------------------------------------------------


@pytest.mark.parametrize("th1", [-0.75, -0.4, 0.0, 0.4, 0.75])
def test_elbow_stiffness_in_simulation_matches_the_design_formula(plant, vehicle, th1):
    th = np.array([th1, 0.0, 0.3, 0.0])
    k_sim = _measured_stiffness(plant, th, 0, 4.0)
    k_design = td.elbow_stiffness_n_m_rad(2 * th1, vehicle.tendons.elbow, cable_stiffness_n_m(vehicle, "elbow"))
    assert k_sim == pytest.approx(k_design, rel=0.03)


@pytest.mark.parametrize(
    ("th1", "th2", "th3"), [(0.0, 0.0, -0.7), (0.3, 0.4, -0.35), (0.0, 0.0, 0.05), (0.6, -0.5, 0.35), (0.3, 0.7, 0.7)]
)
def test_wrist_bending_stiffness_in_simulation_matches_the_design_formula(plant, vehicle, th1, th2, th3):
    """Across bend and direction (and elbow angles: the figure-8 pulley makes it independent of th1)."""
    k_sim = _measured_stiffness(plant, np.array([th1, th2, th3, 0.0]), 2, 1.0)
    k_design = td.wrist_stiffness_n_m_rad(2 * th3, vehicle.tendons.wrist, cable_stiffness_n_m(vehicle, "wrist"))
    assert k_sim == pytest.approx(k_design, rel=0.03)


@pytest.mark.parametrize("th4", [-3.0, 0.0, 2.0])
def test_roll_stiffness_in_simulation_matches_the_design_formula(plant, vehicle, th4):
    k_sim = _measured_stiffness(plant, np.array([0.2, 0.2, 0.3, th4]), 3, 1.0)
    k_design = td.roll_stiffness_n_m_rad(vehicle.tendons.roll, cable_stiffness_n_m(vehicle, "roll"))
    assert k_sim == pytest.approx(k_design, rel=0.03)


# ---- torque limit -------------------------------------------------------------------------------


def _push(plant: Plant, th: np.ndarray, k: int, q_n_m: float) -> tuple[float, float, np.ndarray]:
    """Ramp a generalised force q on angle k over 0.3 s (gravity cancelled), hold it to 1.2 s.
    Returns (displacement of angle k, its rate at the end, final tensions)."""
    comp = _gravity_generalised(plant, th)
    plant.reset(th)
    plant.step(100)
    start = plant.arm_state().angles_rad[k]
    for i in range(1200):
        tq = comp.copy()
        tq[k] += min(1.0, i / 300) * q_n_m
        plant.step_with_joint_torques(tq, 1)
    st = plant.arm_state()
    return abs(st.angles_rad[k] - start), abs(st.rates_rad_s[k]), plant.tendon_state().tensions_n


def _holds_and_gives(plant: Plant, th: np.ndarray, k: int, limit_q: float, stiffness: float) -> None:
    """Below the limit (95 %) the joint holds (only the elastic deflection, at rest); above it
    (105 %) the tendons give way (the drive saturates and the joint runs off)."""
    moved, rate, tensions = _push(plant, th, k, 0.95 * limit_q)
    deflection = 0.95 * abs(limit_q) / SCALE[k] ** 2 / stiffness  # of the independent angle
    assert moved < 1.5 * deflection + 2e-3 and rate < 0.02, (moved, deflection, rate)
    assert tensions.max() < plant.vehicle.cable.breaking_load_n
    moved, rate, _ = _push(plant, th, k, 1.05 * limit_q)
    assert moved > 3 * deflection + 0.02, (moved, deflection)


@pytest.mark.parametrize(("th1", "sign"), [(-0.6, -1.0), (0.0, 1.0), (0.6, 1.0)])
def test_elbow_torque_limit_is_the_cable_limited_design_value(plant, vehicle, th1, sign):
    """Design: dT = min(T_max, tau_motor / R_capstan) = T_max (cable-limited), tau = (N_e d_e / 2) cos(theta/2) dT."""
    cable = vehicle.cable
    lim = next(j for j in td.analyse(vehicle).joints if j.tat.joint == "elbow").tat.torque_limits[0]
    assert lim.limited_by == "cable" and lim.delta_tension_n == pytest.approx(cable.working_load_n)
    tau = td.elbow_torque_n_m(2 * th1, lim.delta_tension_n, vehicle.tendons.elbow)
    k = td.elbow_stiffness_n_m_rad(2 * th1, vehicle.tendons.elbow, cable_stiffness_n_m(vehicle, "elbow"))
    _holds_and_gives(plant, np.array([th1, 0.3, 0.4, 0.0]), 0, sign * 2 * tau, k)


@pytest.mark.parametrize(("phi", "th3"), [(0.0, 0.5), (0.5, -0.4)])
def test_wrist_bending_torque_limit(plant, vehicle, phi, th3):
    """A pure bending load about direction phi needs pitch and yaw tension differences in the ratio
    cos(phi) : sin(phi) (else the direction th2 turns), so the larger one saturates first:
    tau_max = N_w w cos(theta/2) T_max / max(|cos phi|, |sin phi|). At phi = 0 this is the design's
    (reference) formula; for other directions the printed N_w w cos(theta/2) (dT_p |sin phi| + dT_y |cos phi|)
    assumes both pairs at T_max, which also loads th2, and overstates a pure bend (by 19 % at phi = 0.5)."""
    w = vehicle.tendons.wrist
    t_max = vehicle.cable.working_load_n
    tau = w.windings * w.offset_m * math.cos(th3) * t_max / max(abs(math.cos(phi)), abs(math.sin(phi)))
    if phi == 0.0:
        assert tau == pytest.approx(td.wrist_torque_n_m(phi, 2 * th3, t_max, t_max, w))
    k = td.wrist_stiffness_n_m_rad(2 * th3, w, cable_stiffness_n_m(vehicle, "wrist"))
    _holds_and_gives(plant, np.array([0.2, phi, th3, 0.0]), 2, 2 * tau * math.copysign(1.0, th3), k)


def test_roll_torque_limit_is_the_cable_limited_design_value(plant, vehicle):
    lim = next(j for j in td.analyse(vehicle).joints if j.tat.joint == "roll").tat.torque_limits[0]
    assert lim.limited_by == "cable"
    k = td.roll_stiffness_n_m_rad(vehicle.tendons.roll, cable_stiffness_n_m(vehicle, "roll"))
    _holds_and_gives(plant, np.array([0.2, 0.2, 0.3, 1.0]), 3, lim.torque_min_n_m, k)


def test_drive_torque_limits_are_the_cable_working_load_at_the_capstans(plant, vehicle):
    radii = np.array(
        [
            vehicle.tendons.elbow.capstan_radius_m,
            vehicle.tendons.wrist.capstan_radius_m,
            vehicle.tendons.wrist.capstan_radius_m,
            vehicle.tendons.roll.drive_capstan_radius_m,
        ]
    )
    assert np.allclose(plant.drive.gains.torque_limit_n_m, vehicle.cable.working_load_n * radii)


# ---- slack and break -----------------------------------------------------------------------------


def test_a_cable_cannot_push_and_a_slack_cable_adds_no_stiffness(plant, vehicle):
    """Elbow at th1 = 0.6: the '+' cable is the shorter, stiffer one and unloads first, going slack at
    2/3 of the torque limit. Loaded at 80 %, it reads exactly zero (not negative) while the joint holds,
    and the joint's stiffness is then that of the '-' cable alone."""
    th1 = 0.6
    th = np.array([th1, 0.3, 0.4, 0.0])
    e = vehicle.tendons.elbow
    tau_lim = td.elbow_torque_n_m(2 * th1, vehicle.cable.working_load_n, e)
    base = _gravity_generalised(plant, th)
    base[0] += 0.8 * 2 * tau_lim
    _deflection(plant, th, base)
    tensions = plant.tendon_state().tensions_n
    assert tensions[CABLE_NAMES.index("elbow+")] == 0.0
    assert tensions[CABLE_NAMES.index("elbow-")] > vehicle.cable.pretension_n
    k_cable = cable_stiffness_n_m(vehicle, "elbow")
    _, k_minus = td.elbow_tendon_stiffnesses_n_m(2 * th1, e, k_cable)
    arm = 2 * td.elbow_moment_arm_m(2 * th1, e)  # d(path)/d(th1) = N_e d_e cos(th1)
    k_one_cable = k_minus * arm**2 / 4
    k_both = td.elbow_stiffness_n_m_rad(2 * th1, e, k_cable)
    k_sim = _measured_stiffness(plant, th, 0, 1.0, base=base)
    assert k_sim == pytest.approx(k_one_cable, rel=0.03)
    assert k_sim < 0.5 * k_both


def test_transmission_tensions_are_one_sided(vehicle):
    tr = Cables(vehicle)
    th = [0.0, 0.2, 0.3, 0.5]
    psi = tr.geometry.capstan_angles(np.array(th)).tolist()
    # turn the roll capstan so far that the '-' cable would be in compression
    over = 1.5 * vehicle.cable.pretension_n / tr.k_roll_n_m / tr.rc_r
    f = tr.forces(th, [0.0] * 4, [psi[0], psi[1], psi[2], psi[3] + over], [0.0] * 4)
    t_plus, t_minus = f.tensions_n[6], f.tensions_n[7]
    assert t_minus == 0.0 and t_plus == pytest.approx(vehicle.cable.pretension_n * 2.5)
    assert f.joint_n_m[3] == pytest.approx(t_plus * tr.n_r * tr.r_roll)  # only the taut cable pulls
    assert not any(tr.broken)


def test_a_cable_above_its_breaking_load_breaks_for_good(plant, vehicle):
    plant.reset(np.array([0.0, 0.3, 0.4, 0.0]))
    plant.step(100)
    # A fast 150 N m pull on th1 stretches the elbow '+' cable past 270 N before the capstan follows.
    for _ in range(60):
        plant.step_with_joint_torques(np.array([-150.0, 0.0, 0.0, 0.0]), 1)
        if any(plant.tendon_state().broken):
            break
    broken = plant.tendon_state().broken
    assert broken == tuple(name == "elbow+" for name in CABLE_NAMES)
    # load removed, joint pulled back toward the stretch that would tension it: it stays cut
    worst = 0.0
    for _ in range(300):
        plant.step_with_joint_torques(np.array([40.0, 0.0, 0.0, 0.0]), 1)
        ts = plant.tendon_state()
        worst = max(worst, ts.tensions_n[0])
        assert ts.broken[0]
    assert worst == 0.0
    assert all(t > 0 for t in ts.tensions_n[2:])  # the wrist and roll cables carry on
    plant.reset()
    assert not any(plant.tendon_state().broken)


# ---- decoupling ---------------------------------------------------------------------------------


def test_elbow_motion_leaves_wrist_and_roll_tendon_lengths_unchanged(plant, vehicle):
    tr = plant.transmission
    rng = np.random.default_rng(5)
    for _ in range(20):
        th = rng.uniform(vehicle.arm.joints.lower_rad, vehicle.arm.joints.upper_rad)
        moved = th.copy()
        moved[0] = rng.uniform(-math.pi / 4, math.pi / 4)
        assert np.array_equal(tr.geometry.path_changes_m(th)[1:], tr.geometry.path_changes_m(moved)[1:])
    # In simulation: swing the elbow by 0.7 rad (the wrist and roll capstans keep their targets).
    th = np.array([0.0, 0.3, 0.4, 1.0])
    plant.reset(th)
    plant.step(300)
    before = plant.tendon_state()
    wrist_before = plant.arm_state().angles_rad[1:].copy()
    for i in range(1500):
        th[0] = 0.7 * math.sin(math.pi / 2 * min(1.0, i / 1000))
        plant.set_arm_targets(th)
        plant.step()
    plant.step(300)
    after = plant.tendon_state()
    # same targets: the wrist and roll capstans stay put (to their servos' settling residue)
    assert np.abs(after.capstan_angles_rad[1:] - before.capstan_angles_rad[1:]).max() < 1e-3
    assert abs(after.capstan_angles_rad[0] - before.capstan_angles_rad[0]) > 10  # the elbow capstan turned
    # A routing over the elbow without the decoupling pulley would shift these cables by millimetres,
    # i.e. tens of newtons; what is left is the hand's weight acting on a tilted forearm (< 1 N).
    assert np.abs(after.tensions_n[2:] - before.tensions_n[2:]).max() < 1.0
    assert np.abs(plant.arm_state().angles_rad[1:] - wrist_before).max() < 1e-3
