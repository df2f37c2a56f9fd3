"""What the studies' reports write the same way: one time-series CSV per arm (time, the joints'
commanded and measured angles, the study's own columns, the metrics-window flag) and the plots'
common parts (one colour per arm, the joint-angle panel)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

#: One colour per arm in every plot of a study.
ARM_COLORS = {"atdm": "tab:blue", "serial": "tab:red"}
JOINTS = 4


def write_arm_csv(
    path: Path,
    time_s: np.ndarray,
    commanded_rad: np.ndarray,
    angles_rad: np.ndarray,
    columns: Sequence[tuple[Sequence[str], np.ndarray]],
    window: np.ndarray,
) -> Path:
    """``time_s``, ``th<k>_cmd_rad``, ``th<k>_rad``, then each ``(names, values)`` of ``columns`` (one
    name per column of ``values``), then ``in_metrics_window``; one row per sample."""
    names = ["time_s"] + [f"th{k}_cmd_rad" for k in range(1, JOINTS + 1)] + [f"th{k}_rad" for k in range(1, JOINTS + 1)]
    for column_names, _ in columns:
        names += column_names
    names.append("in_metrics_window")
    data = np.column_stack(
        [time_s, commanded_rad, angles_rad, *(values for _, values in columns), window.astype(float)]
    )
    np.savetxt(path, data, fmt="%.9g", delimiter=",", header=",".join(names), comments="")
    return path


def vector_columns(prefix: str, suffix: str) -> list[str]:
    """``<prefix>x<suffix>``, ``<prefix>y<suffix>``, ``<prefix>z<suffix>``: a vector's CSV columns."""
    return [f"{prefix}{a}{suffix}" for a in "xyz"]


def label_column(axes, col: int, title: str, ylabels: Sequence[str], xlabel: str) -> None:
    """Title one arm's column of a components figure (a grid of axes, one row per quantity)."""
    axes[0, col].set_title(title)
    for row, ylabel in enumerate(ylabels):
        axes[row, col].set_ylabel(ylabel)
    axes[len(ylabels) - 1, col].set_xlabel(xlabel)
