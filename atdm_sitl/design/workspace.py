"""Reachable workspace of the end-effector (docs/model.md §3.5, three cases).

Frame. Positions are in a frame H fixed to the hovering UAV's initial pose: body FLU (x forward,
y left, z up) with its origin at the UAV's COM. The end-effector point is the origin of MD-H frame 7,
mapped through the arm mount (``arm.mount_position_m`` and ``arm.mount_rotation()``, body FLU).

Cases.
* ``hover``: the UAV holds its pose; the arm's four angles range over their joint limits.
* ``yaw``: the UAV also yaws freely about its z axis (the full turn [-pi, pi]: a hovering multirotor
  can point anywhere, so this is not configurable).
* ``yaw-vertical``: free yaw plus a vertical displacement of the UAV in
  [-vertical_half_range_m, +vertical_half_range_m] (default 0.5 m, our choice; configurable).

Sampling. Joint angles come from a scrambled Sobol' sequence (scipy.stats.qmc) seeded from the
numpy Generator passed in; it fills joint space far more evenly than independent draws, which is
what the volume estimate needs. The sample count is rounded up to a power of two (Sobol' balance).
For the point cloud of the yaw cases each sample also draws a yaw angle (and a vertical offset)
uniformly from the same Generator.

Volume. The set is not convex (the convex hull of the hover set is about four times its volume),
so we use alpha shapes: a Delaunay triangulation of the samples keeping only simplices whose
circumradius is below ``alpha_m`` (the resolution: gaps narrower than about 2 alpha are filled,
concavities and holes wider than that are kept). It converges from below as samples increase.
* hover: 3-D alpha shape of the points; volume = sum of the kept tetrahedra.
* yaw: a free full-turn yaw makes the set a solid of revolution about the z axis, so we need only
  the meridian set M = {(rho, z)} of the hover samples (rho = sqrt(x^2 + y^2)): a 2-D alpha shape of
  those points, and each triangle revolved exactly (Pappus: 2 pi rho_centroid area).
* yaw-vertical: the meridian set swept along z by the vertical range. We cut M into columns of
  width ``column_m`` in rho; in each column the exact z-intervals of the kept triangles are widened
  by the vertical range and merged; volume = sum over columns of 2 pi rho width (merged length).
  With zero vertical range this reproduces the Pappus volume of the yaw case (a test checks it).
The 2-D meridian alpha shape is much denser than a 3-D one for the same samples, so the yaw cases
converge faster than the hover case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial import Delaunay
from scipy.stats import qmc

from atdm_sitl.arm.kinematics import coupling_matrix
from atdm_sitl.errors import UsageError
from atdm_sitl.vehicle.config import ArmConfig

Case = Literal["hover", "yaw", "yaw-vertical"]
CASES: tuple[Case, ...] = ("hover", "yaw", "yaw-vertical")


@dataclass(frozen=True, slots=True)
class WorkspaceSpec:
    """What to sample and how finely to measure it."""

    case: Case
    samples: int = 2**17
    vertical_half_range_m: float = 0.5
    alpha_m: float = 0.02
    column_m: float = 0.001

    def __post_init__(self) -> None:
        if self.case not in CASES:
            raise UsageError(f"workspace case must be one of {', '.join(CASES)}, got {self.case!r}")
        if self.samples < 16:
            raise UsageError(f"need at least 16 samples, got {self.samples}")
        if not self.vertical_half_range_m >= 0:
            raise UsageError(f"vertical half range must be >= 0 m, got {self.vertical_half_range_m}")
        if not (self.alpha_m > 0 and self.column_m > 0):
            raise UsageError("alpha_m and column_m must be positive")


@dataclass(frozen=True, slots=True)
class Workspace:
    """The sampled reachable set of one case (positions in frame H, see the module docstring)."""

    spec: WorkspaceSpec
    joint_angles_rad: np.ndarray = field(repr=False)
    #: hover positions of the samples (before any yaw or vertical offset), (n, 3)
    hover_points_m: np.ndarray = field(repr=False)
    #: the point cloud of the case, (n, 3)
    points_m: np.ndarray = field(repr=False)
    volume_m3: float
    bbox_min_m: tuple[float, float, float]
    bbox_max_m: tuple[float, float, float]
    method: str


# --------------------------------------------------------------------------------------------------
# Kinematics, vectorised over samples
# --------------------------------------------------------------------------------------------------


def end_effector_positions_m(arm: ArmConfig, th: np.ndarray) -> np.ndarray:
    """Frame-7 origins (n, 3) in the UAV body frame FLU for joint samples th (n, 4).

    The same MD-H chain as :func:`atdm_sitl.arm.kinematics.forward` (a test checks sample by
    sample), batched so a study of 10^5 samples takes a fraction of a second.
    """
    th = np.atleast_2d(np.asarray(th, dtype=float))
    n = th.shape[0]
    offsets = np.array([lk.theta_offset_rad for lk in arm.links])
    theta = th @ coupling_matrix(arm).T + offsets
    t = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    for i, lk in enumerate(arm.links):
        ca, sa = math.cos(lk.alpha_rad), math.sin(lk.alpha_rad)
        ct, st = np.cos(theta[:, i]), np.sin(theta[:, i])
        m = np.zeros((n, 4, 4))
        m[:, 0, 0], m[:, 0, 1], m[:, 0, 3] = ct, -st, lk.a_m
        m[:, 1, 0], m[:, 1, 1], m[:, 1, 2], m[:, 1, 3] = st * ca, ct * ca, -sa, -sa * lk.d_m
        m[:, 2, 0], m[:, 2, 1], m[:, 2, 2], m[:, 2, 3] = st * sa, ct * sa, ca, ca * lk.d_m
        m[:, 3, 3] = 1.0
        t = t @ m
    return t[:, :3, 3] @ arm.mount_rotation().T + np.asarray(arm.mount_position_m)


def sample_joint_angles(arm: ArmConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """Scrambled Sobol' samples (2^ceil(log2 n), 4) within the joint limits."""
    m = max(4, math.ceil(math.log2(n)))
    unit = qmc.Sobol(d=4, scramble=True, seed=rng).random_base2(m)
    lo, hi = np.array(arm.joints.lower_rad), np.array(arm.joints.upper_rad)
    return lo + unit * (hi - lo)


