"""The magnetometer: the Earth's field at home from the World Magnetic Model, in body FRD, gauss.

The field comes from pygeomag's WMM2025 coefficients (valid 2025-2030) at the home position and a
fixed decimal year (default 2026.0: reproducible runs, not the wall clock). PX4 compares the measured
field with its own WMM tables and rejects more than 0.2 G of difference, so the model matters. The
field is evaluated once at home: across the few hundred metres the ATDM flies it changes by nT, far
below the noise. White noise and a slowly walking bias (our choice of magnitudes: 2 mG per sample,
small against the ~480 mG field and PX4's 0.2 G check) keep consecutive samples distinct.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pygeomag import GeoMag

from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.cadence import PeriodicSensor
from atdm_sitl.sensors.noise import BlockNoise
from atdm_sitl.vehicle.config import EnvironmentConfig

#: 1 gauss = 1e-4 T = 1e5 nT (WMM reports nT).
_NT_PER_GAUSS = 1e5


@dataclass(frozen=True, slots=True)
class MagConfig:
    rate_hz: float = 100.0
    noise_sigma_gauss: float = 0.002
    bias_random_walk_gauss_rt_s: float = 1e-4
    bias_correlation_time_s: float = 600.0
    decimal_year: float = 2026.0


@dataclass(slots=True)  # not frozen: built at 100 Hz (see VehicleTruth)
class MagSample:
    time_us: int
    field_frd_gauss: np.ndarray


def earth_field_ned_gauss(environment: EnvironmentConfig, decimal_year: float) -> np.ndarray:
    """The WMM main field (north, east, down) at the home position, in gauss."""
    result = GeoMag().calculate(
        glat=environment.home_lat_deg,
        glon=environment.home_lon_deg,
        alt=environment.home_alt_m / 1000.0,
        time=decimal_year,
    )
    return np.array([result.x, result.y, result.z]) / _NT_PER_GAUSS


class Magnetometer(PeriodicSensor):
    """Rotates the home field into the body: ``B_frd = R_ned_frd^T B_ned`` plus noise and bias."""

    def __init__(self, config: MagConfig, environment: EnvironmentConfig, rng: np.random.Generator) -> None:
        super().__init__(config.rate_hz)
        self.config = config
        self.field_ned_gauss = earth_field_ned_gauss(environment, config.decimal_year)
        self._field = self.field_ned_gauss.tolist()
        self._noise = BlockNoise(
            rng,
            3,
            self.period_s,
            white_sigma=config.noise_sigma_gauss,
            random_walk_density=config.bias_random_walk_gauss_rt_s,
            tau_s=config.bias_correlation_time_s,
        )

    def sample(self, truth: VehicleTruth) -> MagSample | None:
        if not self._cadence.due(truth.time_us):
            return None
        # B_frd = R^T B_ned with R = R(q) written out in scalars: building R through
        # VehicleTruth.rotation_ned_frd and a matmul is small-array numpy, dear at 100 Hz in a HIL tick.
        w, x, y, z = truth.quat_ned_frd.tolist()
        s = 2.0 / (w * w + x * x + y * y + z * z)
        bn, be, bd = self._field
        field = (
            np.array(
                [
                    (1 - s * (y * y + z * z)) * bn + s * (x * y + w * z) * be + s * (x * z - w * y) * bd,
                    s * (x * y - w * z) * bn + (1 - s * (x * x + z * z)) * be + s * (y * z + w * x) * bd,
                    s * (x * z + w * y) * bn + s * (y * z - w * x) * be + (1 - s * (x * x + y * y)) * bd,
                ]
            )
            + self._noise.next()
        )
        return MagSample(truth.time_us, field)
