"""The simulator's samples as HIL message values: what the sensors and the plant produced this tick,
in the vocabulary of :mod:`atdm_sitl.mavlink.hil_messages` (which knows nothing of either)."""

from __future__ import annotations

import math

from atdm_sitl.mavlink.hil_messages import HilGps, HilSensor, HilStateQuaternion
from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.geodetic import Geodetic
from atdm_sitl.sensors.gps import GpsSample
from atdm_sitl.sensors.suite import SensorFrame


def hil_sensor(frame: SensorFrame, sensor_id: int = 0) -> HilSensor:
    """HIL_SENSOR of one tick: the IMU always, mag and baro when they updated (the GPS fix, if any,
    is its own message: :func:`hil_gps`)."""
    mag, baro = frame.mag, frame.baro
    if baro is None:
        return HilSensor(
            frame.time_us,
            frame.imu.accel_frd_m_s2,
            frame.imu.gyro_frd_rad_s,
            None if mag is None else mag.field_frd_gauss,
            sensor_id=sensor_id,
        )
    return HilSensor(
        frame.time_us,
        frame.imu.accel_frd_m_s2,
        frame.imu.gyro_frd_rad_s,
        None if mag is None else mag.field_frd_gauss,
        baro.pressure_hpa,
        baro.temperature_degc,
        baro.pressure_altitude_m,
        None,
        sensor_id,
    )


def hil_gps(sample: GpsSample, gps_id: int = 0) -> HilGps:
    """HIL_GPS of one fix, stamped with its delivery time (PX4 has no field for the measurement time;
    the receiver's latency is in when it arrives). The model's altitude is MSL (see Geodetic)."""
    return HilGps(
        sample.time_us,
        sample.lat_deg,
        sample.lon_deg,
        sample.alt_m,
        sample.velocity_ned_m_s,
        sample.eph_m,
        sample.epv_m,
        sample.fix_type,
        sample.satellites_visible,
        gps_id,
    )


def hil_state_quaternion(truth: VehicleTruth, position: Geodetic) -> HilStateQuaternion:
    """Ground truth at ``truth``'s instant; ``position`` is the truth's geodetic position. The
    simulated world has no wind, so both airspeeds are the speed over ground."""
    # tolist(): plain Python floats, which the encoder's round() takes far faster than numpy scalars.
    vel = truth.velocity_ned_m_s.tolist()
    vn, ve, vd = vel
    airspeed_m_s = math.sqrt(vn * vn + ve * ve + vd * vd)
    return HilStateQuaternion(
        truth.time_us,
        truth.quat_ned_frd.tolist(),
        truth.angular_velocity_frd_rad_s.tolist(),
        position.lat_deg,
        position.lon_deg,
        position.alt_m,
        vel,
        airspeed_m_s,
        airspeed_m_s,
        truth.acceleration_ned_m_s2.tolist(),
    )
