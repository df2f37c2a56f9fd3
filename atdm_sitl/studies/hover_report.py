"""The hover study's numbers (:mod:`atdm_sitl.studies.hover`): deviations, MAV/RMSV, the instability
criterion, and the CSV and PNG files; pure functions of the samples one session took.

**Deviations** (TRUE state, the plant's ground truth at the IMU site, NED/FRD, every 4 ms tick):

- position: ``p(t) - p_hover`` with ``p_hover`` the mean true position over the settle window
  (where the controller actually holds the vehicle with the arm at rest; independent of the flight
  stack's estimator frame). Metrics on ``|p(t) - p_hover|``.
- attitude: the rotation ``R_settled^T R(t)`` with ``R_settled`` the mean attitude of the settle
  window (chordal L2 mean); its rotation angle (rad) is the attitude deviation the metrics use; its
  ZYX roll/pitch/yaw are in the CSV and the plots.

MAV and RMSV (:mod:`atdm_sitl.studies.metrics`) are taken over motion time [0, duration_s), i.e. whole
periods of the pure sinusoid after the smooth start.

**Instability** (documented criterion, our choice): the metrics window is cut into segments of the
longest swinging period T (10 s in both conditions), so that every segment sees the same excitation.
An arm is flagged unstable if the vehicle diverged (|position deviation| > ``DIVERGED_M`` or attitude
deviation > ``DIVERGED_DEG``, which also ends the motion) or, in a window of two periods or more
(``Stability.growth_assessed``; shorter windows are checked for divergence only), if the RMS of the last segment exceeds
``GROWTH_FACTOR`` x the first segment's RMS plus a floor (``POSITION_FLOOR_M``, ``ATTITUDE_FLOOR_RAD``)
for the position deviation or for the **tilt** deviation (roll and pitch, not heading), each RMS
taken about its segment's mean: the growth of the *oscillation* the arm excites. A slow drift of the
hover point (PX4 was seen climbing ~0.3 m over 30 s after its take-off, both arms alike) moves the
segment means, not the oscillation; it stays in the metrics and is reported as ``position_drift_m``. A slow steady heading drift (seen with the
embedded autopilot: a linear ramp of a few degrees over 30 s, larger with the ATDM arm) is a
heading-hold matter, not a growing response to the arm: it is reported as ``heading_drift_deg_s``
(slope of the yaw deviation over the window) and stays in the attitude metrics, but does not set the
flag. The exponential growth rates fitted to the segments' RMS (log-linear) are reported beside it.
Why whole periods: the two halves of one period are not the same excitation (the arm passes through
other poses), and stable embedded-autopilot hovers under wc3 measured a second-half position RMS
1.3-2.1x the first half's, which the growth test would read as growth.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from atdm_sitl.studies import motions
from atdm_sitl.studies.metrics import Metrics, metrics
from atdm_sitl.studies.report_files import ARM_COLORS, label_column, vector_columns, write_arm_csv

if TYPE_CHECKING:
    from atdm_sitl.studies.hover import HoverOptions

#: Instability criterion (see the module docstring). 1.5x: a bounded periodic response repeats its
#: RMS from period to period to a few per cent; half again is growth, not noise.
GROWTH_FACTOR = 1.5
POSITION_FLOOR_M = 0.02
ATTITUDE_FLOOR_RAD = math.radians(0.5)
#: Beyond these the vehicle has left any hover: the motion stops and the arm is flagged.
DIVERGED_M = 5.0
DIVERGED_DEG = 60.0


@dataclass(frozen=True, slots=True)
class HoverRun:
    """One arm's hover session: samples of the motion phase (incl. the smooth start, t < 0)."""

    arm: str
    time_s: np.ndarray  # motion time
    window: np.ndarray  # the metrics window, t in [0, duration)
    position_ned_m: np.ndarray  # (n, 3) truth
    hover_position_ned_m: np.ndarray  # mean of the settle window
    position_deviation_ned_m: np.ndarray
    attitude_deviation_rad: np.ndarray  # rotation angle of R_settled^T R
    attitude_deviation_rpy_rad: np.ndarray  # (n, 3) ZYX roll, pitch, yaw of R_settled^T R
    tilt_deviation_rad: np.ndarray  # angle between the settled and the current body z axes
    commanded_angles_rad: np.ndarray
    angles_rad: np.ndarray
    diverged: bool
    session: dict  # summary figures of the session (JSON-ready)
    recording: Path | None

    @property
    def position_deviation_m(self) -> np.ndarray:
        return np.linalg.norm(self.position_deviation_ned_m, axis=1)