# --------------------------------------------------------------------------------------------------
# Alpha-shape volumes
# --------------------------------------------------------------------------------------------------


def alpha_shape_volume_3d_m3(points_m: np.ndarray, alpha_m: float) -> float:
    """Volume of the 3-D alpha shape: Delaunay tetrahedra with circumradius < alpha_m."""
    tri = Delaunay(points_m)
    x = points_m[tri.simplices]
    a, b, c = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 3] - x[:, 0]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))  # 6 x signed volume
    # Circumcentre offset from vertex 0: (|a|^2 b x c + |b|^2 c x a + |c|^2 a x b) / (2 det).
    num = (
        np.sum(a * a, 1)[:, None] * np.cross(b, c)
        + np.sum(b * b, 1)[:, None] * np.cross(c, a)
        + np.sum(c * c, 1)[:, None] * np.cross(a, b)
    )
    keep = np.linalg.norm(num, axis=1) < alpha_m * np.abs(2 * det)  # no division: flat tetrahedra drop out
    return float(np.abs(det[keep]).sum() / 6)


def alpha_shape_triangles_2d(points: np.ndarray, alpha_m: float) -> np.ndarray:
    """Triangles (k, 3, 2) of the 2-D alpha shape: Delaunay triangles with circumradius < alpha_m."""
    tri = Delaunay(points)
    x = points[tri.simplices]
    a, b, c = x[:, 1] - x[:, 0], x[:, 2] - x[:, 0], x[:, 2] - x[:, 1]
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]  # 2 x signed area
    # R = |a| |b| |c| / (4 area) = |a| |b| |c| / (2 |cross|).
    keep = np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1) * np.linalg.norm(c, axis=1) < alpha_m * 2 * np.abs(
        cross
    )
    return x[keep]


