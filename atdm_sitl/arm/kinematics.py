"""Forward and inverse kinematics of the ATDM arm (modified D-H, Craig convention).

The arm is a 7-link chain driven by four independent angles th = (th1, th2, th3, th4): the rolling
elbow (links 1-2, each carrying th1, i.e. half the elbow angle), the 2-DOF "quaternion" wrist
(links 3-6; th2 = bending direction, th3 = half the bending angle on each of links 4 and 5) and the
forearm roll (link 7). Link i's joint angle is ``theta_sign * th[theta_source] + theta_offset``
(from the vehicle file), with theta_6 = -th2 (docs/paper-inconsistencies.md §1; the printed +th2 twists the hand).

Everything here is pure numpy on :class:`~atdm_sitl.vehicle.config.ArmConfig`, so the MJCF generator,
the workspace study, the disturbance model and the grasp's IK (:func:`solve_position`) share one
definition of the chain.
"""

from __future__ import annotations

import numpy as np

from atdm_sitl.vehicle.config import ArmConfig


def mdh_transform(alpha_rad: float, a_m: float, theta_rad: float, d_m: float) -> np.ndarray:
    """T_{i-1,i} = RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(theta_i) TransZ(d_i) (4x4)."""
    ca, sa = np.cos(alpha_rad), np.sin(alpha_rad)
    ct, st = np.cos(theta_rad), np.sin(theta_rad)
    return np.array(
        [
            [ct, -st, 0.0, a_m],
            [st * ca, ct * ca, -sa, -sa * d_m],
            [st * sa, ct * sa, ca, ca * d_m],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def link_angles(arm: ArmConfig, th: np.ndarray) -> np.ndarray:
    """The seven MD-H joint angles theta_1..theta_7 for the four independent angles."""
    th = np.asarray(th, dtype=float)
    return np.array([lk.theta_sign * th[lk.theta_source] + lk.theta_offset_rad for lk in arm.links])


def frames(arm: ArmConfig, th: np.ndarray) -> list[np.ndarray]:
    """Homogeneous transforms of MD-H frames 1..7 relative to frame 0 (the arm mount)."""
    out = []
    t = np.eye(4)
    for lk, theta in zip(arm.links, link_angles(arm, th)):
        t = t @ mdh_transform(lk.alpha_rad, lk.a_m, theta, lk.d_m)
        out.append(t)
    return out


def forward(arm: ArmConfig, th: np.ndarray) -> np.ndarray:
    """Pose of frame 7 (the end-effector frame) in frame 0 (4x4)."""
    return frames(arm, th)[-1]


def coupling_matrix(arm: ArmConfig) -> np.ndarray:
    """S (7x4): d theta / d th, the map from independent angle rates to the seven joint rates."""
    s = np.zeros((len(arm.links), 4))
    for i, lk in enumerate(arm.links):
        s[i, lk.theta_source] = lk.theta_sign
    return s


def jacobian(arm: ArmConfig, th: np.ndarray, point_m: np.ndarray | None = None) -> np.ndarray:
    """Geometric Jacobian (6x4) of frame 7 in frame 0: [v; w] = J th_dot.

    ``point_m`` (in frame 7) moves the linear part to another point of the last link; default its origin.
    Each MD-H joint rotates about its own z axis; the coupled pairs add up through
    :func:`coupling_matrix`.
    """
    fs = frames(arm, th)
    tip = fs[-1]
    p_tip = tip[:3, 3] if point_m is None else (tip @ np.append(point_m, 1.0))[:3]
    j7 = np.zeros((6, len(fs)))
    for i, f in enumerate(fs):
        z, o = f[:3, 2], f[:3, 3]
        j7[:3, i] = np.cross(z, p_tip - o)
        j7[3:, i] = z
    return j7 @ coupling_matrix(arm)


# Closed forms the chain must reproduce (docs/model.md §3.3) ---------------------------------------


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    t = np.eye(4)
    if axis == "x":
        t[1:3, 1:3] = [[c, -s], [s, c]]
    elif axis == "y":
        t[0, 0], t[0, 2], t[2, 0], t[2, 2] = c, s, -s, c
    else:
        t[0:2, 0:2] = [[c, -s], [s, c]]
    return t


def _trans(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def elbow_closed_form(theta_rad: float, spacing_m: float) -> np.ndarray:
    """Rolling elbow: RotZ(theta/2) TransX(spacing) RotZ(theta/2); spacing = 2R of the rolling pair."""
    return _rot("z", theta_rad / 2) @ _trans(x=spacing_m) @ _rot("z", theta_rad / 2)


def wrist_closed_form(phi_rad: float, theta_rad: float, height_m: float) -> np.ndarray:
    """2-DOF wrist: RotZ(phi) RotY(theta/2) TransZ(h) RotY(theta/2) RotZ(-phi)."""
    return (
        _rot("z", phi_rad)
        @ _rot("y", theta_rad / 2)
        @ _trans(z=height_m)
        @ _rot("y", theta_rad / 2)
        @ _rot("z", -phi_rad)
    )


# Inverse kinematics -----------------------------------------------------------------------------


def point_position(arm: ArmConfig, th: np.ndarray, point_m: np.ndarray) -> np.ndarray:
    """Position in frame 0 of ``point_m`` (given in frame 7) at the joint angles th."""
    return (forward(arm, th) @ np.append(point_m, 1.0))[:3]


def solve_position(
    arm: ArmConfig,
    target_m: np.ndarray,
    seed_rad: np.ndarray,
    *,
    point_m: np.ndarray,
    lower_rad: np.ndarray,
    upper_rad: np.ndarray,
    posture_rad: np.ndarray,
    iterations: int = 30,
    damping: float = 0.03,
    posture: float = 0.01,
    lateral_weight: float = 1.0,
    tolerance_m: float = 1e-4,
) -> tuple[np.ndarray, float]:
    """Joint angles th1..th4 (within [lower_rad, upper_rad]) putting ``point_m`` (frame 7) on
    ``target_m`` (frame 0), and the residual (m).

    Damped least squares, position only, on the linear 3x4 :func:`jacobian`, each iteration
    minimising |W (e - J d)|^2 + damping^2 |d|^2 + posture^2 |th + d - posture_rad|^2, i.e.
    d = (J^T W J + (damping^2 + posture^2) I)^-1 (J^T W e + posture^2 (posture_rad - th)), clipped to
    the limits. The posture term keeps the redundant arm near ``posture_rad`` instead of drifting to
    a straight, singular arm; W = diag(1, 1, lateral_weight^2) weights the error along z0 (the elbow
    axis: sideways, where only the wrist's bending direction moves the point, weakly). Starts from
    ``seed_rad`` clipped to the limits; stops early once the residual is below ``tolerance_m``.
    """
    th = np.clip(np.asarray(seed_rad, dtype=float), lower_rad, upper_rad)
    w = np.diag([1.0, 1.0, lateral_weight * lateral_weight])
    reg = (damping * damping + posture * posture) * np.eye(4)
    p2 = posture * posture
    err = target_m - point_position(arm, th, point_m)
    for _ in range(iterations):
        if float(np.linalg.norm(err)) < tolerance_m:
            break
        j = jacobian(arm, th, point_m)[:3]
        d = np.linalg.solve(j.T @ w @ j + reg, j.T @ w @ err + p2 * (posture_rad - th))
        th = np.clip(th + d, lower_rad, upper_rad)
        err = target_m - point_position(arm, th, point_m)
    return th, float(np.linalg.norm(err))
