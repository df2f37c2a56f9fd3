"""HIL_SENSOR and HIL_GPS frames as a simulator sends them, built with pymavlink (the reference
encoder, not the session's own :mod:`.hil_convert`): for tests and benchmarks that feed a flight
stack or a decoder by hand."""

from __future__ import annotations

from collections.abc import Sequence

from atdm_sitl.mavlink.codec import mavlink

#: HIL_SENSOR's float fields in message order: accel (m/s^2), gyro (rad/s), mag (gauss), abs and
#: differential pressure (hPa), pressure altitude (m), temperature (degC).
SENSOR_FIELDS = (
    "xacc",
    "yacc",
    "zacc",
    "xgyro",
    "ygyro",
    "zgyro",
    "xmag",
    "ymag",
    "zmag",
    "abs_pressure",
    "diff_pressure",
    "pressure_alt",
    "temperature",
)
#: A level vehicle at rest about 488 m above sea level, slightly noisy.
AT_REST = (0.1, -0.2, -9.8, 0.01, 0.02, -0.03, 0.21, 0.02, 0.43, 955.5, 0.0, 488.2, 21.5)


def hil_sensor(
    time_us: int, fields: int, values: Sequence[float] = AT_REST, sensor_id: int = 0
) -> mavlink.MAVLink_hil_sensor_message:
    """One HIL_SENSOR: ``values`` in :data:`SENSOR_FIELDS` order, ``fields`` its fields_updated bits."""
    readings = dict(zip(SENSOR_FIELDS, values, strict=True))
    return mavlink.MAVLink_hil_sensor_message(time_usec=time_us, **readings, fields_updated=fields, id=sensor_id)


def hil_gps(time_us: int) -> mavlink.MAVLink_hil_gps_message:
    """A 3D fix at the AT_REST site (lat/lon 1e-7 deg, alt mm MSL; eph/epv cm; velocities cm/s)."""
    return mavlink.MAVLink_hil_gps_message(
        time_usec=time_us,
        fix_type=3,
        lat=473977420,
        lon=85455940,
        alt=488000,
        eph=150,
        epv=250,
        vel=100,
        vn=100,
        ve=-50,
        vd=10,
        cog=0,
        satellites_visible=12,
        id=0,
        yaw=0,
    )
