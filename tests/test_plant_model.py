"""The generated MuJoCo model: it loads, steps without warnings, and agrees with the paper's numbers
and with the MD-H kinematics."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from click.testing import CliRunner

from atdm_sitl.arm import kinematics
from atdm_sitl.cli import main
from atdm_sitl.plant.mjcf import SceneOptions, build_mjcf
from atdm_sitl.plant.plant import Plant


@pytest.fixture(scope="module", params=["atdm", "serial"])
def plant(request, vehicle):
    return Plant(vehicle, request.param)


def test_every_variant_steps_without_mujoco_warnings(vehicle):
    for variant in ("atdm", "serial"):
        for fix in (False, True):
            p = Plant(vehicle, variant, fix_uav=fix)
            p.set_rotor_commands(np.full(6, 0.3))
            p.set_arm_targets(np.array([0.3, 0.2, -0.3, 1.0]), 1.0)
            p.step(1500)
            assert p.warnings() == {}, (variant, fix, p.warnings())
            assert np.all(np.isfinite(p.data.qpos))


def test_both_variants_have_the_papers_total_mass(vehicle):
    masses = []
    for variant in ("atdm", "serial"):
        m = mujoco.MjModel.from_xml_string(build_mjcf(vehicle, SceneOptions(variant=variant)))
        masses.append(float(m.body_mass.sum()))
    # UAV 2.711 + base 1.899 (all actuators) + moving links 0.818 (docs/model.md §2)
    assert masses[0] == pytest.approx(2.711 + 1.899 + 0.81832, abs=1e-5)
    assert masses[1] == pytest.approx(masses[0], abs=1e-9)


def test_serial_arm_carries_its_actuators_in_the_links(vehicle):
    moving = {}
    for variant in ("atdm", "serial"):
        p = Plant(vehicle, variant)
        m = p.model
        first = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "link1")
        moving[variant] = float(m.body_subtreemass[first])
    # serial: wrist pitch + yaw (QDD 0.25 each), roll and gripper (XM430 0.08 each) move with the arm;
    # the elbow drive sits on the fixed upper-arm segment (link_com placement).
    assert moving["serial"] - moving["atdm"] == pytest.approx(2 * 0.25 + 2 * 0.08, abs=1e-6)


def test_mujoco_link_poses_match_mdh_forward_kinematics(vehicle):
    p = Plant(vehicle, "atdm", fix_uav=True)
    m, d = p.model, p.data
    f0 = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "arm_frame0")
    rng = np.random.default_rng(7)
    lo, hi = np.array(vehicle.arm.joints.lower_rad), np.array(vehicle.arm.joints.upper_rad)
    for _ in range(20):
        th = rng.uniform(lo, hi)
        p.set_arm_angles(th)
        mujoco.mj_kinematics(m, d)
        r0, p0 = d.xmat[f0].reshape(3, 3), d.xpos[f0]
        for i, t in enumerate(kinematics.frames(vehicle.arm, th)):
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"link{i + 1}")
            pos = r0.T @ (d.xpos[b] - p0)
            rot = r0.T @ d.xmat[b].reshape(3, 3)
            assert np.abs(pos - t[:3, 3]).max() < 1e-6
            assert np.abs(rot - t[:3, :3]).max() < 1e-6


def test_rotor_sites_match_the_vehicle_geometry(plant, vehicle):
    m = plant.model
    for i, pos in enumerate(vehicle.rotors.positions_flu_m()):
        s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"thrust{i}")
        assert np.allclose(m.site_pos[s], pos)
        a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"rotor{i}")
        # CCW rotors (+1) react with a clockwise (negative about z-up) yaw moment
        assert np.sign(m.actuator_gear[a][5]) == -vehicle.rotors.directions[i]


def test_hover_thrust_to_weight_and_rest_on_gear(plant, vehicle):
    plant.reset()
    weight = float(plant.model.body_mass.sum()) * vehicle.environment.gravity_m_s2
    assert vehicle.rotors.count * vehicle.rotors.max_thrust_n / weight >= 2.0
    u = plant.hover_command()
    assert 0.5 < u < 0.8
    plant.step(500)
    t = plant.truth()
    assert t.on_ground
    # accelerometer at rest, level: specific force points up, i.e. -g along FRD z
    assert t.specific_force_frd_m_s2[2] == pytest.approx(-vehicle.environment.gravity_m_s2, abs=0.05)
    assert t.position_ned_m[2] < 0  # NED: above the ground is negative down


def test_thrust_at_hover_command_balances_weight(vehicle):
    p = Plant(vehicle, "atdm")
    u = p.hover_command()
    p.set_rotor_commands(np.full(6, u))
    p.step(300)  # motors settle (tau 12.5 ms)
    total = p.rotor_state().thrust_n.sum()
    assert total == pytest.approx(float(p.model.body_mass.sum()) * vehicle.environment.gravity_m_s2, rel=1e-3)


def test_disarmed_rotors_spin_down(vehicle):
    p = Plant(vehicle, "atdm")
    p.set_rotor_commands(np.full(6, 0.5))
    p.step(200)
    assert p.rotor_state().omega_rad_s.min() > 400
    p.set_rotor_commands(np.zeros(6))
    p.step(300)
    assert p.rotor_state().omega_rad_s.max() < 1.0


def test_yaw_moment_of_unbalanced_rotors_turns_the_body_as_px4_expects(vehicle):
    """Speeding up the CCW rotors (PX4 KM > 0) must yaw the vehicle clockwise seen from above, i.e.
    a positive FRD yaw rate, which is what PX4's allocation assumes."""
    p = Plant(vehicle, "atdm", scene=SceneOptions(start_position_nwu_m=(0, 0, 5.0)))
    u = p.hover_command()
    cmd = np.array([u * (1.05 if d > 0 else 0.95) for d in vehicle.rotors.directions])
    p.set_rotor_commands(cmd)
    p.step(300)
    assert p.truth().angular_velocity_frd_rad_s[2] > 0.05


