"""The arm's tendon geometry and its joint <-> capstan transmission (atdm_sitl.arm.tendon_geometry,
atdm_sitl.arm.transmission): round trips, the Jacobian against finite differences, the gripper and
the elbow's motor-zero shift, virtual work, and the arm package's place as a low layer."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from atdm_sitl.arm.tendon_geometry import TendonGeometry
from atdm_sitl.arm.transmission import (
    GRIPPER_CAPSTAN_RADIUS_M,
    INNFOS_COUNTER_R,
    Transmission,
    cable_stiffness_n_m,
)


def _random_q(tr: Transmission, rng: np.random.Generator) -> np.ndarray:
    """A commandable q = (th1..th4, gripper opening): the wrist bent either way, never straight (its
    bending direction is undefined there)."""
    bend = rng.uniform(0.01, 0.78) * rng.choice([-1.0, 1.0])
    return np.array(
        [
            rng.uniform(tr.reachable_lower_rad[0], tr.reachable_upper_rad[0]),
            rng.uniform(-0.78, 0.78),
            bend,
            rng.uniform(-3, 3),
            rng.uniform(0, 1),
        ]
    )


def test_transmission_round_trip_and_jacobian(vehicle):
    tr = Transmission.from_vehicle(vehicle)
    rng = np.random.default_rng(0)
    eps = 1e-6
    for _ in range(200):
        q = _random_q(tr, rng)
        assert np.allclose(tr.joint_angles(tr.capstan_angles(q)), q, atol=1e-9)
        J = tr.jacobian(q)
        num = np.column_stack(
            [(tr.capstan_angles(q + eps * e) - tr.capstan_angles(q - eps * e)) / (2 * eps) for e in np.eye(5)]
        )
        assert np.allclose(J, num, atol=1e-5)


def test_tendon_geometry_jacobian_and_inverse(vehicle):
    """The path changes' Jacobian against finite differences; the inverse takes th2 into [-pi/2, pi/2]
    (the same capstans as the other branch) and a straight wrist to th2 = th3 = 0."""
    geo = TendonGeometry.from_tendons(vehicle.tendons)
    rng = np.random.default_rng(1)
    eps = 1e-6
    for _ in range(100):
        th = rng.uniform(vehicle.arm.joints.lower_rad, vehicle.arm.joints.upper_rad)
        num = np.column_stack(
            [(geo.path_changes_m(th + eps * e) - geo.path_changes_m(th - eps * e)) / (2 * eps) for e in np.eye(4)]
        )
        np.testing.assert_allclose(geo.path_change_jacobian_m(th), num, atol=1e-9)
        other = th + np.array([0.0, math.pi, 0.0, 0.0])
        other[2] = -th[2]  # (th2 + pi, -th3): the same bend, described the other way round
        np.testing.assert_allclose(geo.capstan_angles(other), geo.capstan_angles(th), atol=1e-12)
        np.testing.assert_allclose(geo.joint_angles(geo.capstan_angles(other)), th, atol=1e-9)
    assert geo.joint_angles(geo.capstan_angles([0.3, 0.5, 0.0, 1.0])).tolist() == pytest.approx([0.3, 0.0, 0.0, 1.0])


def test_capstan_ratios_are_the_geometry(vehicle):
    geo = TendonGeometry.from_tendons(vehicle.tendons)
    k_e, k_w, k_r = geo.capstan_ratios
    th = np.array([0.3, -0.4, 0.5, 1.2])
    expected = [
        k_e * math.sin(th[0]),
        k_w * math.cos(th[1]) * math.sin(th[2]),
        k_w * math.sin(th[1]) * math.sin(th[2]),
        k_r * th[3],
    ]
    assert np.allclose(geo.capstan_angles(th), expected, rtol=1e-12, atol=0)
    t = vehicle.tendons
    assert k_e == pytest.approx(t.elbow.windings * t.elbow.offset_m / t.elbow.capstan_radius_m)
    assert k_w == pytest.approx(2 * t.wrist.windings * t.wrist.offset_m / t.wrist.capstan_radius_m)
    assert k_r == pytest.approx(t.roll.planetary_ratio * t.roll.capstan_radius_m / t.roll.drive_capstan_radius_m)


def test_elbow_ratio_and_counter_fit(vehicle):
    tr = Transmission.from_vehicle(vehicle)
    # dl/dtheta = (N_e d_e / 2) cos(theta/2) with theta = 2 th1; capstan = dl / 11 mm.
    assert tr.jacobian([0, 0, 0, 0, 0])[0, 0] == pytest.approx(6 * 0.048 * math.sqrt(2) / 0.011)
    span = 127 * 2 * math.pi / 36
    for th1 in np.linspace(tr.reachable_lower_rad[0], tr.reachable_upper_rad[0], 50):
        assert abs(tr.capstan_angles([th1, 0, 0, 0, 0])[0]) <= span + 1e-9
    assert tr.reachable_upper_rad[0] == pytest.approx(math.pi / 4)  # the stowed pose stays reachable
    assert -0.6 < tr.reachable_lower_rad[0] < -0.4
    assert tr.check_reachable([-0.7, 0, 0, 0, 0]) is not None


def test_elbow_zero_shift_and_gripper_map_round_trip(vehicle):
    """The elbow's motor zero is shifted by just enough to reach the stowed pose on the INNFOS counter;
    only the elbow is shifted; the gripper's capstan turns k_gripper per unit of opening, and both maps
    invert exactly. The ends of the reachable range sit exactly at the counter's limits."""
    tr = Transmission.from_vehicle(vehicle)
    geo = TendonGeometry.from_tendons(vehicle.tendons)
    span = INNFOS_COUNTER_R * 2 * math.pi / vehicle.qdd.gear_ratio
    offset = tr.zero_offset_rad[0]
    assert offset == pytest.approx(tr.k_elbow * math.sin(vehicle.arm.joints.upper_rad[0]) - span)
    assert offset > 0 and tr.zero_offset_rad[1:] == (0.0, 0.0, 0.0, 0.0)
    assert tr.k_gripper == pytest.approx(vehicle.gripper.finger_travel_m / GRIPPER_CAPSTAN_RADIUS_M)
    rng = np.random.default_rng(2)
    for _ in range(100):
        q = _random_q(tr, rng)
        phi = tr.capstan_angles(q)
        np.testing.assert_allclose(phi[:4], geo.capstan_angles(q[:4]) - np.array([offset, 0.0, 0.0, 0.0]), atol=1e-12)
        assert phi[4] == pytest.approx(tr.k_gripper * q[4], rel=1e-15)
        assert tr.joint_angles(phi)[0] == pytest.approx(q[0], abs=1e-12)
        assert tr.joint_angles(phi)[4] == pytest.approx(q[4], abs=1e-15)
    assert tr.capstan_angles([tr.reachable_upper_rad[0], 0, 0, 0, 0])[0] == pytest.approx(span)
    assert tr.capstan_angles([tr.reachable_lower_rad[0], 0, 0, 0, 0])[0] == pytest.approx(-span)
    assert tr.check_reachable([tr.reachable_lower_rad[0] + 1e-6, 0.1, 0.2, 0.0, 0.5]) is None
    assert "INNFOS position counter" in tr.check_reachable([tr.reachable_lower_rad[0] - 0.01, 0, 0, 0, 0])
    assert "joint limit" in tr.check_reachable([0.0, 0.0, 0.0, 0.0, 1.2])


