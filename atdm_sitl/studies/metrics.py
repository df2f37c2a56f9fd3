"""The comparison metrics of docs/model.md §8, applied to a magnitude series y (e.g. |F_dis(t)|)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Metrics:
    """MAV = mean(|y_i|) and RMSV = sqrt(mean(y_i^2)) over the samples of one run."""

    mav: float
    rmsv: float

    def ratio_to(self, other: Metrics) -> Metrics:
        """This run's metrics divided by ``other``'s (the paper reports ATDM / serial)."""
        return Metrics(_ratio(self.mav, other.mav), _ratio(self.rmsv, other.rmsv))

    def as_dict(self) -> dict[str, float]:
        return {"mav": self.mav, "rmsv": self.rmsv}


def _ratio(a: float, b: float) -> float:
    return a / b if b != 0 else float("inf") if a != 0 else float("nan")


def metrics(y: np.ndarray) -> Metrics:
    """MAV and RMSV of a 1-D series (vectors: pass their magnitudes)."""
    y = np.asarray(y, dtype=float)
    if y.ndim != 1 or y.size == 0:
        raise ValueError(f"metrics need a non-empty 1-D series, got shape {y.shape}")
    return Metrics(float(np.mean(np.abs(y))), float(np.sqrt(np.mean(y**2))))


def relative_rms_error(estimate: np.ndarray, truth: np.ndarray) -> float:
    """RMS of the vector error |estimate - truth| over RMS of |truth| (series n x 3, or n)."""
    e = np.asarray(estimate, dtype=float) - np.asarray(truth, dtype=float)
    t = np.asarray(truth, dtype=float)
    if e.ndim == 1:
        e, t = e[:, None], t[:, None]
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))) / np.sqrt(np.mean(np.sum(t**2, axis=1))))
