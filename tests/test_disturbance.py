"""The study building blocks: the motion mapping, metrics, capstan kinematics and the complete analytic
coupling model (statics against MuJoCo, and the general moving-UAV form against the mount sensor of a
free-falling vehicle)."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from atdm_sitl.frames import flu_to_frd
from atdm_sitl.plant.mjcf import SceneOptions
from atdm_sitl.plant.plant import Plant
from atdm_sitl.studies import disturbance as dist
from atdm_sitl.studies import motions
from atdm_sitl.studies.metrics import metrics, relative_rms_error
from atdm_sitl.studies.wc1 import shaft_targets

# ---- motions -------------------------------------------------------------------------------------


def test_wc1_maps_the_papers_amplitude_onto_the_virtual_joints(vehicle):
    m = motions.working_condition_1()
    lo, hi = np.array(vehicle.arm.joints.lower_rad), np.array(vehicle.arm.joints.upper_rad)
    # elbow and wrist bend: pi/2 physical = pi/4 per virtual joint = the joint limits; roll pi/2
    assert m.physical_amplitudes_rad()[0] == pytest.approx(math.pi / 2)
    assert m.physical_amplitudes_rad()[2] == pytest.approx(math.pi / 2)
    assert m.amplitudes_rad[0] == pytest.approx(hi[0]) and m.amplitudes_rad[2] == pytest.approx(hi[2])
    assert m.amplitudes_rad[1] == pytest.approx(hi[1])  # bending direction: to its limit
    assert m.amplitudes_rad[3] == pytest.approx(math.pi / 2)
    assert m.periods_s == (5.0, 10.0, 10.0, 10.0)
    t = np.linspace(m.start_time_s, 20.0, 20001)
    s = m.sample(t)
    assert np.all(s.angles_rad >= lo - 1e-12) and np.all(s.angles_rad <= hi + 1e-12)
    after = t >= 0
    expect = np.asarray(m.amplitudes_rad) * np.sin(2 * math.pi * t[after, None] / np.asarray(m.periods_s))
    assert np.abs(s.angles_rad[after] - expect).max() < 1e-12
    wc2 = motions.working_condition_2().sample(t)
    assert np.all(wc2.angles_rad[:, 0] == 0) and np.abs(wc2.angles_rad[:, 1:]).max() > 0.7


def test_motion_derivatives_are_analytic_and_the_start_is_smooth():
    m = motions.working_condition_1()
    h = 1e-5
    t = np.concatenate([np.linspace(m.start_time_s - 0.2, 3.0, 401), [-m.lead_in_s, 0.0]])
    s, sp, sm = m.sample(t), m.sample(t + h), m.sample(t - h)
    assert np.abs((sp.angles_rad - sm.angles_rad) / (2 * h) - s.rates_rad_s).max() < 1e-6
    assert np.abs((sp.rates_rad_s - sm.rates_rad_s) / (2 * h) - s.accelerations_rad_s2).max() < 1e-5
    # C2 at both ends of the lead-in: no jump in angle, rate or acceleration
    for t0 in (-m.lead_in_s, 0.0):
        a, b = m.sample(t0 - 1e-9), m.sample(t0 + 1e-9)
        for x, y in (
            (a.angles_rad, b.angles_rad),
            (a.rates_rad_s, b.rates_rad_s),
            (a.accelerations_rad_s2, b.accelerations_rad_s2),
        ):
            assert np.abs(x - y).max() < 1e-6
    rest = m.sample(np.array([m.start_time_s]))
    assert np.allclose(rest.angles_rad[0], m.start_angles_rad()) and np.all(rest.rates_rad_s == 0)


def test_metrics_mav_and_rmsv():
    y = np.array([3.0, -4.0, 0.0, 1.0])
    r = metrics(y)
    assert r.mav == pytest.approx(2.0) and r.rmsv == pytest.approx(math.sqrt(26 / 4))
    assert r.ratio_to(metrics(2 * y)).mav == pytest.approx(0.5)
    truth = np.array([[1.0, 0, 0], [0, 2.0, 0]])
    assert relative_rms_error(truth * 1.01, truth) == pytest.approx(0.01)


# ---- capstans ------------------------------------------------------------------------------------


def test_capstan_motion_is_the_plants_tendon_geometry_and_its_derivatives(vehicle):
    plant = Plant(vehicle, "atdm", fix_uav=True)
    rng = np.random.default_rng(3)
    lo, hi = np.array(vehicle.arm.joints.lower_rad), np.array(vehicle.arm.joints.upper_rad)
    th = rng.uniform(lo, hi, (20, 4))
    th_d, th_dd = rng.normal(size=(20, 4)), rng.normal(size=(20, 4))
    psi, psi_d, psi_dd = dist.capstan_motion(vehicle.tendons, th, th_d, th_dd)
    for k in range(20):
        assert np.allclose(psi[k], plant.transmission.geometry.capstan_angles(th[k]), rtol=1e-12, atol=1e-12)
    # along a path th(t) = th + th_d t + th_dd t^2 / 2: finite differences of the plant's map
    h = 1e-5
    f = lambda t: np.array([plant.transmission.geometry.capstan_angles(x) for x in th + th_d * t + th_dd * t**2 / 2])
    assert np.abs((f(h) - f(-h)) / (2 * h) - psi_d).max() < 1e-5
    assert np.abs((f(h) - 2 * f(0) + f(-h)) / h**2 - psi_dd).max() < 1e-2
    assert np.allclose(shaft_targets(plant, th), [plant.shaft_targets_for(x) for x in th], atol=1e-12)
    serial = Plant(vehicle, "serial", fix_uav=True)
    assert np.allclose(shaft_targets(serial, th), [serial.shaft_targets_for(x) for x in th], atol=1e-12)


# ---- the complete model: statics ---------------------------------------------------------------


@pytest.mark.parametrize("variant", ["atdm", "serial"])
def test_mass_model_matches_the_generated_mujoco_model(vehicle, variant):
    """Same subtree mass, and the weight moment at random poses within 0.5 % (the model lumps the
    gripper's fingers into link 7, as the paper's mass table does)."""
    mm = dist.arm_mass_model(vehicle, variant)
    plant = Plant(vehicle, variant, fix_uav=True)
    m, d = plant.model, plant.data
    base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")
    uav = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "uav")
    # (MuJoCo adds a 1 mg placeholder body for MD-H frame 0)
    assert mm.mass_kg == pytest.approx(float(m.body_subtreemass[base]), abs=2e-6)
    rng = np.random.default_rng(11)
    lo, hi = np.array(vehicle.arm.joints.lower_rad), np.array(vehicle.arm.joints.upper_rad)
    g = vehicle.environment.gravity_m_s2
    th = rng.uniform(lo, hi, (10, 4))
    zero = np.zeros_like(th)
    model = dist.coupling_wrench(mm, dist.hinge_motion_from_angles(mm, th, zero, zero), dist.UavMotion.fixed(10, g))
    assert np.abs(model.inertial.force_frd_n).max() < 1e-12  # at rest nothing but the weight
    assert np.abs(model.inertial.torque_frd_n_m).max() < 1e-12
    truth = []
    for x in th:
        plant.set_arm_angles(x)
        mujoco.mj_forward(m, d)
        r = d.subtree_com[base] - d.xpos[uav]
        truth.append(flu_to_frd(np.cross(r, [0.0, 0.0, -g * m.body_subtreemass[base]])))
    assert relative_rms_error(model.weight.torque_frd_n_m, np.array(truth)) < 5e-3
    assert np.allclose(model.weight.force_frd_n, [0, 0, mm.mass_kg * g])


def test_reference_formula_force_vanishes_with_a_still_uav_and_its_completion_is_the_complete_force(vehicle):
    mm = dist.arm_mass_model(vehicle, "serial")
    s = motions.working_condition_1().sample(np.linspace(0, 5, 501))
    motion = dist.hinge_motion_from_angles(mm, s.angles_rad, s.rates_rad_s, s.accelerations_rad_s2)
    uav = dist.UavMotion.fixed(501, vehicle.environment.gravity_m_s2)
    ref = dist.reference_disturbance(mm, motion, uav)
    full = dist.coupling_wrench(mm, motion, uav)
    assert np.all(ref.force_printed_frd_n == 0)
    assert np.abs(full.inertial.force_frd_n).max() > 0.5  # ... while the true force is not small
    assert np.allclose(ref.force_completed_frd_n, full.inertial.force_frd_n, atol=1e-10)
    # the printed torque misses the links' own angular momentum and mass spread: a visible difference
    assert (
        relative_rms_error(ref.torque_printed_frd_n_m - ref.torque_gravity_frd_n_m, full.inertial.torque_frd_n_m) > 0.1
    )


# ---- the complete model: a moving UAV -------------------------------------------------------------


@pytest.mark.parametrize("variant", ["atdm", "serial"])
def test_complete_model_with_a_moving_uav_matches_the_mount_sensor_in_free_fall(vehicle, variant):
    """Rotors off, the vehicle falls from 40 m while the arm swings: the UAV accelerates and rotates
    (the arm's reaction spins it), so every transport term of the general model is exercised."""
    plant = Plant(vehicle, variant, scene=SceneOptions(variant=variant, start_position_nwu_m=(0.0, 0.0, 40.0)))
    plant.reset(np.zeros(4))
    m, d = plant.model, plant.data
    J = mujoco.mjtObj.mjOBJ_JOINT
    hinge = [mujoco.mj_name2id(m, J, f"j{i}") for i in range(1, 8)]
    hq, hv = m.jnt_qposadr[hinge], m.jnt_dofadr[hinge]
    free = m.jnt_dofadr[mujoco.mj_name2id(m, J, "uav_free")]
    caps = (
        [
            m.jnt_dofadr[mujoco.mj_name2id(m, J, f"capstan_{r}")]
            for r in ("elbow", "wrist_pitch", "wrist_yaw", "wrist_roll")
        ]
        if variant == "atdm"
        else []
    )
    uav = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "uav")
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "arm_mount")
    sf = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "mount_force")]
    st = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "mount_torque")]
    g = vehicle.environment.gravity_m_s2
    rows = {k: [] for k in ("q", "qd", "qdd", "cv", "ca", "w", "dw", "a", "v", "g", "F", "T")}
    motion = motions.ArmMotion("fast", (0.6, 0.5, 0.6, 1.5), (0.8, 1.1, 0.9, 0.7), lead_in_s=0.2, settle_s=0.0)
    for k in range(1000):
        t = k * plant.physics_dt_s - motion.lead_in_s
        plant.set_arm_targets(motion.angles_rad(t))
        # sensors and qacc after mj_step belong to the state before it (see studies/wc1.py)
        q, qd = d.qpos.copy(), d.qvel.copy()
        r_uav = d.xquat[uav].copy()
        plant.step()
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, r_uav)
        rot = rot.reshape(3, 3)
        rows["q"].append(q[hq]), rows["qd"].append(qd[hv]), rows["qdd"].append(d.qacc[hv].copy())
        rows["cv"].append(qd[caps]), rows["ca"].append(d.qacc[caps].copy())
        rows["w"].append(qd[free + 3 : free + 6]), rows["dw"].append(d.qacc[free + 3 : free + 6].copy())
        rows["a"].append(rot.T @ d.qacc[free : free + 3]), rows["v"].append(rot.T @ qd[free : free + 3])
        rows["g"].append(rot.T @ np.array([0.0, 0.0, -g]))
        # site frame = UAV body frame (the base is welded without rotation), torque about the site
        p_site = m.body_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")] + m.site_pos[site]
        f_site, t_site = d.sensordata[sf : sf + 3].copy(), d.sensordata[st : st + 3].copy()
        rows["F"].append(flu_to_frd(-f_site)), rows["T"].append(flu_to_frd(-(t_site + np.cross(p_site, f_site))))
    a = {k: np.array(v) for k, v in rows.items()}
    assert np.abs(a["w"]).max() > 0.05 and np.abs(a["dw"]).max() > 0.5  # the UAV really rotates
    mm = dist.arm_mass_model(vehicle, variant)
    hm = dist.HingeMotion(a["q"], a["qd"], a["qdd"], a["cv"] if caps else None, a["ca"] if caps else None)
    um = dist.UavMotion(a["g"], a["w"], a["dw"], a["a"], a["v"])
    model = dist.coupling_wrench(mm, hm, um).total
    still = dist.coupling_wrench(mm, hm, dist.UavMotion.fixed(len(a["q"]), g)).total
    assert relative_rms_error(model.force_frd_n, a["F"]) < 0.02
    assert relative_rms_error(model.torque_frd_n_m, a["T"]) < 0.02
    # ... and the UAV-motion terms matter: ignoring them is far off (in free fall the weight vanishes)
    assert relative_rms_error(still.force_frd_n, a["F"]) > 1.0
