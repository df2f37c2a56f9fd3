"""MD-H kinematics of the ATDM arm (atdm_sitl.arm.kinematics, .mounted): Jacobian vs finite differences,
closed forms, the theta_6 sign, the inverse kinematics round trip, the arm on the vehicle."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from atdm_sitl.arm import kinematics as kin
from atdm_sitl.arm.mounted import TIP_IN_FRAME7_M, MountedArm
from atdm_sitl.rotations import matrix_from_euler_zyx, yaw_matrix
from atdm_sitl.vehicle.config import ArmConfig


def _random_angles(arm: ArmConfig, rng: np.random.Generator, n: int) -> np.ndarray:
    lo, hi = np.array(arm.joints.lower_rad), np.array(arm.joints.upper_rad)
    return rng.uniform(lo, hi, size=(n, 4))


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    return t


def _trans_x(x: float) -> np.ndarray:
    t = np.eye(4)
    t[0, 3] = x
    return t


def _rotation_log(r: np.ndarray) -> np.ndarray:
    """Rotation vector of a small rotation matrix (enough for finite differences)."""
    angle = np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))
    if angle < 1e-12:
        return np.zeros(3)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return w * angle / (2 * np.sin(angle))


def test_jacobian_matches_finite_differences(vehicle):
    arm = vehicle.arm
    rng = np.random.default_rng(20261212)
    eps = 1e-6
    for th in _random_angles(arm, rng, 20):
        j = kin.jacobian(arm, th)
        t0 = kin.forward(arm, th)
        j_fd = np.zeros((6, 4))
        for k in range(4):
            dth = np.zeros(4)
            dth[k] = eps
            tp, tm = kin.forward(arm, th + dth), kin.forward(arm, th - dth)
            j_fd[:3, k] = (tp[:3, 3] - tm[:3, 3]) / (2 * eps)
            # Angular velocity in frame 0: log(R(th+) R(th-)^T) / (2 eps).
            j_fd[3:, k] = _rotation_log(tp[:3, :3] @ tm[:3, :3].T) / (2 * eps)
        np.testing.assert_allclose(j, j_fd, atol=1e-8)
        assert t0.shape == (4, 4)


def test_jacobian_point_offset_matches_finite_differences(vehicle):
    """The linear part for a point fixed in frame 7 (e.g. a tool tip 30 mm ahead)."""
    arm = vehicle.arm
    point = np.array([0.01, -0.02, 0.03])
    th = np.array([0.3, -0.5, 0.2, 1.1])
    eps = 1e-6

    def tip(q: np.ndarray) -> np.ndarray:
        return (kin.forward(arm, q) @ np.append(point, 1.0))[:3]

    j_fd = np.column_stack([(tip(th + eps * e) - tip(th - eps * e)) / (2 * eps) for e in np.eye(4)])
    np.testing.assert_allclose(kin.jacobian(arm, th, point_m=point)[:3], j_fd, atol=1e-8)


def test_elbow_chain_equals_rolling_closed_form(vehicle):
    """Frames 0 -> 2 = TransX(a_0) . elbow(2 th1, spacing a_1) . RotZ(+pi/2) (link 2's offset)."""
    arm = vehicle.arm
    a0, a1 = arm.links[0].a_m, arm.links[1].a_m
    assert (a0, a1) == (0.200, 0.080)  # the paper's table (docs/model.md §3.1); the check below relies on it
    rng = np.random.default_rng(7)
    for th in _random_angles(arm, rng, 50):
        t_0_2 = kin.frames(arm, th)[1]
        lhs = kin.elbow_closed_form(2 * th[0], spacing_m=a1)
        rhs = np.linalg.inv(_trans_x(a0)) @ t_0_2 @ _rot_z(-np.pi / 2)
        np.testing.assert_allclose(lhs, rhs, atol=1e-9)


def test_wrist_chain_equals_bending_closed_form(vehicle):
    """Frames 3 -> 6 with theta_6 = -th2 is the 2-DOF wrist: phi = th2, theta = 2 th3, h = a_4 = 90 mm."""
    arm = vehicle.arm
    h = arm.links[4].a_m
    assert h == 0.090
    rng = np.random.default_rng(11)
    for th in _random_angles(arm, rng, 50):
        fs = kin.frames(arm, th)
        # Frame 3 already contains joint 3's RotZ(th2); the closed form starts before it.
        chain = _rot_z(th[1]) @ np.linalg.inv(fs[2]) @ fs[5]
        np.testing.assert_allclose(kin.wrist_closed_form(th[1], 2 * th[2], h), chain, atol=1e-9)


def test_printed_plus_th2_sign_twists_the_hand(vehicle):
    """docs/paper-inconsistencies.md §1: with theta_6 = +th2 (as printed) changing only the bending direction at zero bend
    rotates the hand about its axis by 2 th2; with -th2 the hand does not move."""
    arm = vehicle.arm
    links = list(arm.links)
    links[5] = dataclasses.replace(links[5], theta_sign=+1)
    printed = dataclasses.replace(arm, links=tuple(links), theta6_sign=+1)

    straight = np.array([0.2, 0.0, 0.0, 0.0])
    for th2 in (-0.6, 0.3, 0.7):
        th = straight + np.array([0.0, th2, 0.0, 0.0])
        # Our chain: zero bend means the hand frame does not depend on the bending direction.
        np.testing.assert_allclose(kin.forward(arm, th), kin.forward(arm, straight), atol=1e-12)
        # Printed chain: the hand turns about its own z axis by 2 th2.
        r_rel = kin.forward(printed, straight)[:3, :3].T @ kin.forward(printed, th)[:3, :3]
        np.testing.assert_allclose(r_rel, _rot_z(2 * th2)[:3, :3], atol=1e-12)

    # And the printed chain no longer matches the closed-form wrist once the direction is non-zero.
    th = np.array([0.1, 0.5, 0.4, 0.0])
    fs = kin.frames(printed, th)
    chain = _rot_z(th[1]) @ np.linalg.inv(fs[2]) @ fs[5]
    assert np.abs(kin.wrist_closed_form(th[1], 2 * th[2], 0.090) - chain).max() > 0.1


def test_zero_pose_is_a_straight_arm_along_x0(vehicle):
    """Hand-computed zero pose. Link 2's +pi/2 offset turns x2 onto y0, so a_2 = 1 mm steps along y0;
    alpha_2 = pi/2 then points z3 (and, at zero wrist angles, z7) along x0, so the forearm continues the
    upper arm: frame 7 at (0.2 + 0.08 + 0.3 + 0.09 + 0.1, 0.001, 0) with its z axis along x0."""
    t = kin.forward(vehicle.arm, np.zeros(4))
    np.testing.assert_allclose(t[:3, 3], [0.77, 0.001, 0.0], atol=1e-15)
    np.testing.assert_allclose(t[:3, 2], [1.0, 0.0, 0.0], atol=1e-15)


# CLI ---------------------------------------------------------------------------------------------


def _reachable_poses(arm: ArmConfig, rng: np.random.Generator, n: int) -> np.ndarray:
    """Random joint angles inside the limits (85 % of them) with the elbow and the wrist bent at least
    0.15 rad: away from the straight, singular elbow and wrist, where no IK converges quickly."""
    lo, hi = np.array(arm.joints.lower_rad), np.array(arm.joints.upper_rad)
    out = []
    while len(out) < n:
        th = rng.uniform(0.85 * lo, 0.85 * hi)
        if abs(th[0]) >= 0.15 and abs(th[2]) >= 0.15:
            out.append(th)
    return np.array(out)


def test_ik_round_trip_on_random_reachable_poses(vehicle):
    """FK(th) is the target; the IK, from a seed 0.1 rad off, puts the point back on it (the arm is
    redundant for a position, so the angles themselves need not come back)."""
    arm = vehicle.arm
    lo, hi = np.array(arm.joints.lower_rad), np.array(arm.joints.upper_rad)
    rng = np.random.default_rng(11)
    for th in _reachable_poses(arm, rng, 60):
        target = kin.point_position(arm, th, TIP_IN_FRAME7_M)
        seed = np.clip(th + rng.normal(0.0, 0.1, 4), lo, hi)
        sol, residual = kin.solve_position(
            arm,
            target,
            seed,
            point_m=TIP_IN_FRAME7_M,
            lower_rad=lo,
            upper_rad=hi,
            posture_rad=np.zeros(4),
            posture=0.0,
            iterations=60,
            tolerance_m=1e-6,
        )
        assert residual < 1e-5
        assert np.all(sol >= lo) and np.all(sol <= hi)
        assert float(np.linalg.norm(kin.point_position(arm, sol, TIP_IN_FRAME7_M) - target)) == pytest.approx(
            residual, abs=1e-12
        )


def test_ik_posture_term_and_limits(vehicle):
    """With the posture term the IK still lands within a millimetre; a narrowed range is respected,
    and an unreachable target reports its residual."""
    arm = vehicle.arm
    lo, hi = np.array(arm.joints.lower_rad), np.array(arm.joints.upper_rad)
    posture = np.array([0.55, 0.0, -0.55, 0.0])
    rng = np.random.default_rng(12)
    for _ in range(20):
        target = kin.point_position(arm, np.clip(posture + rng.normal(0.0, 0.08, 4), lo, hi), TIP_IN_FRAME7_M)
        kwargs = dict(point_m=TIP_IN_FRAME7_M, lower_rad=lo, upper_rad=hi, posture_rad=posture, iterations=60)
        th, residual = kin.solve_position(arm, target, posture, **kwargs)
        assert residual < 1e-3 and np.all(th >= lo) and np.all(th <= hi)
    # At its own tips the posture is the answer: no iteration moves it.
    home = kin.point_position(arm, posture, TIP_IN_FRAME7_M)
    th, residual = kin.solve_position(arm, home, posture, **kwargs)
    assert residual == 0.0 and np.array_equal(th, posture)
    narrow_lo, narrow_hi = lo.copy(), hi.copy()
    narrow_lo[1], narrow_hi[1] = -0.05, 0.05
    sideways = kin.point_position(arm, posture, TIP_IN_FRAME7_M) + np.array([0.0, 0.0, 0.05])
    th, _ = kin.solve_position(
        arm, sideways, posture, point_m=TIP_IN_FRAME7_M, lower_rad=narrow_lo, upper_rad=narrow_hi, posture_rad=posture
    )
    assert -0.05 <= th[1] <= 0.05
    far = kin.point_position(arm, posture, TIP_IN_FRAME7_M) + np.array([3.0, 0.0, 0.0])
    th, residual = kin.solve_position(
        arm, far, posture, point_m=TIP_IN_FRAME7_M, lower_rad=lo, upper_rad=hi, posture_rad=posture
    )
    assert residual > 2.0 and np.all(th >= lo) and np.all(th <= hi)


def test_mounted_arm_places_and_solves_tips_in_the_world(vehicle):
    """tip_ned is FK through the mount and the attitude; solve() inverts it for a tilted, moved vehicle;
    hover_point_ned puts the posture's tips on a target at any heading."""
    posture = np.array([0.55, 0.0, -0.55, 0.0])
    geo = MountedArm(vehicle, posture_rad=posture)
    rng = np.random.default_rng(13)
    r_frd_0 = geo.r_frd_0
    assert np.allclose(r_frd_0.T @ r_frd_0, np.eye(3), atol=1e-12)  # a rotation
    for _ in range(20):
        vehicle_ned = rng.normal(0.0, 3.0, 3)
        r = matrix_from_euler_zyx(*rng.normal(0.0, 0.1, 2), rng.uniform(-np.pi, np.pi))
        th = np.clip(posture + rng.normal(0.0, 0.08, 4), geo.lower, geo.upper)
        tip = geo.tip_ned(th, vehicle_ned, r)
        expected = vehicle_ned + r @ (geo.mount_frd + r_frd_0 @ kin.point_position(vehicle.arm, th, TIP_IN_FRAME7_M))
        np.testing.assert_allclose(tip, expected, atol=1e-12)
        sol, residual = geo.solve(tip, vehicle_ned, r, posture, iterations=60)
        assert residual < 1e-3
        np.testing.assert_allclose(geo.tip_ned(sol, vehicle_ned, r), tip, atol=residual + 1e-12)
        yaw = rng.uniform(-np.pi, np.pi)
        hover = geo.hover_point_ned(tip, yaw)
        np.testing.assert_allclose(geo.tip_ned(posture, hover, yaw_matrix(yaw)), tip, atol=1e-12)


def _run(args: list[str]):
    from click.testing import CliRunner

    from atdm_sitl.cli import main

    return CliRunner().invoke(main, args)


def test_cli_fk_json_matches_library_with_negative_angles(vehicle):
    result = _run(["kinematics", "fk", "-0.1", "0.2", "-0.3", "2.5", "--json"])
    assert result.exit_code == 0, result.stderr
    import json

    out = json.loads(result.stdout)
    t = kin.forward(vehicle.arm, np.array([-0.1, 0.2, -0.3, 2.5]))
    np.testing.assert_allclose(out["position_m"], t[:3, 3], atol=1e-15)
    np.testing.assert_allclose(out["rotation"], t[:3, :3], atol=1e-15)


def test_cli_fk_text_and_double_dash():
    result = _run(["kinematics", "fk", "--", "-0.7", "0", "0", "-3.1"])
    assert result.exit_code == 0, result.stderr
    assert "position_m:" in result.stdout and "rotation:" in result.stdout


@pytest.mark.parametrize(
    ("angles", "message"),
    [
        (["0.8", "0", "0", "0"], "elbow = 0.8 rad is outside"),
        (["0", "0", "0", "-3.2"], "wrist_roll = -3.2 rad is outside"),
        (["0", "abc", "0", "0"], "wrist_pitch: 'abc' is not a number"),
        (["nan", "0", "0", "0"], "outside the joint limits"),
    ],
)
def test_cli_fk_bad_angle_is_a_usage_error(angles, message):
    result = _run(["kinematics", "fk", *angles])
    assert result.exit_code == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize(
    "args",
    [
        ["kinematics", "--help"],
        ["kinematics", "fk", "--help"],
        ["design", "--help"],
        ["design", "tendons", "--help"],
        ["design", "antiparallelogram", "--help"],
        ["workspace", "--help"],
    ],
)
def test_cli_help_of_kinematics_design_and_workspace(args):
    result = _run(args)
    assert result.exit_code == 0, result.stderr
    assert "Usage:" in result.stdout


def test_cli_fk_json_flag_before_negative_angles(vehicle):
    result = _run(["kinematics", "fk", "--json", "-0.5", "-0.2", "-0.1", "-1"])
    assert result.exit_code == 0, result.stderr
    import json

    pos = json.loads(result.stdout)["position_m"]
    np.testing.assert_allclose(pos, kin.forward(vehicle.arm, np.array([-0.5, -0.2, -0.1, -1.0]))[:3, 3], atol=1e-15)
