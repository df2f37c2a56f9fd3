"""A one-state Kalman filter for the offset of a secondary height source (PX4 EKF2 ``BiasEstimator``,
used there as ``_baro_b_est`` when the height reference is GNSS, and ``_gps_hgt_b_est`` the other
way round).

The main filter's height is tied to ONE reference (EKF2_HGT_REF). A second source that also measures
height (the barometer when GPS is the reference) has its own slowly wandering offset: weather, the
sensor's drift, and the error of the reference pressure taken at alignment. This filter estimates that
offset from ``measurement - filter_height`` and the secondary source is fused into the main filter
with the offset removed, so it sharpens the height at short time scales without pulling the long-term
level away from the reference.

Model: the offset is a random walk of spectral density ``process_nsd`` (m/s/sqrt(Hz); PX4's
``baro_bias_nsd`` = 0.13, a constant in PX4, giving a time constant of a few seconds against the
barometer's noise), its variance capped at the measurement's variance (PX4 ``setMaxStateNoise``) and
kept above 1e-8. An observation whose innovation exceeds ``gate_sigma`` standard deviations is
rejected (PX4's gate: 3). PX4 additionally raises the process noise 1000x while a long run of
innovations of one sign says the offset jumped; that detector is not implemented here (the simulated
sensors have no steps).

Pure arithmetic on floats; the caller decides when the estimator is active.
"""

from __future__ import annotations

import math

#: PX4 EKF2 common.h ``baro_bias_nsd`` / ``gps_hgt_bias_nsd`` (m/s/sqrt(Hz)).
PX4_HEIGHT_BIAS_NSD = 0.13
#: PX4 BiasEstimator's default innovation gate (standard deviations).
PX4_BIAS_GATE_SIGMA = 3.0
_MIN_VAR = 1e-8


class BiasEstimator:
    """See the module docstring. ``bias`` is in the units of the measurement (m here)."""

    def __init__(self, process_nsd: float = PX4_HEIGHT_BIAS_NSD, gate_sigma: float = PX4_BIAS_GATE_SIGMA) -> None:
        self.process_nsd = process_nsd
        self.gate_sigma = gate_sigma
        self.reset()

    def reset(self, bias: float = 0.0, variance: float = 0.0) -> None:
        """Start again at ``bias`` (e.g. when the estimator becomes active)."""
        self.bias = bias
        self.variance = max(variance, _MIN_VAR)
        self.last_test_ratio = 0.0

    def predict(self, dt_s: float, max_variance: float) -> None:
        """Random walk over ``dt_s``; the variance is capped at ``max_variance`` (the measurement's)."""
        self.variance = min(max(self.variance + self.process_nsd * self.process_nsd * dt_s, _MIN_VAR), max_variance)

    def fuse(self, bias_measurement: float, measurement_variance: float) -> bool:
        """Fuse one observation of the offset (``secondary - filter`` height, variance = the secondary's
        measurement variance plus the filter's height variance). Returns False if gated out."""
        innovation = bias_measurement - self.bias
        innovation_variance = self.variance + measurement_variance
        self.last_test_ratio = innovation * innovation / (self.gate_sigma * self.gate_sigma * innovation_variance)
        if not self.last_test_ratio <= 1.0 or not math.isfinite(innovation):
            return False
        gain = self.variance / innovation_variance
        self.bias += gain * innovation
        self.variance = max(self.variance * (1.0 - gain), _MIN_VAR)
        return True
