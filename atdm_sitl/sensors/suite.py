"""All sensors of the ATDM, sampled together once per simulation tick (the IMU period)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.baro import BaroConfig, Barometer, BaroSample
from atdm_sitl.sensors.geodetic import GeodeticFrame
from atdm_sitl.sensors.gps import Gps, GpsConfig, GpsSample
from atdm_sitl.sensors.imu import Imu, ImuConfig, ImuSample
from atdm_sitl.sensors.mag import MagConfig, Magnetometer, MagSample
from atdm_sitl.vehicle.config import EnvironmentConfig


@dataclass(frozen=True, slots=True)
class SensorsConfig:
    """Every sensor's configuration; the defaults are documented in each sensor's module."""

    imu: ImuConfig = field(default_factory=ImuConfig)
    mag: MagConfig = field(default_factory=MagConfig)
    baro: BaroConfig = field(default_factory=BaroConfig)
    gps: GpsConfig = field(default_factory=GpsConfig)


@dataclass(slots=True)  # not frozen: built every tick (see VehicleTruth)
class SensorFrame:
    """What the sensors produced at one tick; ``mag``/``baro``/``gps`` are None when not updated."""

    time_us: int
    imu: ImuSample
    mag: MagSample | None
    baro: BaroSample | None
    gps: GpsSample | None


class SensorSuite:
    """Owns the four sensors; each draws from its own child of the caller's Generator."""

    def __init__(self, config: SensorsConfig, environment: EnvironmentConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.geodetic = GeodeticFrame(environment)
        imu_rng, mag_rng, baro_rng, gps_rng = rng.spawn(4)
        self.imu = Imu(config.imu, imu_rng)
        self.mag = Magnetometer(config.mag, environment, mag_rng)
        self.baro = Barometer(config.baro, environment.home_alt_m, baro_rng)
        self.gps = Gps(config.gps, self.geodetic, gps_rng)

    @property
    def tick_us(self) -> int:
        """The simulation tick: one IMU period (HIL_SENSOR goes out once per tick)."""
        return self.imu.period_us

    def sample(self, truth: VehicleTruth) -> SensorFrame:
        """Sample every due sensor at ``truth.time_us``; must be called once per tick."""
        imu = self.imu.sample(truth)
        if imu is None:
            raise ValueError(
                f"SensorSuite.sample called off the IMU grid at t={truth.time_us} us (tick {self.tick_us} us)"
            )
        return SensorFrame(truth.time_us, imu, self.mag.sample(truth), self.baro.sample(truth), self.gps.sample(truth))
