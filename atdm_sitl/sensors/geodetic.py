"""WGS-84 positions of the vehicle from its NED position relative to the home point.

The plant's world origin is the home point on the ground (``vehicle.environment``). The 200 Hz ground
truth (HIL_STATE_QUATERNION) uses the tangent-plane linearisation about home (meridian and
prime-vertical radii of curvature), because pymap3d's exact conversion 200 times per simulated
second would eat a large part of the bridge's budget at 40x real time (bench/RESULTS.md); the GPS uses it within 300 m of
home and pymap3d's exact ``ned2geodetic`` beyond (:mod:`atdm_sitl.sensors.gps`). At 360 m the two
differ by less than 1 cm horizontally and 2 cm vertically (tests check it); the vertical gap is the
Earth's curvature, d^2 / 2R, ~8 cm at 1 km.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pymap3d

from atdm_sitl.vehicle.config import EnvironmentConfig

#: WGS-84 semi-major axis (m) and first eccentricity squared.
_A_M = 6378137.0
_E2 = 6.69437999014e-3


@dataclass(slots=True)  # not frozen: one per ground-truth message (see atdm_sitl.plant.state.VehicleTruth)
class Geodetic:
    lat_deg: float
    lon_deg: float
    alt_m: float  # height of the WGS-84 ellipsoid model used as MSL (PX4 SITL makes the same choice)


class GeodeticFrame:
    """Converts NED offsets from home (m) to latitude, longitude and altitude."""

    def __init__(self, environment: EnvironmentConfig) -> None:
        self.home_lat_deg = environment.home_lat_deg
        self.home_lon_deg = environment.home_lon_deg
        self.home_alt_m = environment.home_alt_m
        lat = math.radians(self.home_lat_deg)
        w = math.sqrt(1.0 - _E2 * math.sin(lat) ** 2)
        meridian_m = _A_M * (1.0 - _E2) / w**3 + self.home_alt_m
        prime_vertical_m = _A_M / w + self.home_alt_m
        self._deg_per_north_m = math.degrees(1.0 / meridian_m)
        self._deg_per_east_m = math.degrees(1.0 / (prime_vertical_m * math.cos(lat)))

    def exact(self, position_ned_m: np.ndarray) -> Geodetic:
        n, e, d = np.asarray(position_ned_m, dtype=float).tolist()
        lat, lon, alt = pymap3d.ned2geodetic(n, e, d, self.home_lat_deg, self.home_lon_deg, self.home_alt_m)
        return Geodetic(float(lat), float(lon), float(alt))

    def linear(self, position_ned_m: np.ndarray) -> Geodetic:
        n, e, d = (position_ned_m if isinstance(position_ned_m, np.ndarray) else np.asarray(position_ned_m)).tolist()
        return Geodetic(
            self.home_lat_deg + n * self._deg_per_north_m,
            self.home_lon_deg + e * self._deg_per_east_m,
            self.home_alt_m - d,
        )
