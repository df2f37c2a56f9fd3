"""The exported MJCF opens in MuJoCo's viewer on a pose that holds, with the simulator's meaning of qpos."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from click.testing import CliRunner

from atdm_sitl.cli import main
from atdm_sitl.plant.mjcf import SceneOptions, build_mjcf
from atdm_sitl.plant.plant import Plant
from atdm_sitl.plant.viewer_model import viewer_mjcf


def _uav_speed_peak(m: mujoco.MjModel, seconds: float) -> float:
    """What the viewer does: reset to qpos0 and step, here with every control at zero."""
    d = mujoco.MjData(m)
    mujoco.mj_resetData(m, d)
    peak = 0.0
    for _ in range(round(seconds / m.opt.timestep)):
        mujoco.mj_step(m, d)
        peak = max(peak, float(np.linalg.norm(d.qvel[:3])))
    return peak


@pytest.mark.parametrize("variant", ["atdm", "serial"])
def test_viewer_start_is_the_plants_start_and_holds(vehicle, variant):
    scene = SceneOptions(variant=variant)
    m = mujoco.MjModel.from_xml_string(viewer_mjcf(vehicle, scene))
    plant = Plant(vehicle, scene=scene)
    np.testing.assert_array_equal(m.qpos0, m.keyframe("stow").qpos)
    np.testing.assert_allclose(m.qpos0, plant.data.qpos, atol=1e-12)
    # The simulator's own MJCF starts with the straight arm through the ground: the first contact
    # throws the vehicle up at ~100 m/s. The exported one rests on its gear while the passive arm sags.
    assert _uav_speed_peak(mujoco.MjModel.from_xml_string(build_mjcf(vehicle, scene)), 0.5) > 20.0
    assert _uav_speed_peak(m, 2.0) < 0.5


@pytest.mark.parametrize("key", ["stow", "hover"])
def test_keyframes_place_every_body_where_the_simulators_model_does(vehicle, key):
    """Re-basing qpos0 (joint refs) must not change what a joint value means."""
    scene = SceneOptions(variant="atdm")
    m = mujoco.MjModel.from_xml_string(viewer_mjcf(vehicle, scene))
    m_sim = mujoco.MjModel.from_xml_string(build_mjcf(vehicle, scene))
    d, d_sim = mujoco.MjData(m), mujoco.MjData(m_sim)
    mujoco.mj_resetDataKeyframe(m, d, m.keyframe(key).id)
    d_sim.qpos[:] = d.qpos
    mujoco.mj_forward(m, d)
    mujoco.mj_forward(m_sim, d_sim)
    np.testing.assert_allclose(d.xpos, d_sim.xpos, atol=1e-9)
    np.testing.assert_allclose(d.xquat, d_sim.xquat, atol=1e-9)
    equality = d.efc_type == mujoco.mjtConstraint.mjCNSTR_EQUALITY
    assert np.max(np.abs(d.efc_pos[equality])) < 1e-9  # the coupled hinges agree in the keyframe


def test_hover_keyframe_holds_the_vehicle_up(vehicle):
    m = mujoco.MjModel.from_xml_string(viewer_mjcf(vehicle, SceneOptions(variant="atdm")))
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.keyframe("hover").id)
    z0 = float(d.qpos[2])
    for _ in range(200):  # 0.2 s: the rotors carry the weight (the passive arm swings slowly)
        mujoco.mj_step(m, d)
    assert abs(float(d.qpos[2]) - z0) < 0.05


def test_model_export_names_its_keyframes_and_the_passive_arm(tmp_path):
    out = tmp_path / "scene.xml"
    result = CliRunner().invoke(main, ["model", "export", "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "keyframes stow, hover" in result.output and "passive" in result.output
    m = mujoco.MjModel.from_xml_path(str(out))
    assert m.nkey == 2
