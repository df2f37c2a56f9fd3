"""The GPS receiver: WGS-84 position and NED velocity, delayed, with a converging error.

Model (our choice of numbers, shaped like a u-blox M8/M9 start-up, which is what EKF2's GPS
preflight checks are tuned for):

- a start-up offset drawn once, N(0, (eph0 - eph_inf) / 2) per horizontal axis and
  N(0, (epv0 - epv_inf) / 2) vertically, that decays as exp(-t / tau); the reported accuracy
  eph/epv decays the same way from ``eph_initial_m`` (25 m) to ``eph_final_m`` (0.8 m), so a
  receiver that says 25 m is off by metres and one that says 0.8 m is not;
- a Gauss-Markov position random walk (horizontal 0.02 m/sqrt(s), vertical 0.03 m/sqrt(s), 60 s
  correlation: ~0.1-0.2 m of slow wander) plus white noise (0.03 / 0.05 m) so no two fixes are equal;
- white velocity noise of 0.05 m/s;
- the measurement of time t is delivered at t + ``delay_s`` (120 ms, inside the 100-200 ms of real
  receivers; EKF2_GPS_DELAY defaults to 110 ms).

"t" is the time since the first sample (receiver power-on). Positions are WGS-84: within
``LINEAR_GEODETIC_RADIUS_M`` of home the tangent-plane linearisation (``GeodeticFrame.linear``,
< 1 cm horizontally and < 2 cm vertically from the exact conversion there, far below the receiver's
modelled noise), beyond it pymap3d's exact ``ned2geodetic`` (accurate everywhere, but too dear per
call for every fix near home; bench/RESULTS.md).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.cadence import PeriodicSensor
from atdm_sitl.sensors.geodetic import GeodeticFrame
from atdm_sitl.sensors.noise import GaussMarkov

#: Horizontal distance from home (m) within which the GPS uses the linear geodetic conversion
#: (tests/test_sensors.py checks its agreement with pymap3d at this distance).
LINEAR_GEODETIC_RADIUS_M = 300.0


@dataclass(frozen=True, slots=True)
class GpsConfig:
    rate_hz: float = 10.0
    delay_s: float = 0.12
    eph_initial_m: float = 25.0
    eph_final_m: float = 0.8
    epv_initial_m: float = 40.0
    epv_final_m: float = 1.2
    convergence_time_constant_s: float = 4.0
    horizontal_random_walk_m_rt_s: float = 0.02
    vertical_random_walk_m_rt_s: float = 0.03
    random_walk_correlation_time_s: float = 60.0
    horizontal_noise_sigma_m: float = 0.03
    vertical_noise_sigma_m: float = 0.05
    velocity_noise_sigma_m_s: float = 0.05
    satellites_visible: int = 14
    fix_type: int = 3  # 3D fix


@dataclass(frozen=True, slots=True)
class GpsSample:
    """One fix. ``time_us`` is when it is delivered; ``measured_time_us`` when it was true."""

    time_us: int
    measured_time_us: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    velocity_ned_m_s: np.ndarray
    eph_m: float
    epv_m: float
    satellites_visible: int
    fix_type: int


class Gps(PeriodicSensor):
    def __init__(self, config: GpsConfig, geodetic: GeodeticFrame, rng: np.random.Generator) -> None:
        super().__init__(config.rate_hz)
        self.config = config
        self.geodetic = geodetic
        self.delay_us = int(round(config.delay_s * 1e6))
        self._rng = rng
        dt = self.period_s
        self._walk_h = GaussMarkov(
            rng, 2, config.horizontal_random_walk_m_rt_s, config.random_walk_correlation_time_s, dt
        )
        self._walk_v = GaussMarkov(
            rng, 1, config.vertical_random_walk_m_rt_s, config.random_walk_correlation_time_s, dt
        )
        self._offset0 = np.concatenate(
            [
                0.5 * (config.eph_initial_m - config.eph_final_m) * rng.standard_normal(2),
                0.5 * (config.epv_initial_m - config.epv_final_m) * rng.standard_normal(1),
            ]
        )
        self._start_us: int | None = None
        self._pending: deque[GpsSample] = deque()

    def _accuracy(self, t_s: float) -> tuple[float, float, float]:
        c = self.config
        decay = math.exp(-t_s / c.convergence_time_constant_s)
        return (
            c.eph_final_m + (c.eph_initial_m - c.eph_final_m) * decay,
            c.epv_final_m + (c.epv_initial_m - c.epv_final_m) * decay,
            decay,
        )

    def _measure(self, truth: VehicleTruth) -> GpsSample:
        c = self.config
        if self._start_us is None:
            self._start_us = truth.time_us
        eph, epv, decay = self._accuracy((truth.time_us - self._start_us) * 1e-6)
        noise = self._rng.standard_normal(8)
        error = self._offset0 * decay + np.concatenate([self._walk_h.step(), self._walk_v.step()])
        error = error + noise[:3] * np.array(
            [c.horizontal_noise_sigma_m, c.horizontal_noise_sigma_m, c.vertical_noise_sigma_m]
        )
        measured_ned = truth.position_ned_m + error
        near = math.hypot(measured_ned[0], measured_ned[1]) <= LINEAR_GEODETIC_RADIUS_M
        position = self.geodetic.linear(measured_ned) if near else self.geodetic.exact(measured_ned)
        velocity = truth.velocity_ned_m_s + c.velocity_noise_sigma_m_s * noise[3:6]
        # A receiver's accuracy estimate itself fluctuates; 2 % keeps eph/epv from repeating.
        eph_noise, epv_noise = noise[6:8].tolist()  # plain floats: numpy scalars reach the wire slowly
        eph *= 1.0 + 0.02 * eph_noise
        epv *= 1.0 + 0.02 * epv_noise
        return GpsSample(
            truth.time_us + self.delay_us,
            truth.time_us,
            position.lat_deg,
            position.lon_deg,
            position.alt_m,
            velocity,
            eph,
            epv,
            c.satellites_visible,
            c.fix_type,
        )

    def sample(self, truth: VehicleTruth) -> GpsSample | None:
        """Measures when due and returns the oldest fix whose delivery time has come (or None)."""
        if self._cadence.due(truth.time_us):
            self._pending.append(self._measure(truth))
        if self._pending and self._pending[0].time_us <= truth.time_us:
            fix = self._pending.popleft()
            # Deliver at the current tick: the tick grid need not hit delivery times exactly.
            return GpsSample(
                truth.time_us,
                fix.measured_time_us,
                fix.lat_deg,
                fix.lon_deg,
                fix.alt_m,
                fix.velocity_ned_m_s,
                fix.eph_m,
                fix.epv_m,
                fix.satellites_visible,
                fix.fix_type,
            )
        return None