# ---- metrics and stability ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Stability:
    """The growth check of one arm (module docstring)."""

    unstable: bool
    diverged: bool
    #: Whether the window held the two whole periods the growth test needs (else divergence only).
    growth_assessed: bool
    segment_s: float
    #: RMS of the oscillation about each segment's mean (position: the NED vector; tilt: roll, pitch).
    position_rms_first_m: float
    position_rms_last_m: float
    tilt_rms_first_rad: float
    tilt_rms_last_rad: float
    position_growth_rate_1_s: float  # fitted exponential rate of the segments' RMS; nan with < 2 segments
    tilt_growth_rate_1_s: float
    heading_drift_deg_s: float  # slope of the yaw deviation over the metrics window
    position_drift_m: float  # |mean deviation of the last segment - that of the first|

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def stability(run: HoverRun, motion: motions.ArmMotion, duration_s: float) -> Stability:
    period = max(p for a, p in zip(motion.amplitudes_rad, motion.periods_s) if a != 0)
    assessed = duration_s >= 2 * period - 1e-9
    segment = period if assessed else duration_s
    n_seg = max(1, int(math.floor(duration_s / segment + 1e-9)))
    t = run.time_s

    sels = [(t >= k * segment) & (t < (k + 1) * segment) & run.window for k in range(n_seg)]

    def seg_rms(y: np.ndarray) -> np.ndarray:
        """RMS of |y - segment mean| per segment (y: n x k): the oscillation, not the offset or drift."""
        return np.array(
            [
                float(np.sqrt(np.mean(np.sum((y[sel] - y[sel].mean(axis=0)) ** 2, axis=1)))) if sel.any() else math.nan
                for sel in sels
            ]
        )

    def rate(rms: np.ndarray) -> float:
        ok = np.isfinite(rms) & (rms > 0)
        if ok.sum() < 2:
            return math.nan
        centres = (np.arange(n_seg) + 0.5) * segment
        return float(np.polyfit(centres[ok], np.log(rms[ok]), 1)[0])

    p, a = seg_rms(run.position_deviation_ned_m), seg_rms(run.attitude_deviation_rpy_rad[:, :2])
    drift_m = (
        float(
            np.linalg.norm(
                run.position_deviation_ned_m[sels[-1]].mean(axis=0) - run.position_deviation_ned_m[sels[0]].mean(axis=0)
            )
        )
        if sels[0].any() and sels[-1].any()
        else math.nan
    )
    if not assessed:
        growing = False  # fewer than two whole periods: no two segments of the same excitation
    else:
        growing = bool(
            p[-1] > GROWTH_FACTOR * p[0] + POSITION_FLOOR_M or a[-1] > GROWTH_FACTOR * a[0] + ATTITUDE_FLOOR_RAD
        )
    w = run.window
    drift = float(np.polyfit(t[w], np.degrees(run.attitude_deviation_rpy_rad[w, 2]), 1)[0]) if w.sum() > 1 else math.nan
    return Stability(
        growing or run.diverged,
        run.diverged,
        assessed,
        segment,
        float(p[0]),
        float(p[-1]),
        float(a[0]),
        float(a[-1]),
        rate(p),
        rate(a),
        drift,
        drift_m,
    )


@dataclass(frozen=True, slots=True)
class ArmHoverResult:
    arm: str
    position: Metrics  # of |p - p_hover| (m)
    attitude: Metrics  # of the rotation angle of R_settled^T R (rad)
    position_max_m: float
    attitude_max_rad: float
    stability: Stability
    #: The attitude deviation split: tilt (roll/pitch: angle between the body z axes) and heading
    #: (|yaw| of R_settled^T R). The heading part carries the flight stack's heading hold and drift.
    tilt: Metrics
    heading: Metrics


