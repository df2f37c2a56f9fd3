"""The PX4 airframe in firmware_cfg/ must describe the vehicle the plant simulates."""

from __future__ import annotations

import re

import mujoco
import numpy as np
import pytest

from atdm_sitl.plant.plant import Plant
from atdm_sitl.sim.arm_channels import ARM_OUTPUT_FUNCTIONS, FIRST_ARM_OUTPUT
from atdm_sitl.sim.px4_process import AIRFRAME_NAME, firmware_cfg_dir

AIRFRAME = firmware_cfg_dir() / "airframes" / AIRFRAME_NAME


def parse_params(text: str) -> dict[str, float]:
    params: dict[str, float] = {}
    for line in text.splitlines():
        m = re.fullmatch(r"\s*param set-default (\w+) (\S+)\s*(#.*)?", line)
        if m:
            assert m.group(1) not in params, f"{m.group(1)} set twice"
            params[m.group(1)] = float(m.group(2))
    return params


@pytest.fixture(scope="module")
def airframe() -> tuple[str, dict[str, float]]:
    text = AIRFRAME.read_text()
    return text, parse_params(text)


@pytest.fixture(scope="module")
def plant(vehicle) -> Plant:
    return Plant(vehicle, variant="atdm")


def test_header_follows_px4_conventions(airframe):
    text, params = airframe
    lines = text.splitlines()
    assert lines[0] == "#!/bin/sh"
    assert "# @type Hexarotor x" in lines and "# @class Copter" in lines
    assert any(line.startswith("# @name ") for line in lines)
    assert ". ${R}etc/init.d/rc.mc_defaults" in lines
    assert params["CA_AIRFRAME"] == 0 and params["CA_ROTOR_COUNT"] == 6
    assert 22000 <= int(AIRFRAME_NAME.split("_")[0]) <= 22999  # PX4's custom-airframe range


def test_rotor_geometry_equals_the_vehicle_and_the_mjcf(airframe, vehicle, plant):
    _, params = airframe
    model = plant.model
    expected_frd = vehicle.rotors.positions_frd_m()
    for i in range(vehicle.rotors.count):
        px4 = np.array([params[f"CA_ROTOR{i}_PX"], params[f"CA_ROTOR{i}_PY"], params[f"CA_ROTOR{i}_PZ"]])
        np.testing.assert_allclose(px4, expected_frd[i], atol=1e-5, err_msg=f"rotor {i} vs atdm.toml")
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"thrust{i}")
        assert site >= 0
        assert mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.site_bodyid[site]) == "uav"
        site_frd = model.site_pos[site] * np.array([1.0, -1.0, -1.0])  # body FLU -> FRD
        np.testing.assert_allclose(px4, site_frd, atol=1e-5, err_msg=f"rotor {i} vs MJCF site thrust{i}")


def test_spin_directions_and_moment_coefficients(airframe, vehicle, plant):
    _, params = airframe
    model = plant.model
    for i, direction in enumerate(vehicle.rotors.directions):
        km = params[f"CA_ROTOR{i}_KM"]
        assert km == pytest.approx(direction * vehicle.rotors.moment_coefficient_m)  # KM > 0 = CCW
        act = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"rotor{i}")
        gear = model.actuator_gear[act]
        np.testing.assert_allclose(gear[:3], [0.0, 0.0, 1.0])  # thrust up the body z axis (FLU)
        # A CCW rotor's reaction turns the body clockwise seen from above: negative moment about
        # FLU z, i.e. the opposite sign of KM.
        assert gear[5] == pytest.approx(-km)
        assert params[f"CA_ROTOR{i}_CT"] == pytest.approx(vehicle.rotors.max_thrust_n)


def test_hexa_x_order_matches_px4(vehicle):
    # PX4 hexa-x: 1 right CW, 2 left CCW, 3 front-left CW, 4 rear-right CCW, 5 front-right CCW, 6 rear-left CW.
    assert list(vehicle.rotors.angles_deg) == [90.0, 270.0, 330.0, 150.0, 30.0, 210.0]
    assert list(vehicle.rotors.directions) == [-1, 1, -1, 1, 1, -1]


def test_outputs_motors_then_arm(airframe):
    _, params = airframe
    for n in range(1, 7):
        assert params[f"PWM_MAIN_FUNC{n}"] == 100 + n
    for k, function in enumerate(ARM_OUTPUT_FUNCTIONS):
        assert params[f"PWM_MAIN_FUNC{FIRST_ARM_OUTPUT + k}"] == function


def test_hover_thrust_matches_the_loaded_plant(airframe, plant, vehicle):
    _, params = airframe
    assert params["THR_MDL_FAC"] == 1.0  # thrust ~ command^2 in the plant
    hover_thrust = plant.hover_command() ** 2  # what PX4 sees after undoing the square
    assert params["MPC_THR_HOVER"] == pytest.approx(hover_thrust, abs=0.01)
    weight = vehicle.total_mass_kg * vehicle.environment.gravity_m_s2
    assert hover_thrust == pytest.approx(weight / (vehicle.rotors.count * vehicle.rotors.max_thrust_n), rel=0.02)
    assert 1 / hover_thrust >= 2.0  # at least 2:1 thrust-to-weight


def test_firmware_readme_states_the_version_word_of_the_release_it_names():
    """PX4's ver_sw_release is major<<24 | minor<<16 | patch<<8 | type (0xFF = official release)."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "firmware_cfg" / "README.md").read_text(encoding="utf-8")
    m = re.search(r"`ver_sw_release` (0x[0-9A-Fa-f]{8}), v(\d+)\.(\d+)\.(\d+)", text)
    assert m, "firmware_cfg/README.md names the release's ver_sw_release"
    major, minor, patch = (int(g) for g in m.groups()[1:])
    assert int(m.group(1), 16) == (major << 24) | (minor << 16) | (patch << 8) | 0xFF