def test_rates_and_forces_follow_from_the_jacobian(vehicle):
    """joint_rates inverts phi_dot = J q_dot away from the straight wrist; joint_forces is virtual work
    (tau . phi_dot = Q . q_dot); the strand tension is the shaft torque over the capstan radius."""
    tr = Transmission.from_vehicle(vehicle)
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = _random_q(tr, rng)
        q[2] = math.copysign(max(abs(q[2]), 0.1), q[2])
        q_dot, tau = rng.normal(size=5), rng.normal(size=5)
        phi_dot = tr.jacobian(q) @ q_dot
        np.testing.assert_allclose(tr.joint_rates(q, phi_dot), q_dot, atol=1e-9)
        assert float(tau @ phi_dot) == pytest.approx(float(tr.joint_forces(q, tau) @ q_dot), rel=1e-12)
    np.testing.assert_allclose(
        tr.strand_tension_n([0.2, -0.1, 0.3, 0.05, 0.01]),
        np.abs([0.2, -0.1, 0.3, 0.05, 0.01]) / np.array(tr.capstan_radius_m),
    )


def test_cable_stiffness_is_axial_rigidity_over_free_length(vehicle):
    for joint in ("elbow", "wrist", "roll"):
        expected = vehicle.cable.axial_rigidity_n / getattr(vehicle.tendons, joint).free_length_m
        assert cable_stiffness_n_m(vehicle, joint) == expected


def test_the_arm_package_is_a_low_layer():
    """Importing all of atdm_sitl.arm pulls in none of the plant, simulator, CAN layer, autopilot or
    missions, and no numba (the CAN host side and the design tool use it without numba's start-up)."""
    code = (
        "import sys\n"
        "import atdm_sitl.arm, atdm_sitl.arm.kinematics, atdm_sitl.arm.mounted\n"
        "import atdm_sitl.arm.tendon_geometry, atdm_sitl.arm.transmission\n"
        "bad = sorted(m for m in sys.modules if m == 'numba' or m.split('.')[:2] in (\n"
        "    ['atdm_sitl', 'plant'], ['atdm_sitl', 'sim'], ['atdm_sitl', 'can'], ['atdm_sitl', 'autopilot'],\n"
        "    ['atdm_sitl', 'missions']))\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "[]", out.stdout
