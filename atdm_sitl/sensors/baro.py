"""The barometer: the International Standard Atmosphere at the vehicle's altitude, hPa and degC.

ISA troposphere (ICAO Doc 7488): T = T0 - L h, p = p0 (T / T0)^(g0 / (L R)) with T0 = 288.15 K,
L = 0.0065 K/m, p0 = 1013.25 hPa, g0 = 9.80665 m/s^2, R = 287.05287 J/(kg K); h is the geopotential
altitude, taken equal to the geometric MSL altitude (0.08 % apart at 500 m). Pressure altitude is the
ISA inverse of the *measured* pressure, as a real sensor reports it. At the Zurich home (488 m):
11.83 degC and 955.7 hPa.

Noise (our choice, typical of an MS5611/BMP388 at 50 Hz): 0.012 hPa white (about 10 cm) plus a slow
drift random walk of 2e-4 hPa/sqrt(s); temperature 0.02 degC white.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.cadence import PeriodicSensor
from atdm_sitl.sensors.noise import BlockNoise

ISA_T0_K = 288.15
ISA_LAPSE_K_M = 0.0065
ISA_P0_HPA = 1013.25
ISA_G0_M_S2 = 9.80665
ISA_R_J_KG_K = 287.05287
_EXPONENT = ISA_G0_M_S2 / (ISA_LAPSE_K_M * ISA_R_J_KG_K)  # 5.25588
_KELVIN_OFFSET = 273.15


def isa_temperature_degc(alt_m: float) -> float:
    return ISA_T0_K - ISA_LAPSE_K_M * alt_m - _KELVIN_OFFSET


def isa_pressure_hpa(alt_m: float) -> float:
    return ISA_P0_HPA * (1.0 - ISA_LAPSE_K_M * alt_m / ISA_T0_K) ** _EXPONENT


def isa_pressure_altitude_m(pressure_hpa: float) -> float:
    return ISA_T0_K / ISA_LAPSE_K_M * (1.0 - (pressure_hpa / ISA_P0_HPA) ** (1.0 / _EXPONENT))


@dataclass(frozen=True, slots=True)
class BaroConfig:
    rate_hz: float = 50.0
    pressure_noise_sigma_hpa: float = 0.012
    pressure_drift_random_walk_hpa_rt_s: float = 2e-4
    temperature_noise_sigma_degc: float = 0.02


@dataclass(slots=True)  # not frozen: built at 50 Hz (see VehicleTruth)
class BaroSample:
    time_us: int
    pressure_hpa: float
    temperature_degc: float
    pressure_altitude_m: float


class Barometer(PeriodicSensor):
    """Reads the altitude ``home_alt_m - truth.position_ned_m[2]``."""

    def __init__(self, config: BaroConfig, home_alt_m: float, rng: np.random.Generator) -> None:
        super().__init__(config.rate_hz)
        self.config = config
        self.home_alt_m = home_alt_m
        # Channel 0: pressure (white + drifting random walk), channel 1: temperature (white).
        self._noise = BlockNoise(
            rng,
            2,
            self.period_s,
            white_sigma=[config.pressure_noise_sigma_hpa, config.temperature_noise_sigma_degc],
            random_walk_density=[config.pressure_drift_random_walk_hpa_rt_s, 0.0],
        )

    def sample(self, truth: VehicleTruth) -> BaroSample | None:
        if not self._cadence.due(truth.time_us):
            return None
        alt_m = self.home_alt_m - float(truth.position_ned_m[2])
        d_pressure, d_temperature = self._noise.next().tolist()
        pressure = isa_pressure_hpa(alt_m) + d_pressure
        temperature = isa_temperature_degc(alt_m) + d_temperature
        return BaroSample(truth.time_us, pressure, temperature, isa_pressure_altitude_m(pressure))
