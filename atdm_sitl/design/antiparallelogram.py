"""Antiparallelogram rolling joint: fit its elliptic centrode to a circle (docs/model.md §9).

Geometry (all lengths in millimetres, the design's unit). The ground link AC and the coupler BD have
length 2w; the crossed links AB and CD have length l. With A = (-w, h) and C = (w, h) the crossing
point P of AB and CD has PA + PC = l (the figure is symmetric, PC = PB), so P runs on the ellipse
with foci A and C

    x^2 / (l/2)^2 + (y - h)^2 / ((l/2)^2 - w^2) = 1,

the fixed centrode: the coupler rolls on it, P being the instantaneous centre of rotation. The
circle to match has radius r_c about the origin, and polar angles t are measured from +y
(x = r sin t, y = r cos t), so t = 0 is the ellipse's top vertex (0, h + b), b^2 = (l/2)^2 - w^2.

Polar radius. Substituting x, y into the ellipse gives the quadratic

    4 A r^2 - (8 h cos t / (l^2 - 4w^2)) r + (4 h^2 / (l^2 - 4w^2) - 1) = 0,
    A = cos^2 t / (l^2 - 4w^2) + sin^2 t / l^2,

    r_e(t) = [ h cos t / (l^2 - 4w^2) + sqrt( (h cos t / (l^2 - 4w^2))^2 - A (h^2 / (l^2 - 4w^2) - 1/4) ) ] / A.

The paper prints (docs/paper-inconsistencies.md §7) ``[h cos t +/- sqrt(h^2 cos^2 t - 4A(4h^2/(l^2-4w^2) - 1))] / (4A)``, which is not
dimensionally consistent (h^2 in mm^2 minus a term in 1/mm^2); we use the root of the stated
ellipse instead. Branch: the physical one is "+". With the origin inside the ellipse (|h| < b, as in
every fit here) the "-" root is negative, i.e. it is the point in direction t + pi; and the
four-bar's crossing point lies on the "+" root (tests construct the linkage and check both).

Fit. ``fit`` minimises ``integral_{-t_max}^{t_max} |r_e(t) - r_c| dt`` (the paper's criterion,
t_max = pi/4) over (h, l) with scipy's Nelder-Mead, subject to l > 2w and a real r_e on the whole arc
(infeasible points get an infinite cost). The start is the curvature match at the vertex: r_e(0) =
h + b = r_c and radius of curvature a^2 / b = r_c, i.e. b = (r_c + sqrt(r_c^2 - 4 w^2)) / 2, h = w^2 / b;
it needs r_c >= 2w. The integral is a trapezoid rule on 2001 points; the reported maximum error is
taken on 20001 points. ``objective="minimax"`` minimises the maximum error instead (for comparison:
it is the criterion a "max error below x" statement is about).

The rolling angle (rotation of the coupler relative to the ground link) maps onto t roughly as
t = theta / 2, like two equal circles rolling; :func:`crossing_point_mm` solves the linkage for a given
rolling angle so the arc covered by the rolling range [-pi/2, pi/2] can be reported exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy import optimize

from atdm_sitl.errors import UsageError

Objective = Literal["l1", "minimax"]
_FIT_POINTS = 2001
_REPORT_POINTS = 20001


def ellipse_polar_radius_mm(
    t_rad: float | np.ndarray, h_mm: float, l_mm: float, w_mm: float, branch: int = +1
) -> np.ndarray:
    """r_e(t): distance from the origin to the centrode ellipse in direction t (from +y); NaN if none."""
    t = np.asarray(t_rad, dtype=float)
    b2 = l_mm**2 - 4 * w_mm**2
    a = np.cos(t) ** 2 / b2 + np.sin(t) ** 2 / l_mm**2
    p = h_mm * np.cos(t) / b2
    with np.errstate(invalid="ignore"):
        root = np.sqrt(p * p - a * (h_mm**2 / b2 - 0.25))
    return (p + branch * root) / a


@dataclass(frozen=True, slots=True)
class FourBarPose:
    """Joint positions of the crossed four-bar (mm, in the circle's frame) and its crossing point."""

    a_mm: np.ndarray
    b_mm: np.ndarray
    c_mm: np.ndarray
    d_mm: np.ndarray
    p_mm: np.ndarray
    rolling_angle_rad: float


def _circle_intersections(c0: np.ndarray, r0: float, c1: np.ndarray, r1: float) -> tuple[np.ndarray, np.ndarray]:
    d = float(np.linalg.norm(c1 - c0))
    along = (r0**2 - r1**2 + d**2) / (2 * d)
    half = math.sqrt(max(r0**2 - along**2, 0.0))
    u = (c1 - c0) / d
    m = c0 + along * u
    n = np.array([-u[1], u[0]])
    return m + half * n, m - half * n


def four_bar_pose(alpha_rad: float, h_mm: float, l_mm: float, w_mm: float) -> FourBarPose:
    """Crossed four-bar with link AB at angle alpha (from +x) about the ground pivot A = (-w, h).

    D is the intersection of the circles |D - C| = l and |D - B| = 2w that is NOT the parallelogram
    solution D = B + (C - A). The rolling angle is the coupler's rotation relative to the ground link,
    zero in the symmetric pose (BD antiparallel to AC).
    """
    a, c = np.array([-w_mm, h_mm]), np.array([w_mm, h_mm])
    b = a + l_mm * np.array([math.cos(alpha_rad), math.sin(alpha_rad)])
    parallelogram = b + (c - a)
    d = max(_circle_intersections(c, l_mm, b, 2 * w_mm), key=lambda q: float(np.linalg.norm(q - parallelogram)))
    s = np.linalg.solve(np.column_stack([b - a, c - d]), c - a)
    p = a + s[0] * (b - a)
    bd = d - b
    rolling = math.atan2(bd[1], bd[0]) - math.pi
    rolling = (rolling + math.pi) % (2 * math.pi) - math.pi
    return FourBarPose(a, b, c, d, p, rolling)


def crossing_point_mm(rolling_angle_rad: float, h_mm: float, l_mm: float, w_mm: float) -> FourBarPose:
    """Solve the four-bar for a rolling angle in (-pi, pi) (the rolling angle grows with alpha)."""

    def residual(alpha: float) -> float:
        return four_bar_pose(alpha, h_mm, l_mm, w_mm).rolling_angle_rad - rolling_angle_rad

    eps = 1e-6  # alpha = 0 and pi are the folded (degenerate) poses
    alpha = optimize.brentq(residual, eps, math.pi - eps, xtol=1e-14)
    return four_bar_pose(alpha, h_mm, l_mm, w_mm)


@dataclass(frozen=True, slots=True)
class AntiparallelogramFit:
    """The fitted design and its error over the arc |t| <= arc_half_angle_rad."""

    circle_radius_mm: float
    half_width_mm: float
    objective: Objective
    h_mm: float
    l_mm: float
    arc_half_angle_rad: float
    max_error_mm: float
    mean_abs_error_mm: float
    t_rad: np.ndarray
    error_mm: np.ndarray
    #: polar angle t of the crossing point at the rolling limits -pi/2 and +pi/2
    arc_at_rolling_limits_rad: tuple[float, float]
    #: maximum error over the part of the arc the rolling range [-pi/2, pi/2] actually uses
    max_error_rolling_range_mm: float


def initial_guess(r_c_mm: float, w_mm: float) -> tuple[float, float]:
    """(h, l) matching the circle's radius and curvature at the ellipse vertex (module docstring)."""
    if not (r_c_mm > 0 and w_mm > 0):
        raise UsageError(f"circle radius and half-width must be positive, got rc = {r_c_mm:g}, w = {w_mm:g} mm")
    if r_c_mm < 2 * w_mm:
        raise UsageError(f"no elliptic arc fits: need rc >= 2 w, got rc = {r_c_mm:g} mm, w = {w_mm:g} mm")
    b = (r_c_mm + math.sqrt(r_c_mm**2 - 4 * w_mm**2)) / 2
    h = w_mm**2 / b
    return h, 2 * math.sqrt(b * b + w_mm * w_mm)


def fit(
    r_c_mm: float, w_mm: float, *, objective: Objective = "l1", arc_half_angle_rad: float = math.pi / 4
) -> AntiparallelogramFit:
    """Choose h and l so the centrode arc |t| < arc_half_angle best matches the circle r_c."""
    h0, l0 = initial_guess(r_c_mm, w_mm)
    t_fit = np.linspace(-arc_half_angle_rad, arc_half_angle_rad, _FIT_POINTS)

    def cost(x: np.ndarray) -> float:
        h, l = float(x[0]), float(x[1])
        if l <= 2 * w_mm:
            return math.inf
        err = ellipse_polar_radius_mm(t_fit, h, l, w_mm) - r_c_mm
        if not np.all(np.isfinite(err)):
            return math.inf
        if objective == "minimax":
            return float(np.abs(err).max())
        return float(np.trapezoid(np.abs(err), t_fit))

    res = optimize.minimize(
        cost, np.array([h0, l0]), method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-15, "maxiter": 20000}
    )
    h, l = float(res.x[0]), float(res.x[1])
    t = np.linspace(-arc_half_angle_rad, arc_half_angle_rad, _REPORT_POINTS)
    err = ellipse_polar_radius_mm(t, h, l, w_mm) - r_c_mm
    limits = tuple(float(math.atan2(*crossing_point_mm(s * math.pi / 2, h, l, w_mm).p_mm)) for s in (-1, 1))
    used = np.abs(t) <= max(abs(a) for a in limits)
    return AntiparallelogramFit(
        circle_radius_mm=r_c_mm,
        half_width_mm=w_mm,
        objective=objective,
        h_mm=h,
        l_mm=l,
        arc_half_angle_rad=arc_half_angle_rad,
        max_error_mm=float(np.abs(err).max()),
        mean_abs_error_mm=float(np.trapezoid(np.abs(err), t) / (2 * arc_half_angle_rad)),
        t_rad=t,
        error_mm=err,
        arc_at_rolling_limits_rad=(limits[0], limits[1]),
        max_error_rolling_range_mm=float(np.abs(err[used]).max()),
    )


def plot_error(fits: list[AntiparallelogramFit], path) -> None:
    """Write a PNG of r_e(t) - r_c for each fit (matplotlib, Agg backend: no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.add_subplot()
    for f in fits:
        ax.plot(
            np.degrees(f.t_rad),
            f.error_mm * 1e3,
            label=f"{f.objective}: h = {f.h_mm:.3f} mm, l = {f.l_mm:.3f} mm, max |e| = {f.max_error_mm:.4f} mm",
        )
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("polar angle t about the circle centre [deg]")
    ax.set_ylabel("r_e(t) - r_c [um]")
    f0 = fits[0]
    ax.set_title(f"Antiparallelogram centrode vs circle r_c = {f0.circle_radius_mm:g} mm, w = {f0.half_width_mm:g} mm")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.savefig(path, dpi=120)
