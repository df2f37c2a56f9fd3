"""Estimation for the embedded autopilot: an error-state Kalman filter on IMU, magnetometer,
barometer and delayed GPS (:class:`Estimator`), and its parameters (:data:`PARAMS`)."""

from atdm_sitl.autopilot.estimation.estimator import Estimator
from atdm_sitl.autopilot.estimation.parameters import PARAMS

__all__ = ["PARAMS", "Estimator"]
