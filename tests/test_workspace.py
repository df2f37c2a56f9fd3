"""Workspace study: batched FK, the volume methods on shapes with known volume, the study, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from atdm_sitl.arm import kinematics as kin
from atdm_sitl.design import workspace as ws
from atdm_sitl.errors import UsageError


def test_batched_positions_match_md_h_forward_kinematics(vehicle):
    arm = vehicle.arm
    rng = np.random.default_rng(5)
    th = ws.sample_joint_angles(arm, 64, rng)
    got = ws.end_effector_positions_m(arm, th)
    r, p = arm.mount_rotation(), np.asarray(arm.mount_position_m)
    want = np.array([r @ kin.forward(arm, q)[:3, 3] + p for q in th])
    np.testing.assert_allclose(got, want, atol=1e-12)
    # Hand check at zero: the straight arm (0.77 m along x0, 1 mm along y0) hangs from the mount at
    # z = -0.15 m with x0 = -z and y0 = z0 x x0 = (-y) x (-z) = +x (FLU).
    np.testing.assert_allclose(ws.end_effector_positions_m(arm, np.zeros((1, 4)))[0], [0.001, 0.0, -0.92], atol=1e-12)


def test_samples_respect_joint_limits_and_seed(vehicle):
    arm = vehicle.arm
    a = ws.sample_joint_angles(arm, 1000, np.random.default_rng(1))
    assert a.shape == (1024, 4)
    assert np.all(a >= np.array(arm.joints.lower_rad)) and np.all(a <= np.array(arm.joints.upper_rad))
    np.testing.assert_array_equal(a, ws.sample_joint_angles(arm, 1000, np.random.default_rng(1)))
    assert not np.array_equal(a, ws.sample_joint_angles(arm, 1000, np.random.default_rng(2)))


def test_alpha_shape_volume_of_a_spherical_shell_is_not_its_hull():
    """A non-convex body of known volume: the shell 0.1 m < r < 0.2 m (convex hull: the full ball)."""
    rng = np.random.default_rng(0)
    n = 40000
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    r = (rng.uniform(0.1**3, 0.2**3, n)) ** (1 / 3)
    pts = u * r[:, None]
    exact = 4 / 3 * math.pi * (0.2**3 - 0.1**3)
    vol = ws.alpha_shape_volume_3d_m3(pts, alpha_m=0.03)
    assert vol == pytest.approx(exact, rel=0.05)
    assert vol < 0.97 * 4 / 3 * math.pi * 0.2**3  # well below the hull's (ball) volume


def _filled_rectangle(rng, n, rho, z):
    return np.column_stack([rng.uniform(*rho, n), rng.uniform(*z, n)])


def test_revolved_volumes_of_a_hollow_cylinder_and_the_vertical_sweep():
    rng = np.random.default_rng(1)
    tri = ws.alpha_shape_triangles_2d(_filled_rectangle(rng, 20000, (0.1, 0.3), (0.0, 0.2)), alpha_m=0.02)
    exact = math.pi * (0.3**2 - 0.1**2) * 0.2
    assert ws.revolved_volume_m3(tri) == pytest.approx(exact, rel=0.01)
    assert ws.revolved_swept_volume_m3(tri, 0.0, 0.0005) == pytest.approx(ws.revolved_volume_m3(tri), rel=1e-3)
    # Swept +/- 0.1 m: the height grows from 0.2 to 0.4 m.
    assert ws.revolved_swept_volume_m3(tri, 0.1, 0.0005) == pytest.approx(exact * 2, rel=0.01)


def test_vertical_sweep_merges_overlaps_and_keeps_gaps():
    """Two bands z in [0, 0.1] and [0.3, 0.4] at 0.1 < rho < 0.3: a sweep of +/-0.05 m leaves the gap
    (height 2 x 0.2 = 0.4 m), +/-0.15 m closes it (one band from -0.15 to 0.55 m, 0.7 m)."""
    rng = np.random.default_rng(2)
    pts = np.vstack(
        [_filled_rectangle(rng, 10000, (0.1, 0.3), (0.0, 0.1)), _filled_rectangle(rng, 10000, (0.1, 0.3), (0.3, 0.4))]
    )
    tri = ws.alpha_shape_triangles_2d(pts, alpha_m=0.02)
    ring = math.pi * (0.3**2 - 0.1**2)
    assert ws.revolved_volume_m3(tri) == pytest.approx(ring * 0.2, rel=0.015)
    assert ws.revolved_swept_volume_m3(tri, 0.05, 0.0005) == pytest.approx(ring * 0.4, rel=0.01)
    assert ws.revolved_swept_volume_m3(tri, 0.15, 0.0005) == pytest.approx(ring * 0.7, rel=0.01)


def test_study_cases_nest_and_are_consistent(vehicle):
    arm = vehicle.arm
    results = {c: ws.study(arm, ws.WorkspaceSpec(c, samples=2**12), np.random.default_rng(3)) for c in ws.CASES}
    hover, yaw, vert = results["hover"], results["yaw"], results["yaw-vertical"]
    for w in results.values():
        assert w.points_m.shape == (4096, 3)
        assert np.all(w.points_m >= np.array(w.bbox_min_m) - 1e-12)
        assert np.all(w.points_m <= np.array(w.bbox_max_m) + 1e-12)
    # Same seed, same joint samples: the yaw cloud is the hover cloud turned about z.
    np.testing.assert_allclose(
        np.hypot(yaw.points_m[:, 0], yaw.points_m[:, 1]),
        np.hypot(hover.points_m[:, 0], hover.points_m[:, 1]),
        atol=1e-12,
    )
    np.testing.assert_allclose(yaw.points_m[:, 2], hover.points_m[:, 2], atol=1e-12)
    assert 0 < hover.volume_m3 < yaw.volume_m3 < vert.volume_m3
    # The vertical sweep adds at least the 1 m tall cylinder over the meridian's rho range, minus
    # the hover z-extent overlap: V >= pi rho_max^2 * 2 v is a loose lower bound.
    r_max = yaw.bbox_max_m[0]
    assert vert.volume_m3 > math.pi * r_max**2 * 1.0 * 0.95
    assert vert.bbox_max_m[2] - vert.bbox_min_m[2] == pytest.approx(yaw.bbox_max_m[2] - yaw.bbox_min_m[2] + 1.0)


def test_spec_validation():
    with pytest.raises(UsageError):
        ws.WorkspaceSpec("orbit")  # type: ignore[arg-type]
    with pytest.raises(UsageError):
        ws.WorkspaceSpec("hover", vertical_half_range_m=-1.0)


def test_cli_workspace_writes_files_and_json(tmp_path, vehicle):
    from click.testing import CliRunner

    from atdm_sitl.cli import main

    result = CliRunner().invoke(
        main, ["workspace", "--case", "yaw", "-o", str(tmp_path), "--json", "--samples", "2048", "--seed", "4"]
    )
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["points"] == 2048
    direct = ws.study(vehicle.arm, ws.WorkspaceSpec("yaw", samples=2048), np.random.default_rng(4))
    assert out["volume_m3"] == pytest.approx(direct.volume_m3)
    assert out["bbox_m"]["min"] == pytest.approx(list(direct.bbox_min_m))
    npz = np.load(tmp_path / "workspace_yaw.npz")
    np.testing.assert_allclose(npz["points_m"], direct.points_m)
    ply = (tmp_path / "workspace_yaw.ply").read_text().splitlines()
    assert ply[0] == "ply" and "element vertex 2048" in ply
    body = np.loadtxt(ply[ply.index("end_header") + 1 :])
    np.testing.assert_allclose(body, direct.points_m, atol=1e-6)
    assert (tmp_path / "workspace_yaw.png").read_bytes()[:4] == b"\x89PNG"

    text = CliRunner().invoke(main, ["workspace", "--case", "hover", "-o", str(tmp_path), "--samples", "1024"])
    assert text.exit_code == 0, text.stderr
    assert "volume_m3" in text.stdout and "1024 points" in text.stdout

    bad = CliRunner().invoke(main, ["workspace", "--case", "orbit", "-o", str(tmp_path)])
    assert bad.exit_code == 2
