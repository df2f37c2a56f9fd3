"""Antiparallelogram centrode: the linkage traces the stated ellipse, the '+' branch, the fit, the CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from atdm_sitl.design import antiparallelogram as ap
from atdm_sitl.errors import UsageError

W = 12.0


@pytest.mark.parametrize(("h", "l"), [(3.46, 76.9), (0.0, 60.0), (-5.0, 90.0), (10.0, 40.0)])
def test_crossing_point_lies_on_the_ellipse_with_foci_at_the_ground_pivots(h, l):
    b2 = (l / 2) ** 2 - W**2
    for alpha in np.linspace(0.05, math.pi - 0.05, 41):
        pose = ap.four_bar_pose(alpha, h, l, W)
        # The linkage really is the crossed four-bar: AB = CD = l, AC = BD = 2w, not a parallelogram.
        assert np.linalg.norm(pose.b_mm - pose.a_mm) == pytest.approx(l)
        assert np.linalg.norm(pose.d_mm - pose.c_mm) == pytest.approx(l)
        assert np.linalg.norm(pose.d_mm - pose.b_mm) == pytest.approx(2 * W)
        assert np.linalg.norm((pose.d_mm - pose.c_mm) - (pose.b_mm - pose.a_mm)) > 1e-6
        x, y = pose.p_mm
        assert x**2 / (l / 2) ** 2 + (y - h) ** 2 / b2 == pytest.approx(1.0, abs=1e-9)
        assert np.linalg.norm(pose.p_mm - pose.a_mm) + np.linalg.norm(pose.p_mm - pose.c_mm) == pytest.approx(
            l, abs=1e-9
        )


def test_crossing_point_is_on_the_plus_branch():
    h, l = 3.46, 76.9
    for theta in np.linspace(-math.pi / 2, math.pi / 2, 25):
        pose = ap.crossing_point_mm(theta, h, l, W)
        assert pose.rolling_angle_rad == pytest.approx(theta, abs=1e-10)
        x, y = pose.p_mm
        t = math.atan2(x, y)
        assert float(ap.ellipse_polar_radius_mm(t, h, l, W, branch=+1)) == pytest.approx(math.hypot(x, y), abs=1e-9)
        # The other root is the opposite side of the ellipse (negative: origin inside the ellipse).
        assert float(ap.ellipse_polar_radius_mm(t, h, l, W, branch=-1)) < 0
        # Like two equal circles rolling, the contact point moves by about half the rolling angle.
        assert abs(abs(t) - abs(theta) / 2) < math.radians(1.0)


def test_polar_radius_scales_with_size_unlike_the_printed_formula():
    """Scaling every length by k must scale r_e by k; the paper's printed root does not (docs/paper-inconsistencies.md §7)."""

    def printed(t, h, l, w):
        b2 = l * l - 4 * w * w
        a = math.cos(t) ** 2 / b2 + math.sin(t) ** 2 / l**2
        return (h * math.cos(t) + math.sqrt(h**2 * math.cos(t) ** 2 - 4 * a * (4 * h**2 / b2 - 1))) / (4 * a)

    t, h, l = 0.3, 3.46, 76.9
    ours = float(ap.ellipse_polar_radius_mm(t, h, l, W))
    assert float(ap.ellipse_polar_radius_mm(t, 2 * h, 2 * l, 2 * W)) == pytest.approx(2 * ours, rel=1e-12)
    assert printed(t, 2 * h, 2 * l, 2 * W) != pytest.approx(2 * printed(t, h, l, W), rel=1e-3)


def test_fit_is_a_local_optimum_and_reports_its_error_honestly():
    f = ap.fit(40.0, W)
    assert f.l_mm > 2 * W and 0 < f.h_mm < 40.0
    t = np.linspace(-math.pi / 4, math.pi / 4, 4001)

    def l1(h, l):
        return np.trapezoid(np.abs(ap.ellipse_polar_radius_mm(t, h, l, W) - 40.0), t)

    best = l1(f.h_mm, f.l_mm)
    for dh, dl in [(0.02, 0), (-0.02, 0), (0, 0.02), (0, -0.02), (0.02, 0.02), (-0.02, -0.02)]:
        assert l1(f.h_mm + dh, f.l_mm + dl) > best
    h0, l0 = ap.initial_guess(40.0, W)
    assert best < l1(h0, l0)
    # The reported maximum is the maximum of the error curve, recomputed independently.
    err = ap.ellipse_polar_radius_mm(np.linspace(-math.pi / 4, math.pi / 4, 100001), f.h_mm, f.l_mm, W) - 40.0
    assert f.max_error_mm == pytest.approx(np.abs(err).max(), rel=1e-4)
    # Sub-0.1 mm everywhere (the paper claims < 0.05 mm; the L1 optimum lands near 0.056 mm).
    assert f.max_error_mm < 0.1


def test_minimax_fit_has_the_smaller_maximum_and_fits_scale():
    l1, mm = ap.fit(40.0, W), ap.fit(40.0, W, objective="minimax")
    assert mm.max_error_mm < l1.max_error_mm
    double = ap.fit(80.0, 2 * W)
    assert (double.h_mm, double.l_mm) == (pytest.approx(2 * l1.h_mm, rel=1e-5), pytest.approx(2 * l1.l_mm, rel=1e-5))
    assert double.max_error_mm == pytest.approx(2 * l1.max_error_mm, rel=1e-4)


def test_impossible_designs_are_usage_errors():
    with pytest.raises(UsageError, match="rc >= 2 w"):
        ap.fit(10.0, W)
    with pytest.raises(UsageError, match="positive"):
        ap.fit(40.0, -1.0)


def test_cli_antiparallelogram_json_and_png(tmp_path):
    from click.testing import CliRunner

    from atdm_sitl.cli import main

    result = CliRunner().invoke(
        main, ["design", "antiparallelogram", "--rc", "40", "--w", "12", "--json", "-o", str(tmp_path)]
    )
    assert result.exit_code == 0, result.stderr
    out = json.loads(result.stdout)
    f = ap.fit(40.0, W)
    assert (out["h_mm"], out["l_mm"], out["max_error_mm"]) == (
        pytest.approx(f.h_mm),
        pytest.approx(f.l_mm),
        pytest.approx(f.max_error_mm),
    )
    png = tmp_path / "antiparallelogram_error.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    bad = CliRunner().invoke(main, ["design", "antiparallelogram", "--rc", "5", "--w", "12", "-o", str(tmp_path)])
    assert bad.exit_code == 2 and "rc >= 2 w" in bad.stderr


def test_rolling_range_uses_slightly_less_than_the_fitted_arc():
    f = ap.fit(40.0, W)
    lo, hi = f.arc_at_rolling_limits_rad
    assert lo == pytest.approx(-hi)
    assert math.radians(40) < abs(hi) <= math.pi / 4
    used = np.abs(f.t_rad) <= abs(hi)
    assert f.max_error_rolling_range_mm == pytest.approx(np.abs(f.error_mm[used]).max())
    assert f.max_error_rolling_range_mm <= f.max_error_mm
