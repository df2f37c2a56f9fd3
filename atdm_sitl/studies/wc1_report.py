"""What working condition 1 reports: the metrics of each arm's run, the JSON the CLI prints, the
time-series CSV and the plots. The runs themselves come from :mod:`.wc1`.
"""

from __future__ import annotations

import csv
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from atdm_sitl.studies.metrics import Metrics, metrics, relative_rms_error
from atdm_sitl.studies.report_files import ARM_COLORS, label_column, vector_columns, write_arm_csv

if TYPE_CHECKING:
    from atdm_sitl.studies.wc1 import ArmRun, GravityMode, SweepCase, Wc1Options


@dataclass(frozen=True, slots=True)
class ArmResult:
    """Metrics of one arm's disturbance (measured), the analytic model's, and their agreement."""

    variant: str
    force: Metrics
    torque: Metrics
    model_force: Metrics
    model_torque: Metrics
    #: RMS of |model - measured| over RMS of |measured|, in the metrics window.
    model_force_error: float
    model_torque_error: float
    reference_torque: Metrics  # the printed tau_dis
    reference_force_completed: Metrics  # printed F_dis (zero here) - m r_oc_ddot
    capstan_reaction_torque: Metrics  # the capstans' J_out psi_ddot (atdm), part of the torque
    coupling_error_max_rad: float
    tracking_error_max_rad: float


def summarize(run: ArmRun, gravity: GravityMode) -> ArmResult:
    w = run.window
    meas = run.measured(gravity).window(w)
    mod = run.model(gravity).window(w)
    ref = run.reference(gravity)
    return ArmResult(
        run.variant,
        metrics(meas.force_magnitude_n),
        metrics(meas.torque_magnitude_n_m),
        metrics(mod.force_magnitude_n),
        metrics(mod.torque_magnitude_n_m),
        relative_rms_error(mod.force_frd_n, meas.force_frd_n),
        relative_rms_error(mod.torque_frd_n_m, meas.torque_frd_n_m),
        metrics(np.linalg.norm(ref.torque_printed_frd_n_m[w], axis=1)),
        metrics(np.linalg.norm(ref.force_completed_frd_n[w], axis=1)),
        metrics(run.capstan_reaction_n_m()[w]),
        run.coupling_error_max_rad,
        run.tracking_error_max_rad,
    )


@dataclass(frozen=True, slots=True)
class Wc1Result:
    options: Wc1Options
    atdm: ArmResult
    serial: ArmResult
    force_ratio: Metrics  # ATDM / serial
    torque_ratio: Metrics
    assumptions: dict
    runs: tuple[ArmRun, ArmRun]

    def to_json(self) -> dict:
        """``{"atdm": {"force": {"mav", "rmsv"}, "torque": ..}, "serial": .., "ratio": .., "assumptions": ..}``."""
        arm = lambda r: {"force": r.force.as_dict(), "torque": r.torque.as_dict()}
        return {
            "atdm": arm(self.atdm),
            "serial": arm(self.serial),
            "ratio": {"force": self.force_ratio.as_dict(), "torque": self.torque_ratio.as_dict()},
            "assumptions": self.assumptions,
        }


@dataclass(frozen=True, slots=True)
class SweepRow:
    case: SweepCase
    atdm: ArmResult
    serial: ArmResult
    force_ratio: Metrics
    torque_ratio: Metrics


@dataclass(frozen=True, slots=True)
class SweepResult:
    rows: tuple[SweepRow, ...]
    assumptions: dict

    def to_json(self) -> dict:
        def arm(r: ArmResult) -> dict:
            return {
                "force": r.force.as_dict(),
                "torque": r.torque.as_dict(),
                "model_force_rel_rms_error": r.model_force_error,
                "model_torque_rel_rms_error": r.model_torque_error,
            }

        return {
            "cases": [
                {
                    **dataclasses.asdict(row.case),
                    "atdm": arm(row.atdm),
                    "serial": arm(row.serial),
                    "ratio": {"force": row.force_ratio.as_dict(), "torque": row.torque_ratio.as_dict()},
                }
                for row in self.rows
            ],
            "assumptions": self.assumptions,
        }


