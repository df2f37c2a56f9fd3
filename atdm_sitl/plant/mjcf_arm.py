"""The arm's part of the generated MJCF: the MD-H chain of links from frame 0 to the hand, the link
centres of mass, and the gripper with its two fingers (:func:`build_chain`, called by
:mod:`atdm_sitl.plant.mjcf` for both variants)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

from atdm_sitl.arm import kinematics
from atdm_sitl.arm.mounted import GRIPPER_LENGTH_M
from atdm_sitl.plant.mjcf_xml import VEHICLE_COLLISION as _VEHICLE
from atdm_sitl.plant.mjcf_xml import combine as _combine
from atdm_sitl.plant.mjcf_xml import fmt as _fmt
from atdm_sitl.plant.mjcf_xml import inertial as _inertial
from atdm_sitl.plant.mjcf_xml import inertial_full as _inertial_full
from atdm_sitl.plant.mjcf_xml import sub as _sub
from atdm_sitl.rotations import from_matrix
from atdm_sitl.vehicle.config import VehicleConfig

_GRIPPER_LENGTH_M = GRIPPER_LENGTH_M  # finger length beyond frame 7 (the arm's tips: atdm_sitl.arm.mounted)


def link_com_in_frame(vehicle: VehicleConfig, index: int) -> np.ndarray:
    """COM of MD-H link ``index`` (0-based: link1 = 0) in its own frame, per ``arm.link_com``.

    "midpoint": halfway from the link's frame origin to the next frame's origin, which in frame i is
    (a_i, -sin(alpha_i) d_{i+1}, cos(alpha_i) d_{i+1}) whatever theta_{i+1} is. Link 7 has no next
    frame: its far end is the gripper's finger tips, _GRIPPER_LENGTH_M along z7.
    "origin": at the frame origin (the paper gives no COMs; both conventions are in the sweep).
    """
    links = vehicle.arm.links
    if vehicle.arm.link_com == "origin":
        return np.zeros(3)
    if index + 1 < len(links):
        nxt = links[index + 1]
        far = np.array([nxt.a_m, -math.sin(nxt.alpha_rad) * nxt.d_m, math.cos(nxt.alpha_rad) * nxt.d_m])
    else:
        far = np.array([0.0, 0.0, _GRIPPER_LENGTH_M])
    return 0.5 * far


def build_chain(frame0: ET.Element, v: VehicleConfig, placements: dict[str, tuple[int, np.ndarray]]) -> None:
    parent = frame0
    arm = v.arm
    for i, lk in enumerate(arm.links):
        # Body frame i relative to frame i-1: RotX(alpha) TransX(a) [RotZ(offset)] TransZ(d); the joint
        # angle (minus its constant offset) is the hinge's qpos, so qpos = sign * th[source].
        fixed = kinematics.mdh_transform(lk.alpha_rad, lk.a_m, lk.theta_offset_rad, lk.d_m)
        body = _sub(parent, "body", name=lk.name, pos=_fmt(fixed[:3, 3]), quat=_fmt(from_matrix(fixed[:3, :3])))
        lim_src = lk.theta_source
        lo, hi = arm.joints.lower_rad[lim_src], arm.joints.upper_rad[lim_src]
        if lk.theta_sign < 0:
            lo, hi = -hi, -lo
        _sub(body, "joint", name=f"j{i + 1}", type="hinge", axis="0 0 1", range=f"{lo:.10g} {hi:.10g}", ref="0")
        com = link_com_in_frame(v, i)
        mass = lk.mass_kg
        if i == len(arm.links) - 1:
            mass -= 2 * v.gripper.finger_mass_kg  # the fingers are part of the end-effector's mass
        mass, c, inertia = mass, com, np.diag(lk.inertia_kg_m2)
        for role, (link_index, point) in placements.items():
            if link_index == i:
                mass, c, inertia = _combine(
                    mass, c, inertia, v.actuator_mass_kg(role), point, np.diag(v.actuator_inertia_kg_m2(role))
                )
        _inertial_full(body, c, mass, inertia)
        far = 2 * link_com_in_frame_midpoint(v, i)
        # Link 7 is the hand: its palm and fingers are drawn by _build_gripper, and a capsule along the
        # fingers would fill the space where a grasped object goes.
        if np.linalg.norm(far) > 1e-6 and i < len(arm.links) - 1:
            _sub(
                body,
                "geom",
                name=f"{lk.name}_geom",
                type="capsule",
                fromto=_fmt([0, 0, 0, *far]),
                size="0.015" if i in (1, 6) else "0.012",
                rgba=".75 .75 .8 1",
                mass="0",
                **_VEHICLE,
            )
        parent = body
    _sub(parent, "site", name="end_effector", pos=_fmt([0, 0, _GRIPPER_LENGTH_M]), size="0.01")
    _build_gripper(parent, v)


def link_com_in_frame_midpoint(v: VehicleConfig, index: int) -> np.ndarray:
    """The midpoint-convention COM (used for drawing the link whatever the mass convention)."""
    links = v.arm.links
    if index + 1 < len(links):
        nxt = links[index + 1]
        return 0.5 * np.array([nxt.a_m, -math.sin(nxt.alpha_rad) * nxt.d_m, math.cos(nxt.alpha_rad) * nxt.d_m])
    return np.array([0.0, 0.0, _GRIPPER_LENGTH_M / 2])


def _build_gripper(hand: ET.Element, v: VehicleConfig) -> None:
    """Two parallel fingers sliding along x7, opening symmetrically (coupled by an equality)."""
    travel = v.gripper.finger_travel_m / 2  # each finger moves half the total opening
    _sub(
        hand,
        "geom",
        name="palm",
        type="box",
        pos="0 0 0.01",
        size="0.03 0.015 0.01",
        rgba=".3 .3 .35 1",
        mass="0",
        **_VEHICLE,
    )
    for side, sign in (("left", 1.0), ("right", -1.0)):
        fb = _sub(hand, "body", name=f"finger_{side}", pos=_fmt([sign * 0.006, 0, 0.02]))
        _inertial(fb, (0, 0, 0.025), v.gripper.finger_mass_kg, (2e-6, 2e-6, 5e-7))
        # The end stops sit 2 mm beyond the servo's range, so a fully open or closed finger is held by its
        # servo, not rattling against a stop while the arm swings.
        _sub(
            fb,
            "joint",
            name=f"finger_{side}",
            type="slide",
            axis=_fmt([sign, 0, 0]),
            range=f"-0.002 {travel + 0.002:.6g}",
            damping="1",
        )
        # The pads' contact is harder than the default (solref 2 ms = 2 physics steps, MuJoCo's refsafe
        # raises it to 2 dt for a longer step; impedance 0.99-0.999): MuJoCo's
        # friction is soft, and with the defaults a squeezed 100 g box crept down through the pads at
        # ~3-5 mm/s and turned ~1-2 deg/s about the closing axis, so it slid out during a carry
        # (measured in flight and on a two-pad model; with these ~0.4 mm/s, ~0.1 deg/s). priority 1:
        # these govern the pad-object contacts (objects have 0; fixtures 2, their friction governs).
        _sub(
            fb,
            "geom",
            name=f"finger_{side}_pad",
            type="box",
            pos=_fmt([sign * 0.004, 0, 0.035]),
            size="0.004 0.012 0.025",
            rgba=".2 .2 .2 1",
            mass="0",
            condim="4",
            friction="2 0.05 0.001",
            priority="1",
            solref="0.002 1",
            solimp="0.99 0.999 0.001",
            **_VEHICLE,
        )
