"""The simulator's samples as HIL message values: what the sensors and the plant produced this tick,
in the vocabulary of :mod:`atdm_sitl.mavlink.hil_messages` (which knows nothing of either)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from atdm_sitl.mavlink import hil_protocol as hp
from atdm_sitl.mavlink.hil_messages import DebugFloatArray, HilGps, HilSensor, HilStateQuaternion
from atdm_sitl.plant.state import ArmState, VehicleTruth
from atdm_sitl.recording.samples import ActuatorSample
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


_NO_TENSIONS = (math.nan,) * (hp.ARM_TENSIONS.stop - hp.ARM_TENSIONS.start)


def arm_array(
    time_us: int,
    targets: Sequence[float],
    arm: ArmState,
    tensions_n: Sequence[float] | None,
    broken: Sequence[bool] = (),
) -> DebugFloatArray:
    """The "ARM" array: the joint and gripper targets the simulator holds (th1..th4 rad, opening),
    the measured angles and opening, the joint rates, the cable tensions (None: no tendons) and the
    broken-cable mask (layout: :mod:`atdm_sitl.mavlink.hil_protocol`)."""
    data = [*targets, *arm.angles_rad.tolist(), arm.gripper_opening, *arm.rates_rad_s.tolist()]
    data += _NO_TENSIONS if tensions_n is None else tensions_n
    data.append(float(sum(1 << i for i, b in enumerate(broken) if b)))
    return DebugFloatArray(time_us, hp.ARM_ARRAY_ID, hp.ARM_ARRAY_NAME, data)


def drives_array(time_us: int, drives: Sequence[ActuatorSample], buses: Sequence[tuple[float, int]]) -> DebugFloatArray:
    """The "DRIVES" array: each drive's current, temperature and alarm word (ROLES order), then each
    CAN channel's (load, error frames); a channel beyond DRIVES_CAN_CHANNELS is left out."""
    if len(drives) != hp.DRIVES_COUNT:
        raise ValueError(f"the DRIVES array holds {hp.DRIVES_COUNT} drives, got {len(drives)}")
    data: list[float] = []
    for d in drives:
        data += (d.current_a, d.temperature_c, float(d.alarm_bits))
    for load, errors in buses[: hp.DRIVES_CAN_CHANNELS]:
        data += (load, float(errors))
    return DebugFloatArray(time_us, hp.DRIVES_ARRAY_ID, hp.DRIVES_ARRAY_NAME, data)