def write_outputs(result: Wc1Result, out_dir: Path) -> list[Path]:
    """Time-series CSV per arm (disturbance per the result's gravity mode) and two PNG plots."""
    out_dir.mkdir(parents=True, exist_ok=True)
    gravity = result.options.gravity
    paths = []
    for run in result.runs:
        meas, mod = run.measured(gravity), run.model(gravity)
        ref = run.reference(gravity)
        cmd_model = run.model(gravity, commanded=True)
        columns = [
            (vector_columns("F", "_measured_frd_n"), meas.force_frd_n),
            (vector_columns("tau", "_measured_frd_n_m"), meas.torque_frd_n_m),
            (vector_columns("F", "_model_frd_n"), mod.force_frd_n),
            (vector_columns("tau", "_model_frd_n_m"), mod.torque_frd_n_m),
            (vector_columns("F", "_model_commanded_frd_n"), cmd_model.force_frd_n),
            (vector_columns("tau", "_model_commanded_frd_n_m"), cmd_model.torque_frd_n_m),
            (vector_columns("F", "_reference_completed_frd_n"), ref.force_completed_frd_n),
            (vector_columns("tau", "_reference_printed_frd_n_m"), ref.torque_printed_frd_n_m),
            (["F_measured_abs_n"], meas.force_magnitude_n),
            (["tau_measured_abs_n_m"], meas.torque_magnitude_n_m),
        ]
        path = out_dir / f"wc1_{run.variant}.csv"
        paths.append(write_arm_csv(path, run.time_s, run.commanded.angles_rad, run.angles_rad, columns, run.window))
    paths.extend(_plots(result, out_dir))
    return paths


def _steady_limits(window: np.ndarray, *series: np.ndarray, floor_zero: bool = False) -> tuple[float, float]:
    """y limits that show the curves over the metrics window: the smooth start's transient (the arm
    settling onto its start pose, many times the steady disturbance) would otherwise set the scale.
    The room above the curves is for the legend and the clipping note."""
    values = np.concatenate([np.asarray(y)[window].ravel() for y in series])
    lo, hi = float(values.min()), float(values.max())
    span = max(hi - lo, 1e-9)
    return (0.0 if floor_zero else lo - 0.08 * span), hi + 0.3 * span


def _note_clipped(ax, window: np.ndarray, limits: tuple[float, float], *series: np.ndarray) -> None:
    """Say so where the transient outside the metrics goes past the axis (its farthest value)."""
    outside = np.concatenate([np.asarray(y)[~window].ravel() for y in series])
    beyond = outside[(outside > limits[1]) | (outside < limits[0])]
    if beyond.size:
        peak = beyond[np.argmax(np.abs(beyond))]
        ax.annotate(
            f"start transient to {peak:.3g} (clipped)",
            xy=(0.01, 0.97),
            xycoords="axes fraction",
            va="top",
            fontsize=7,
            color="0.35",
        )


#: The joints' line styles: th2 and th3 follow the same sinusoid, so th3 is drawn dashed over a wide th2.
_JOINT_STYLES = (
    {"lw": 1.0, "ls": "-"},
    {"lw": 3.2, "ls": "-", "alpha": 0.45},
    {"lw": 1.2, "ls": (0, (4, 2))},
    {"lw": 1.0, "ls": "-."},
)