def revolved_volume_m3(triangles: np.ndarray) -> float:
    """Volume swept by (rho, z) triangles in a full turn about z (Pappus, exact per triangle)."""
    a, b = triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    area = np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]) / 2
    return float(np.sum(2 * math.pi * triangles[:, :, 0].mean(axis=1) * area))


def revolved_swept_volume_m3(triangles: np.ndarray, vertical_half_range_m: float, column_m: float) -> float:
    """Volume of (union of triangles, each swept along z by +/- v) revolved about z (module docstring).

    Midpoint rule over rho columns of width ``column_m``; per column the exact z-intervals of the
    triangles (widened by v) are merged so overlaps are counted once.
    """
    rho = triangles[:, :, 0]
    j_lo = np.ceil(rho.min(axis=1) / column_m - 0.5).astype(np.int64)
    j_hi = np.floor(rho.max(axis=1) / column_m - 0.5).astype(np.int64)
    count = np.maximum(j_hi - j_lo + 1, 0)
    tri_idx = np.repeat(np.arange(len(triangles)), count)
    if tri_idx.size == 0:
        return 0.0
    start = np.cumsum(count) - count
    col = j_lo[tri_idx] + (np.arange(tri_idx.size) - start[tri_idx])
    r = (col + 0.5) * column_m
    # z-interval of the vertical line rho = r in each triangle: intersect it with the three edges.
    t = triangles[tri_idx]
    z_min = np.full(r.shape, np.inf)
    z_max = np.full(r.shape, -np.inf)
    for i, k in ((0, 1), (1, 2), (2, 0)):
        r0, z0, r1, z1 = t[:, i, 0], t[:, i, 1], t[:, k, 0], t[:, k, 1]
        lo, hi = np.minimum(r0, r1), np.maximum(r0, r1)
        hit = (r >= lo) & (r <= hi) & (hi > lo)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(hit, z0 + (z1 - z0) * (r - r0) / (r1 - r0), np.nan)
        z_min = np.where(hit, np.minimum(z_min, z), z_min)
        z_max = np.where(hit, np.maximum(z_max, z), z_max)
    ok = np.isfinite(z_min) & np.isfinite(z_max)
    col, r, z_min, z_max = col[ok], r[ok], z_min[ok] - vertical_half_range_m, z_max[ok] + vertical_half_range_m
    # Merge intervals per column in one pass: shift each column's z by col * span so columns never
    # overlap, sort by start, and count only what extends past the running maximum end.
    span = (z_max.max() - z_min.min()) + 1.0
    s, e = z_min + col * span, z_max + col * span
    order = np.argsort(s, kind="stable")
    s, e, r = s[order], e[order], r[order]
    prev_end = np.concatenate([[-np.inf], np.maximum.accumulate(e)[:-1]])
    covered = np.maximum(0.0, e - np.maximum(s, prev_end))
    return float(np.sum(2 * math.pi * r * column_m * covered))


# --------------------------------------------------------------------------------------------------
# The study
# --------------------------------------------------------------------------------------------------