@dataclass(frozen=True, slots=True)
class HoverResult:
    options: HoverOptions
    atdm: ArmHoverResult
    serial: ArmHoverResult
    position_ratio: Metrics  # ATDM / serial
    attitude_ratio: Metrics
    tilt_ratio: Metrics
    heading_ratio: Metrics
    assumptions: dict
    runs: tuple[HoverRun, HoverRun]

    def to_json(self) -> dict:
        """``{"atdm": {"position": {"mav", "rmsv"}, "attitude": ..}, "serial": .., "ratio": ..,
        "assumptions": .., "instability": {"atdm": bool, "serial": bool, "criterion": str, "details": ..},
        "sessions": {arm: ..}}``."""
        arm = lambda r: {
            "position": r.position.as_dict(),
            "attitude": r.attitude.as_dict(),
            "tilt": r.tilt.as_dict(),
            "heading": r.heading.as_dict(),
            "position_max_m": r.position_max_m,
            "attitude_max_rad": r.attitude_max_rad,
        }
        return {
            "condition": self.options.condition,
            "atdm": arm(self.atdm),
            "serial": arm(self.serial),
            "ratio": {
                "position": self.position_ratio.as_dict(),
                "attitude": self.attitude_ratio.as_dict(),
                "tilt": self.tilt_ratio.as_dict(),
                "heading": self.heading_ratio.as_dict(),
            },
            "assumptions": self.assumptions,
            "instability": {
                "atdm": self.atdm.stability.unstable,
                "serial": self.serial.stability.unstable,
                "criterion": self.assumptions["instability"],
                "details": {r.arm: r.stability.as_dict() for r in (self.atdm, self.serial)},
            },
            "sessions": {
                r.arm: {**r.session, "recording": str(r.recording) if r.recording else None} for r in self.runs
            },
        }


def summarize(run: HoverRun, motion: motions.ArmMotion, duration_s: float) -> ArmHoverResult:
    w = run.window
    pos, att = run.position_deviation_m[w], run.attitude_deviation_rad[w]
    return ArmHoverResult(
        run.arm,
        metrics(pos),
        metrics(att),
        float(pos.max()),
        float(att.max()),
        stability(run, motion, duration_s),
        metrics(run.tilt_deviation_rad[w]),
        metrics(np.abs(run.attitude_deviation_rpy_rad[w, 2])),
    )


def assumptions(options: HoverOptions, motion: motions.ArmMotion) -> dict:
    """Every choice behind the numbers (JSON-ready)."""
    return {
        "condition": options.condition,
        "autopilot": options.autopilot,
        "hover_altitude_m": options.altitude_m,
        "pose_s": options.pose_s,
        "settle_s": options.settle_s,
        "duration_s": options.duration_s,
        "metrics_window": f"motion time [0, {options.duration_s:g}) s of the pure sinusoid, after the smooth start "
        f"({-motion.start_time_s:g} s: rest at the start pose, then a C2 lead-in)",
        "position_deviation": "|p_true(t) - p_hover|, p_hover = mean true position (IMU site, NED) over the settle "
        "window with the arm at rest at the motion's start pose",
        "attitude_deviation": "rotation angle of R_settled^T R_true(t) (rad), R_settled = chordal mean attitude of "
        "the settle window; per-axis ZYX roll/pitch/yaw in the CSV; split into 'tilt' (angle "
        "between the settled and current body z axes) and 'heading' (|yaw| of R_settled^T R), "
        "the latter carrying the flight stack's heading hold and drift",
        "instability": f"diverged (|dp| > {DIVERGED_M:g} m or attitude > {DIVERGED_DEG:g} deg), or, in a window of "
        f"two longest periods or more (growth_assessed), the RMS over the last period > "
        f"{GROWTH_FACTOR:g} x the first period's RMS + {POSITION_FLOOR_M:g} m for the position, or "
        f"+ {math.degrees(ATTITUDE_FLOOR_RAD):g} deg for the tilt (roll/pitch), each RMS about its "
        f"period's mean (the oscillation; slow drifts are reported as position_drift_m and "
        f"heading_drift_deg_s, not flagged)",
        "sensors": "default models; GPS without random walk, start-up error at its final value",
        "arm_motion": "moved on the plant side (servo targets from atdm_sitl.studies.motions every 4 ms tick); "
        "the flight stack is not told",
        "motion": {
            "name": motion.name,
            "independent_amplitudes_rad": list(motion.amplitudes_rad),
            "physical_amplitudes_rad": list(motion.physical_amplitudes_rad()),
            "periods_s": list(motion.periods_s),
            "start_angles_rad": motion.start_angles_rad().tolist(),
        },
    }


