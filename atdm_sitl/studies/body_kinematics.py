"""Batch kinematics of the arm subtree along a motion, relative to the UAV: each body's COM position,
velocity, acceleration, inertia and angular rate and acceleration (n samples at once), down the
MD-H chain (Craig's convention). The disturbance models (:mod:`atdm_sitl.studies.disturbance`) sum
the wrenches of these bodies."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from atdm_sitl.studies.disturbance import ArmMassModel, HingeMotion


@dataclass(frozen=True, slots=True)
class BodyKinematics:
    """Per body (n x ...): COM position, velocity, acceleration relative to the UAV (body axes, time
    derivatives in the body frame), inertia in body axes, relative angular rate and acceleration."""

    mass_kg: float
    r: np.ndarray
    v: np.ndarray
    a: np.ndarray
    inertia: np.ndarray
    omega: np.ndarray
    alpha: np.ndarray


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n x 3) arrays (np.cross is several times slower on these shapes)."""
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _mdh_batch(alpha: float, a: float, theta: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (n x 3 x 3) and the constant translation (3,) of T_{i-1,i} (Craig)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    ct, st = np.cos(theta), np.sin(theta)
    rot = np.empty((theta.shape[0], 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 0, 2] = ct, -st, 0.0
    rot[:, 1, 0], rot[:, 1, 1], rot[:, 1, 2] = st * ca, ct * ca, -sa
    rot[:, 2, 0], rot[:, 2, 1], rot[:, 2, 2] = st * sa, ct * sa, ca
    return rot, np.array([a, -sa * d, ca * d])


def body_kinematics(model: ArmMassModel, motion: HingeMotion) -> list[BodyKinematics]:
    """Every body of the arm subtree along a hinge motion, relative to the UAV (body axes)."""
    n = motion.count
    zeros = np.zeros((n, 3))
    rot = np.broadcast_to(model.mount_rotation_flu, (n, 3, 3))
    pos = np.broadcast_to(model.mount_position_flu_m, (n, 3)).copy()
    vel, acc, omega, alpha = zeros, zeros, zeros, zeros
    frames = []
    for i, lk in enumerate(model.links):
        r_fix, trans = _mdh_batch(lk.alpha_rad, lk.a_m, motion.q_rad[:, i] + lk.theta_offset_rad, lk.d_m)
        r = np.einsum("nij,j->ni", rot, trans)  # from the parent origin to this joint, body axes
        pos = pos + r
        vel = vel + cross(omega, r)
        acc = acc + cross(alpha, r) + cross(omega, cross(omega, r))
        rot = rot @ r_fix
        z = rot[:, :, 2]
        spin = motion.qd_rad_s[:, i, None] * z
        alpha = alpha + motion.qdd_rad_s2[:, i, None] * z + cross(omega, spin)
        omega = omega + spin
        frames.append((rot, pos, vel, acc, omega, alpha))
    out = []
    for b in model.bodies:
        if b.link < 0:
            r = np.broadcast_to(b.com_m, (n, 3))
            out.append(
                BodyKinematics(b.mass_kg, r, zeros, zeros, np.broadcast_to(b.inertia_kg_m2, (n, 3, 3)), zeros, zeros)
            )
            continue
        rot, pos, vel, acc, omega, alpha = frames[b.link]
        c = np.einsum("nij,j->ni", rot, b.com_m)
        w_c = cross(omega, c)
        out.append(
            BodyKinematics(
                b.mass_kg,
                pos + c,
                vel + w_c,
                acc + cross(alpha, c) + cross(omega, w_c),
                rot @ b.inertia_kg_m2 @ np.transpose(rot, (0, 2, 1)),
                omega,
                alpha,
            )
        )
    return out