def study(arm: ArmConfig, spec: WorkspaceSpec, rng: np.random.Generator) -> Workspace:
    """Sample the case, build its point cloud, and measure its volume and bounding box."""
    th = sample_joint_angles(arm, spec.samples, rng)
    hover = end_effector_positions_m(arm, th)
    n = len(hover)
    if spec.case == "hover":
        volume = alpha_shape_volume_3d_m3(hover, spec.alpha_m)
        return Workspace(
            spec,
            th,
            hover,
            hover,
            volume,
            tuple(hover.min(0)),
            tuple(hover.max(0)),
            f"3-D alpha shape, alpha = {spec.alpha_m:g} m, {n} Sobol' samples",
        )

    psi = rng.uniform(-math.pi, math.pi, n)
    c, s = np.cos(psi), np.sin(psi)
    points = np.column_stack([c * hover[:, 0] - s * hover[:, 1], s * hover[:, 0] + c * hover[:, 1], hover[:, 2]])
    v = spec.vertical_half_range_m if spec.case == "yaw-vertical" else 0.0
    if v > 0:
        points[:, 2] += rng.uniform(-v, v, n)
    meridian = np.column_stack([np.hypot(hover[:, 0], hover[:, 1]), hover[:, 2]])
    triangles = alpha_shape_triangles_2d(meridian, spec.alpha_m)
    if v > 0:
        volume = revolved_swept_volume_m3(triangles, v, spec.column_m)
        method = (
            f"meridian 2-D alpha shape (alpha = {spec.alpha_m:g} m) swept +/- {v:g} m along z and "
            f"revolved, rho columns of {spec.column_m:g} m, {n} Sobol' samples"
        )
    else:
        volume = revolved_volume_m3(triangles)
        method = f"meridian 2-D alpha shape (alpha = {spec.alpha_m:g} m) revolved (Pappus), {n} Sobol' samples"
    # Exact bounding box of the revolved (and swept) set of the samples, not of the random cloud.
    r_max = float(meridian[:, 0].max())
    bbox_min = (-r_max, -r_max, float(hover[:, 2].min()) - v)
    bbox_max = (r_max, r_max, float(hover[:, 2].max()) + v)
    return Workspace(spec, th, hover, points, volume, bbox_min, bbox_max, method)


# --------------------------------------------------------------------------------------------------
# Output files
# --------------------------------------------------------------------------------------------------


def write_npz(ws: Workspace, path: Path) -> None:
    np.savez_compressed(
        path,
        points_m=ws.points_m,
        hover_points_m=ws.hover_points_m,
        joint_angles_rad=ws.joint_angles_rad,
        volume_m3=ws.volume_m3,
        bbox_min_m=np.array(ws.bbox_min_m),
        bbox_max_m=np.array(ws.bbox_max_m),
    )


def write_ply(points_m: np.ndarray, path: Path, comment: str) -> None:
    """ASCII PLY point cloud (x, y, z in metres, frame H)."""
    header = (
        "ply\nformat ascii 1.0\n"
        f"comment {comment}\n"
        f"element vertex {len(points_m)}\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    with open(path, "w", encoding="ascii") as f:
        f.write(header)
        np.savetxt(f, points_m, fmt="%.6f")


def plot(ws: Workspace, path: Path, rng: np.random.Generator, max_points: int = 40000) -> None:
    """PNG: side (x-z), front (y-z) and top (x-y) views of the cloud (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    pts = ws.points_m
    if len(pts) > max_points:
        pts = pts[rng.choice(len(pts), max_points, replace=False)]
    fig = Figure(figsize=(13, 4.6), layout="constrained")
    views = (
        ("x forward [m]", 0, "z up [m]", 2, "side"),
        ("y left [m]", 1, "z up [m]", 2, "front"),
        ("x forward [m]", 0, "y left [m]", 1, "top"),
    )
    for k, (xl, i, yl, j, name) in enumerate(views):
        ax = fig.add_subplot(1, 3, k + 1)
        ax.scatter(pts[:, i], pts[:, j], s=0.2, alpha=0.25, color="tab:blue", rasterized=True)
        ax.plot([0], [0], "k+", ms=10)  # the UAV COM
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_title(f"{name} view")
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
    fig.suptitle(
        f"ATDM end-effector workspace, case {ws.spec.case}: {len(ws.points_m)} points, "
        f"volume {ws.volume_m3:.4f} m^3 (frame H: hover pose, FLU, + = UAV COM)"
    )
    fig.savefig(path, dpi=110)
