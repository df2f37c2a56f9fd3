"""The IMU: specific force and angular rate in body FRD, with white noise and drifting biases.

Defaults are the ADIS16448 figures the PX4 Gazebo IMU plugin ships (rotors_simulator
``gazebo_imu_plugin``): accel 0.004 m/s^2/sqrt(Hz) white, 0.006 m/s^3/sqrt(Hz) bias walk with a
300 s correlation time; gyro 3.394e-4 rad/s/sqrt(Hz) white, 3.8785e-5 rad/s^2/sqrt(Hz) bias walk
with 1000 s. The turn-on bias is zero by default (our choice: PX4's preflight checks then pass
without a calibration, and EKF2 still has to track the walking bias).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.cadence import PeriodicSensor
from atdm_sitl.sensors.noise import BlockNoise, white_sigma


@dataclass(frozen=True, slots=True)
class ImuConfig:
    """IMU rate and noise model. The IMU rate is also the HIL_SENSOR rate (PX4's clock tick)."""

    rate_hz: float = 250.0
    accel_noise_density_m_s2_rt_hz: float = 0.004
    accel_bias_random_walk_m_s3_rt_hz: float = 0.006
    accel_bias_correlation_time_s: float = 300.0
    accel_turn_on_bias_sigma_m_s2: float = 0.0
    gyro_noise_density_rad_s_rt_hz: float = 3.394e-4
    gyro_bias_random_walk_rad_s2_rt_hz: float = 3.8785e-5
    gyro_bias_correlation_time_s: float = 1000.0
    gyro_turn_on_bias_sigma_rad_s: float = 0.0


@dataclass(slots=True)  # not frozen: built every tick (see VehicleTruth)
class ImuSample:
    time_us: int
    accel_frd_m_s2: np.ndarray
    gyro_frd_rad_s: np.ndarray


class Imu(PeriodicSensor):
    """Reads ``truth.specific_force_frd_m_s2`` and ``truth.angular_velocity_frd_rad_s``."""

    def __init__(self, config: ImuConfig, rng: np.random.Generator) -> None:
        super().__init__(config.rate_hz)
        self.config = config
        dt = self.period_s
        # Channels 0-2 accel, 3-5 gyro: white noise + Gauss-Markov bias, pre-drawn per block.
        c = config
        self._noise = BlockNoise(
            rng,
            6,
            dt,
            white_sigma=[white_sigma(c.accel_noise_density_m_s2_rt_hz, dt)] * 3
            + [white_sigma(c.gyro_noise_density_rad_s_rt_hz, dt)] * 3,
            random_walk_density=[c.accel_bias_random_walk_m_s3_rt_hz] * 3 + [c.gyro_bias_random_walk_rad_s2_rt_hz] * 3,
            tau_s=[c.accel_bias_correlation_time_s] * 3 + [c.gyro_bias_correlation_time_s] * 3,
            initial_sigma=[c.accel_turn_on_bias_sigma_m_s2] * 3 + [c.gyro_turn_on_bias_sigma_rad_s] * 3,
        )

    def sample(self, truth: VehicleTruth) -> ImuSample | None:
        """A noisy sample when due at ``truth.time_us``, else None."""
        if not self._cadence.due(truth.time_us):
            return None
        noise = self._noise.next()
        return ImuSample(
            truth.time_us, truth.specific_force_frd_m_s2 + noise[:3], truth.angular_velocity_frd_rad_s + noise[3:]
        )
