"""Small MJCF writing helpers shared by the scene builder (:mod:`atdm_sitl.plant.mjcf`) and the
arm's chain (:mod:`atdm_sitl.plant.mjcf_arm`): number formatting, elements, inertials."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

# Collision filtering: vehicle geoms never collide with each other (the arm may pass the base in
# simulation: self-collision is not what the studies are about), but collide with the world.
VEHICLE_COLLISION = {"contype": "2", "conaffinity": "0"}


def fmt(values) -> str:
    return " ".join(f"{float(v):.10g}" for v in np.ravel(values))


def sub(parent: ET.Element, tag: str, **attrs: str) -> ET.Element:
    return ET.SubElement(parent, tag, {k: v for k, v in attrs.items() if v is not None})


def inertial(parent: ET.Element, pos, mass: float, diag, quat=None) -> None:
    attrs = {"pos": fmt(pos), "mass": f"{mass:.10g}", "diaginertia": fmt(diag)}
    if quat is not None:
        attrs["quat"] = fmt(quat)
    sub(parent, "inertial", **attrs)


def combine(m1: float, c1, i1: np.ndarray, m2: float, c2, i2: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, COM and full inertia (about the combined COM) of two point-inertias (parallel axis)."""
    m = m1 + m2
    c = (m1 * np.asarray(c1) + m2 * np.asarray(c2)) / m
    out = np.zeros((3, 3))
    for mk, ck, ik in ((m1, c1, i1), (m2, c2, i2)):
        r = np.asarray(ck) - c
        out += ik + mk * (np.dot(r, r) * np.eye(3) - np.outer(r, r))
    return m, c, out


def inertial_full(parent: ET.Element, pos, mass: float, inertia: np.ndarray) -> None:
    # MuJoCo's fullinertia order: ixx iyy izz ixy ixz iyz
    i = inertia
    sub(
        parent,
        "inertial",
        pos=fmt(pos),
        mass=f"{mass:.10g}",
        fullinertia=fmt([i[0, 0], i[1, 1], i[2, 2], i[0, 1], i[0, 2], i[1, 2]]),
    )