def test_coupled_virtual_joints_stay_within_1e_3_rad_in_wc1_motion(vehicle):
    for variant in ("atdm", "serial"):
        p = Plant(vehicle, variant, fix_uav=True)
        p.reset(np.zeros(4))
        worst = 0.0
        for k in range(5000):
            t = k * p.physics_dt_s
            th = np.array(
                [
                    math.pi / 4 * math.sin(2 * math.pi * t / 5),
                    math.pi / 4 * math.sin(2 * math.pi * t / 10),
                    math.pi / 4 * math.sin(2 * math.pi * t / 10),
                    math.pi / 2 * math.sin(2 * math.pi * t / 10),
                ]
            )
            p.set_arm_targets(th)
            p.step()
            worst = max(worst, p.coupling_error_rad())
        assert worst < 1e-3, (variant, worst)


def test_model_export_cli_writes_a_loadable_scene(tmp_path):
    out = tmp_path / "scene.xml"
    result = CliRunner().invoke(main, ["model", "export", "--variant", "serial", "-o", str(out)])
    assert result.exit_code == 0, result.output
    m = mujoco.MjModel.from_xml_path(str(out))
    assert m.nbody > 10


def test_bad_vehicle_file_is_exit_code_2_and_names_the_key(tmp_path):
    from atdm_sitl.vehicle.loader import default_vehicle_path

    bad = tmp_path / "v.toml"
    bad.write_text(default_vehicle_path().read_text().replace("mass_kg = 2.711", "mass_kg = -2.711"))
    result = CliRunner().invoke(main, ["--vehicle", str(bad), "model", "export", "-o", str(tmp_path / "x.xml")])
    assert result.exit_code == 2
    assert "uav.mass_kg" in result.stderr and "must be > 0" in result.stderr