def _plots(result: Wc1Result, out_dir: Path) -> list[Path]:
    from matplotlib.figure import Figure  # no pyplot: no global state, Agg canvas on savefig

    gravity = result.options.gravity
    fig = Figure(figsize=(11, 6.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    colors = ARM_COLORS
    model_colors = {"atdm": "navy", "serial": "darkred"}
    panels: list[list[tuple]] = [[], []]
    for run in result.runs:
        meas, mod = run.measured(gravity), run.model(gravity)
        for i, (y, ym) in enumerate(
            ((meas.force_magnitude_n, mod.force_magnitude_n), (meas.torque_magnitude_n_m, mod.torque_magnitude_n_m))
        ):
            ax = axes[i]
            # Measured on top and translucent, the model thin and dashed beneath: where they agree
            # (almost everywhere) both stay visible.
            ax.plot(
                run.time_s, y, color=colors[run.variant], lw=1.6, alpha=0.75, zorder=3, label=f"{run.variant} measured"
            )
            ax.plot(
                run.time_s,
                ym,
                color=model_colors[run.variant],
                lw=0.8,
                ls=(0, (3, 2)),
                zorder=2,
                label=f"{run.variant} model",
            )
            panels[i].append((run, y, ym))
    axes[0].set_ylabel("|F_dis| [N]")
    axes[1].set_ylabel("|tau_dis| [N m]")
    axes[1].set_xlabel("motion time [s] (shaded: rest and lead-in, outside the metrics)")
    for ax, curves in zip(axes, panels, strict=True):
        limits = _steady_limits(curves[0][0].window, *(c for _, y, ym in curves for c in (y, ym)), floor_zero=True)
        ax.set_ylim(*limits)
        _note_clipped(ax, curves[0][0].window, limits, *(y for _, y, _ in curves))
        ax.axvspan(result.runs[0].time_s[0], 0.0, color="0.9", zorder=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, ncols=2, loc="upper right")
    fig.suptitle(
        f"Working condition 1, UAV fixed: coupling disturbance (gravity: {gravity}); "
        f"ATDM/serial RMSV F {result.force_ratio.rmsv:.3f}, tau {result.torque_ratio.rmsv:.3f}"
    )
    p1 = out_dir / "wc1_disturbance.png"
    fig.savefig(p1, dpi=110)

    fig = Figure(figsize=(11, 8), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    for col, run in enumerate(result.runs):
        meas = run.measured(gravity)
        for a, name in enumerate("xyz"):
            axes[0, col].plot(run.time_s, meas.force_frd_n[:, a], lw=1, label=f"F{name}")
            axes[1, col].plot(run.time_s, meas.torque_frd_n_m[:, a], lw=1, label=f"tau{name}")
        for k in range(4):
            axes[2, col].plot(run.time_s, run.angles_rad[:, k], label=f"th{k + 1}", **_JOINT_STYLES[k])
        for row, data in ((0, meas.force_frd_n), (1, meas.torque_frd_n_m)):
            limits = _steady_limits(run.window, data)
            axes[row, col].set_ylim(*limits)
            _note_clipped(axes[row, col], run.window, limits, data)
        axes[2, col].set_ylim(*_steady_limits(np.ones(len(run.time_s), dtype=bool), run.angles_rad))
        ylabels = ("force FRD [N]", "torque FRD [N m]", "joint angle [rad]")
        label_column(axes, col, run.variant, ylabels, "motion time [s] (shaded: rest and lead-in)")
        for ax in axes[:, col]:
            ax.axvspan(run.time_s[0], 0.0, color="0.9", zorder=0)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, ncols=4, loc="upper right")
    p2 = out_dir / "wc1_components.png"
    fig.savefig(p2, dpi=100)
    return [p1, p2]


def write_sweep_csv(result: SweepResult, out_dir: Path) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "wc1_sweep.csv"
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "wrist_drive",
                "placement",
                "link_com",
                "gravity",
                "atdm_F_mav_n",
                "atdm_F_rmsv_n",
                "atdm_tau_mav_n_m",
                "atdm_tau_rmsv_n_m",
                "serial_F_mav_n",
                "serial_F_rmsv_n",
                "serial_tau_mav_n_m",
                "serial_tau_rmsv_n_m",
                "ratio_F_mav",
                "ratio_F_rmsv",
                "ratio_tau_mav",
                "ratio_tau_rmsv",
                "model_error_max",
            ]
        )
        for r in result.rows:
            c = r.case
            err = max(
                r.atdm.model_force_error,
                r.atdm.model_torque_error,
                r.serial.model_force_error,
                r.serial.model_torque_error,
            )
            w.writerow(
                [
                    c.wrist_drive,
                    c.placement,
                    c.link_com,
                    c.gravity,
                    *(
                        f"{x:.6g}"
                        for x in (
                            r.atdm.force.mav,
                            r.atdm.force.rmsv,
                            r.atdm.torque.mav,
                            r.atdm.torque.rmsv,
                            r.serial.force.mav,
                            r.serial.force.rmsv,
                            r.serial.torque.mav,
                            r.serial.torque.rmsv,
                            r.force_ratio.mav,
                            r.force_ratio.rmsv,
                            r.torque_ratio.mav,
                            r.torque_ratio.rmsv,
                            err,
                        )
                    ),
                ]
            )
    return path


__all__ = [
    "ArmResult",
    "SweepResult",
    "SweepRow",
    "Wc1Result",
    "summarize",
    "write_outputs",
    "write_sweep_csv",
]
