"""Geodetic <-> local NED, the way PX4 does it. Pure functions.

PX4 ``src/lib/geo/geo.cpp`` (``MapProjection::project``/``reproject``): an azimuthal equidistant
projection about a reference point on a sphere of radius CONSTANTS_RADIUS_OF_EARTH = 6 371 000 m.
Using the same projection as PX4 keeps our local positions and waypoint distances consistent
with what a PX4-flown run reports. Altitudes: local z is down, so alt_msl = ref_alt - z.
"""

from __future__ import annotations

import math

#: PX4 CONSTANTS_RADIUS_OF_EARTH (m).
EARTH_RADIUS_M = 6_371_000.0


def geo_to_ned(ref_lat_deg: float, ref_lon_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(north_m, east_m) of (lat, lon) relative to the reference point."""
    ref_lat, ref_lon = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    cos_d_lon = math.cos(lon - ref_lon)
    arg = max(-1.0, min(1.0, math.sin(ref_lat) * sin_lat + math.cos(ref_lat) * cos_lat * cos_d_lon))
    c = math.acos(arg)
    k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
    north = k * (math.cos(ref_lat) * sin_lat - math.sin(ref_lat) * cos_lat * cos_d_lon) * EARTH_RADIUS_M
    east = k * cos_lat * math.sin(lon - ref_lon) * EARTH_RADIUS_M
    return north, east


def ned_to_geo(ref_lat_deg: float, ref_lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """(lat_deg, lon_deg) of a local (north, east) offset from the reference point."""
    ref_lat, ref_lon = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
    x, y = north_m / EARTH_RADIUS_M, east_m / EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c < 1e-15:
        return ref_lat_deg, ref_lon_deg
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(ref_lat) + x * sin_c * math.cos(ref_lat) / c)
    lon = ref_lon + math.atan2(y * sin_c, c * math.cos(ref_lat) * cos_c - x * math.sin(ref_lat) * sin_c)
    return math.degrees(lat), math.degrees(lon)
