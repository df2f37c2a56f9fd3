"""TAT transmission analytics: hand-computed values, geometry identities, limits, and the CLI."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from atdm_sitl.arm.transmission import cable_stiffness_n_m
from atdm_sitl.design import tendons as td

# Hand-computed from atdm.toml: EA = 1.4e4 N, L_free = 0.25 m (elbow), 0.60 m (wrist, roll).
K_ELBOW_CABLE = 1.4e4 / 0.25  # 56000 N/m
K_WRIST_CABLE = 1.4e4 / 0.60  # 23333.3 N/m
# (N_e d_e)^2 = 36 * (48 sqrt 2 mm)^2 = 36 * 4.608e-3 m^2 = 0.165888 m^2.
NE_DE_SQ = 0.165888


def _joint(analysis: td.TransmissionAnalysis, name: str) -> td.JointComparison:
    return next(j for j in analysis.joints if j.tat.joint == name)


def test_cable_stiffness_is_axial_rigidity_over_free_length(vehicle):
    assert cable_stiffness_n_m(vehicle, "elbow") == pytest.approx(K_ELBOW_CABLE)
    assert cable_stiffness_n_m(vehicle, "wrist") == pytest.approx(K_WRIST_CABLE)
    assert cable_stiffness_n_m(vehicle, "roll") == pytest.approx(K_WRIST_CABLE)


def test_elbow_stiffness_hand_values(vehicle):
    e = vehicle.tendons.elbow
    # theta = 0: (N_e d_e)^2 k / 2 = 0.165888 * 56000 / 2 = 4644.864 N m/rad.
    assert td.elbow_stiffness_n_m_rad(0.0, e, K_ELBOW_CABLE) == pytest.approx(4644.864, rel=1e-12)
    # theta = pi/2: 0.165888 * 0.5 * 56000 * 2 * 0.045^2 / (4 * 0.045^2 - 4.608e-3 * 0.5)
    #             = 4644.864 * 0.00405 / 0.005796 = 3245.63 N m/rad.
    assert td.elbow_stiffness_n_m_rad(math.pi / 2, e, K_ELBOW_CABLE) == pytest.approx(
        4644.864 * 0.00405 / 0.005796, rel=1e-12
    )
    # It is the paper's printed expression times 2R (which restores units of N m/rad).
    theta = np.linspace(-math.pi / 2, math.pi / 2, 7)
    printed = (
        NE_DE_SQ * np.cos(theta / 2) ** 2 * K_ELBOW_CABLE * 0.045 / (4 * 0.045**2 - 4.608e-3 * np.sin(theta / 2) ** 2)
    )
    np.testing.assert_allclose(td.elbow_stiffness_n_m_rad(theta, e, K_ELBOW_CABLE), printed * 2 * 0.045, rtol=1e-12)


def test_elbow_stiffness_is_sum_of_tendon_springs(vehicle):
    """k_elbow = sum_i k_i(theta) (dL_i/dtheta)^2 over the exported geometry (finite differences)."""
    e = vehicle.tendons.elbow
    eps = 1e-7
    for theta in np.linspace(-math.pi / 2, math.pi / 2, 9):
        (ap, np_), (am, nm) = td.elbow_tendon_lengths_m(theta + eps, e), td.elbow_tendon_lengths_m(theta - eps, e)
        d_ago, d_ant = (ap - am) / (2 * eps), (np_ - nm) / (2 * eps)
        k_ago, k_ant = td.elbow_tendon_stiffnesses_n_m(theta, e, K_ELBOW_CABLE)
        assert d_ago == pytest.approx(-td.elbow_moment_arm_m(theta, e), rel=1e-6)
        assert d_ant == pytest.approx(td.elbow_moment_arm_m(theta, e), rel=1e-6)
        assert k_ago * d_ago**2 + k_ant * d_ant**2 == pytest.approx(
            td.elbow_stiffness_n_m_rad(theta, e, K_ELBOW_CABLE), rel=1e-6
        )


def test_elbow_lengths_hand_values_and_cancel(vehicle):
    e = vehicle.tendons.elbow
    l_ago, l_ant = td.elbow_tendon_lengths_m(math.pi / 2, e)
    # 6 * (0.09 -/+ 0.0678823 * sin(pi/4)) = 6 * (0.09 -/+ 0.048) = 0.252 / 0.828 m.
    assert (l_ago, l_ant) == (pytest.approx(0.252), pytest.approx(0.828))
    theta = np.linspace(-1.5, 1.5, 11)
    l_ago, l_ant = td.elbow_tendon_lengths_m(theta, e)
    np.testing.assert_allclose(l_ago + l_ant, 4 * 6 * 0.045, rtol=1e-14)
    assert td.elbow_moment_arm_m(0.0, e) == pytest.approx(6 * 0.0678823 / 2, rel=1e-6)


def test_wrist_geometry_and_stiffness(vehicle):
    w = vehicle.tendons.wrist
    # dL_pitch = 2 * 4 * 0.04 * cos(0) * sin(pi/4) = 0.2263 m at a full pi/2 bend towards phi = 0.
    dp, dy = td.wrist_tendon_length_changes_m(0.0, math.pi / 2, w)
    assert (dp, dy) == (pytest.approx(0.32 * math.sin(math.pi / 4)), pytest.approx(0.0, abs=1e-15))
    # 2 N_w^2 w^2 k = 2 * 16 * 0.0016 * 23333.3 = 1194.67 N m/rad, straight wrist.
    assert td.wrist_stiffness_n_m_rad(0.0, w, K_WRIST_CABLE) == pytest.approx(2 * 16 * 0.0016 * K_WRIST_CABLE)
    eps = 1e-7
    rng = np.random.default_rng(3)
    for phi, theta in rng.uniform([-math.pi, -math.pi / 2], [math.pi, math.pi / 2], size=(10, 2)):
        jac = td.wrist_tendon_jacobian_m(phi, theta, w)
        fd = np.column_stack(
            [
                (
                    np.array(td.wrist_tendon_length_changes_m(phi + eps, theta, w))
                    - np.array(td.wrist_tendon_length_changes_m(phi - eps, theta, w))
                )
                / (2 * eps),
                (
                    np.array(td.wrist_tendon_length_changes_m(phi, theta + eps, w))
                    - np.array(td.wrist_tendon_length_changes_m(phi, theta - eps, w))
                )
                / (2 * eps),
            ]
        )
        np.testing.assert_allclose(jac, fd, atol=1e-8)
        # Four tendons (two antagonistic pairs), each a spring k_cable: K_theta = 2 k |dL/dtheta|^2.
        assert 2 * K_WRIST_CABLE * (jac[:, 1] @ jac[:, 1]) == pytest.approx(
            td.wrist_stiffness_n_m_rad(theta, w, K_WRIST_CABLE), rel=1e-12
        )


def test_roll_hand_values(vehicle):
    r = vehicle.tendons.roll
    assert td.roll_stiffness_n_m_rad(r, K_WRIST_CABLE) == pytest.approx(2 * (5 * 0.025) ** 2 * K_WRIST_CABLE)
    assert td.roll_torque_n_m(100.0, r) == pytest.approx(5 * 0.025 * 100.0)
    assert td.roll_tendon_length_change_m(0.2, r) == pytest.approx(5 * 0.025 * 0.2)


def test_antagonistic_tensions_and_cable_limit():
    assert td.antagonistic_tensions_n(40.0, 67.5) == (87.5, 47.5)
    assert td.antagonistic_tensions_n(135.0, 67.5) == (135.0, 0.0)  # antagonist just slack
    assert td.antagonistic_tensions_n(150.0, 67.5) == (150.0, 0.0)
    assert td.max_delta_tension_n(135.0, 67.5) == 135.0
    assert td.max_delta_tension_n(135.0, 20.0) == 135.0
    # Above half the maximum the agonist reaches T_max first: T0 + dT/2 = T_max.
    assert td.max_delta_tension_n(135.0, 100.0) == pytest.approx(70.0)
    ago, _ = td.antagonistic_tensions_n(70.0, 100.0)
    assert ago == pytest.approx(135.0)


def test_default_design_is_cable_limited_with_hand_values(vehicle):
    a = td.analyse(vehicle)
    assert a.breaking_load_n == 270.0 and a.max_tension_n == 135.0
    elbow = _joint(a, "elbow")
    assert elbow.tat.amplification == 6 and elbow.baseline.amplification == 1
    peak = next(lim for lim in elbow.tat.torque_limits if lim.level == "peak")
    # 20.7 N m / 11 mm = 1881.8 N at the capstan > 135 N the cable allows: cable-limited.
    assert peak.motor_delta_tension_n == pytest.approx(20.7 / 0.011)
    assert peak.limited_by == "cable" and peak.delta_tension_n == 135.0
    # (6 * 67.88 mm / 2) * 135 N = 27.49 N m straight, times cos(pi/4) at the +/- pi/2 ends.
    assert peak.torque_max_n_m == pytest.approx(6 * 0.0678823 / 2 * 135, rel=1e-6)
    assert peak.torque_min_n_m == pytest.approx(6 * 0.0678823 / 2 * 135 * math.cos(math.pi / 4), rel=1e-6)
    assert (peak.agonist_tension_n, peak.antagonist_tension_n, peak.breaking_safety_factor) == (135.0, 0.0, 2.0)
    assert elbow.tat.stiffness_max_n_m_rad == pytest.approx(4644.864)
    # The baseline: same cable tension, 1/N the torque and 1/N^2 the stiffness.
    base = next(lim for lim in elbow.baseline.torque_limits if lim.level == "peak")
    assert base.torque_max_n_m == pytest.approx(peak.torque_max_n_m / 6)
    np.testing.assert_allclose(np.array(elbow.baseline.stiffness_n_m_rad) * 36, elbow.tat.stiffness_n_m_rad)

    wrist = _joint(a, "wrist")
    w_peak = next(lim for lim in wrist.tat.torque_limits if lim.level == "peak")
    # N_w w dT = 4 * 0.04 * 135 = 21.6 N m; worst: cos(pi/4) at full bend and phi = 0 (|sin|+|cos| = 1);
    # best: straight and phi = pi/4 (sqrt 2).
    assert w_peak.torque_min_n_m == pytest.approx(21.6 * math.cos(math.pi / 4))
    assert w_peak.torque_max_n_m == pytest.approx(21.6 * math.sqrt(2))

    roll = _joint(a, "roll")
    # Roll runs on the XM430 (allocation): only its 4.1 N m stall torque, 372.7 N > 135 N.
    assert [lim.level for lim in roll.tat.torque_limits] == ["peak"]
    r_peak = roll.tat.torque_limits[0]
    assert r_peak.motor_torque_n_m == 4.1 and r_peak.limited_by == "cable"
    assert r_peak.torque_max_n_m == pytest.approx(5 * 0.025 * 135)
    assert roll.baseline.torque_limits[0].torque_max_n_m == pytest.approx(0.025 * 135)


def test_weak_motor_is_motor_limited(vehicle):
    weak = dataclasses.replace(
        vehicle, qdd=dataclasses.replace(vehicle.qdd, peak_torque_n_m=0.55, rated_torque_n_m=0.3)
    )
    elbow = _joint(td.analyse(weak), "elbow")
    peak, rated = elbow.tat.torque_limits
    # 0.55 N m / 11 mm = 50 N < 135 N.
    assert peak.limited_by == "motor" and peak.delta_tension_n == pytest.approx(50.0)
    assert peak.torque_max_n_m == pytest.approx(6 * 0.0678823 / 2 * 50, rel=1e-6)
    assert (peak.agonist_tension_n, peak.antagonist_tension_n) == (pytest.approx(92.5), pytest.approx(42.5))
    assert rated.delta_tension_n == pytest.approx(0.3 / 0.011)


def test_roll_on_a_qdd_reports_peak_and_rated(vehicle):
    acts = tuple(dataclasses.replace(a, kind="qdd_ne30_36") if a.role == "wrist_roll" else a for a in vehicle.actuators)
    roll = _joint(td.analyse(dataclasses.replace(vehicle, actuators=acts)), "roll")
    assert [lim.level for lim in roll.tat.torque_limits] == ["peak", "rated"]


def test_cli_design_tendons_json(vehicle):
    from click.testing import CliRunner

    from atdm_sitl.cli import main

    result = CliRunner().invoke(main, ["design", "tendons", "--json"])
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["cable"]["breaking_load_n"] == 270.0
    assert out["cable"]["axial_rigidity_n"] == 1.4e4
    elbow = out["joints"]["elbow"]
    assert elbow["tat"]["k_cable_n_m"] == pytest.approx(K_ELBOW_CABLE)
    assert elbow["tat"]["amplification"] == 6 and elbow["baseline"]["amplification"] == 1
    assert max(elbow["tat"]["stiffness_n_m_rad"]) == pytest.approx(4644.864)
    assert set(out["joints"]) == {"elbow", "wrist", "roll"}

    text = CliRunner().invoke(main, ["design", "tendons"])
    assert text.exit_code == 0, text.stderr
    assert "elbow" in text.stdout and "cable" in text.stdout
