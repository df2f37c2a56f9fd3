"""The MJCF for people: the simulator's scene, re-based so that MuJoCo's viewer opens on a pose that holds.

MuJoCo's viewer starts every model at ``qpos0``, the configuration in which the MJCF writes its bodies.
The simulator's scene writes the arm straight (every joint angle 0) with the UAV resting on its gear, so
in the viewer the straight arm starts through the ground and the first step's contact impulse throws
the vehicle into the air. The simulator never sees that pose: :meth:`Plant.reset` places the arm in its
stow pose first.

This module moves ``qpos0`` to the plant's own start state without changing what a joint value means:
each joint gets ``ref`` = its stow value and its body is written rotated (hinge) or shifted (slide) by
that value about the joint axis, which is MuJoCo's definition of ``ref`` ("the joint value corresponding
to the initial model configuration"). A keyframe's ``qpos`` therefore places every body exactly where
the same ``qpos`` places it in the simulator's model (tested). Joint equality constraints are written
relative to ``qpos0`` by MuJoCo, and the stow pose satisfies every coupling (the paired hinges carry the
same angle), so they hold unchanged.

Two keyframes are added: ``stow`` (resting on the gear, the start of every session; equal to ``qpos0``)
and, for a free-flying UAV, ``hover`` (2 m up with every rotor at hover thrust). The arm is passive in
this model: its drives, cables and the rotor lag are the simulator's (:mod:`atdm_sitl.plant.plant`), so
in the viewer the arm sags under gravity from its stow pose.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from atdm_sitl.plant.mjcf import SceneOptions, build_mjcf
from atdm_sitl.vehicle.config import VehicleConfig

#: Height of the ``hover`` keyframe above the resting pose (m): clear of the ground with the arm at any angle.
HOVER_HEIGHT_M = 2.0


def _fmt(values) -> str:
    return " ".join(f"{float(v):.12g}" for v in np.ravel(values))


def _floats(text: str | None, default: tuple[float, ...]) -> np.ndarray:
    return np.array([float(v) for v in text.split()]) if text else np.array(default, dtype=float)


def _axis_angle_quat(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_axisAngle2Quat(q, axis / np.linalg.norm(axis), angle_rad)
    return q


def _rebase_joint(body: ET.Element, joint: ET.Element, value: float) -> None:
    """Write ``body`` as it stands at joint value ``value`` and make that value the joint's ``ref``."""
    if joint.get("pos") not in (None, "0 0 0"):
        raise ValueError(f"joint {joint.get('name')!r}: only joints at their body's origin can be re-based")
    axis = _floats(joint.get("axis"), (0.0, 0.0, 1.0))
    quat = _floats(body.get("quat"), (1.0, 0.0, 0.0, 0.0))
    if joint.get("type", "hinge") == "hinge":
        rotated = np.empty(4)
        mujoco.mju_mulQuat(rotated, quat, _axis_angle_quat(axis, value))
        body.set("quat", _fmt(rotated))
    else:  # slide: the body moves along the axis, expressed in the body's frame
        shift = np.empty(3)
        mujoco.mju_rotVecQuat(shift, axis / np.linalg.norm(axis) * value, quat)
        body.set("pos", _fmt(_floats(body.get("pos"), (0.0, 0.0, 0.0)) + shift))
    joint.set("ref", f"{value:.12g}")


def viewer_mjcf(vehicle: VehicleConfig, scene: SceneOptions) -> str:
    """The scene's MJCF with ``qpos0`` at the plant's start state and the ``stow``/``hover`` keyframes."""
    from atdm_sitl.plant.plant import Plant

    plant = Plant(vehicle, scene=scene)  # its reset() is the start state every session begins from
    m, start_qpos, start_ctrl = plant.model, plant.data.qpos.copy(), plant.data.ctrl.copy()
    root = ET.fromstring(build_mjcf(vehicle, scene))
    bodies = {b.get("name"): b for b in root.iter("body")}
    for b in bodies.values():
        for j in b.findall("joint"):
            jnt = m.joint(j.get("name"))
            value = float(start_qpos[jnt.qposadr[0]])
            if value != 0.0:
                _rebase_joint(b, j, value)
    keyframes = ET.SubElement(root, "keyframe")
    ET.SubElement(keyframes, "key", name="stow", qpos=_fmt(start_qpos), ctrl=_fmt(start_ctrl))
    free = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if free and not scene.fix_uav:
        hover_qpos, hover_ctrl = start_qpos.copy(), start_ctrl.copy()
        hover_qpos[m.jnt_qposadr[free[0]] + 2] += HOVER_HEIGHT_M
        rotors = [i for i in range(m.nu) if m.actuator(i).name.startswith("rotor")]
        weight_n = float(m.body_subtreemass[m.body("uav").id]) * vehicle.environment.gravity_m_s2
        hover_ctrl[rotors] = weight_n / len(rotors)
        ET.SubElement(keyframes, "key", name="hover", qpos=_fmt(hover_qpos), ctrl=_fmt(hover_ctrl))
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")