# ---- files -------------------------------------------------------------------------------------------


def write_outputs(result: HoverResult, out_dir: Path) -> list[Path]:
    """``<wc>_<arm>.csv`` per arm, ``<wc>_deviation.png`` and ``<wc>_components.png``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    wc = result.options.condition
    paths = []
    for run in result.runs:
        columns = [
            (vector_columns("p", "_ned_m"), run.position_ned_m),
            (vector_columns("dp", "_ned_m"), run.position_deviation_ned_m),
            (["dp_abs_m"], run.position_deviation_m),
            (["droll_rad", "dpitch_rad", "dyaw_rad"], run.attitude_deviation_rpy_rad),
            (["dattitude_rad"], run.attitude_deviation_rad),
            (["dtilt_rad"], run.tilt_deviation_rad),
        ]
        path = out_dir / f"{wc}_{run.arm}.csv"
        paths.append(write_arm_csv(path, run.time_s, run.commanded_angles_rad, run.angles_rad, columns, run.window))
    paths.extend(_plots(result, out_dir))
    return paths


def _plots(result: HoverResult, out_dir: Path) -> list[Path]:
    from matplotlib.figure import Figure  # no pyplot: no global state, Agg canvas on savefig

    wc = result.options.condition
    colors = ARM_COLORS
    fig = Figure(figsize=(11, 6.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for run in result.runs:
        axes[0].plot(run.time_s, 100 * run.position_deviation_m, color=colors[run.arm], lw=1.1, label=run.arm)
        axes[1].plot(run.time_s, np.degrees(run.attitude_deviation_rad), color=colors[run.arm], lw=1.1, label=run.arm)
    axes[0].set_ylabel("|position deviation| [cm]")
    axes[1].set_ylabel("attitude deviation [deg]")
    axes[1].set_xlabel("motion time [s] (shaded: smooth start, outside the metrics)")
    for ax in axes:
        ax.axvspan(result.runs[0].time_s[0], 0.0, color="0.9")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(
        f"Working condition {wc[-1]}, hovering ({result.options.autopilot} autopilot): ATDM/serial RMSV "
        f"position {result.position_ratio.rmsv:.3f}, attitude {result.attitude_ratio.rmsv:.3f}"
    )
    p1 = out_dir / f"{wc}_deviation.png"
    fig.savefig(p1, dpi=110)

    fig = Figure(figsize=(11, 8), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    for col, run in enumerate(result.runs):
        for a, name in enumerate(("north", "east", "down")):
            axes[0, col].plot(run.time_s, 100 * run.position_deviation_ned_m[:, a], lw=1, label=name)
        for a, name in enumerate(("roll", "pitch", "yaw")):
            axes[1, col].plot(run.time_s, np.degrees(run.attitude_deviation_rpy_rad[:, a]), lw=1, label=name)
        for k in range(4):
            axes[2, col].plot(run.time_s, run.angles_rad[:, k], lw=1, label=f"th{k + 1}")
        ylabels = ("position deviation NED [cm]", "attitude deviation [deg]", "joint angle [rad]")
        label_column(axes, col, run.arm, ylabels, "motion time [s]")
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, ncols=4)
    p2 = out_dir / f"{wc}_components.png"
    fig.savefig(p2, dpi=100)
    return [p1, p2]
