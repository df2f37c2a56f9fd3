"""Pure builders and readers of PX4's simulator (HIL) messages: typed values in, pymavlink messages out.

Facts restated from PX4 ``src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp``
(see shared/docs/px4-hil-protocol.md):

- HIL_SENSOR ``fields_updated`` groups count only when *all* their bits are set (``(f & G) == G``):
  accel 0b111, gyro 0b111000, mag 0b111000000, baro 512 | 2048 | 4096. ``abs_pressure`` is hPa
  (PX4 multiplies by 100), ``temperature`` degC. Sensor id 0 drives PX4's lockstep clock.
- HIL_GPS: lat/lon degE7, alt mm, eph/epv **cm** (PX4: ``eph * 1e-2f``), vel/vn/ve/vd cm/s,
  cog cdeg (65535 = unknown).
- HIL_STATE_QUATERNION: attitude (w, x, y, z) FRD->NED, rates rad/s, lat/lon degE7, alt mm,
  velocity cm/s, acceleration mG (we send the NED kinematic acceleration).
- HIL_ACTUATOR_CONTROLS: ``mode`` = 1 (custom) | 128 (armed); ``flags`` bit 0 = lockstep;
  controls are all zero while disarmed.

Every message is built with keyword arguments: pymavlink's HIL_SENSOR constructor is positional and
``temperature`` precedes ``fields_updated`` (a known simulator shipped GPS altitude as temperature).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atdm_sitl.errors import ProtocolError
from atdm_sitl.mavlink.codec import FastDecoder, frame_spec, mavlink
from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.geodetic import Geodetic
from atdm_sitl.sensors.gps import GpsSample
from atdm_sitl.sensors.suite import SensorFrame

FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111000
FIELDS_MAG = 0b111000000
FIELDS_BARO = 512 | 2048 | 4096  # abs_pressure | pressure_alt | temperature
FIELDS_DIFF_PRESSURE = 1024
MODE_FLAG_CUSTOM = 1
MODE_FLAG_ARMED = 128
FLAG_LOCKSTEP = 1
#: Standard gravity for the mG unit of HIL_STATE_QUATERNION.
_G0_M_S2 = 9.80665
_INT16_MAX = 32767


#: Wire layouts of the per-tick messages, taken from pymavlink's classes (one source for the layout).
HIL_SENSOR = frame_spec(mavlink.MAVLink_hil_sensor_message)
HIL_STATE_QUATERNION = frame_spec(mavlink.MAVLink_hil_state_quaternion_message)
HIL_ACTUATOR_CONTROLS = frame_spec(mavlink.MAVLink_hil_actuator_controls_message)
HIL_GPS = frame_spec(mavlink.MAVLink_hil_gps_message)


def hil_sensor_values(frame: SensorFrame, sensor_id: int = 0) -> tuple:
    """HIL_SENSOR's payload in wire order, for :meth:`MavCodec.encode_values` (the per-tick fast path).

    IMU always; mag and baro only when they updated this tick. Wire order (pymavlink's
    ``ordered_fieldnames``): time_usec, xacc, yacc, zacc, xgyro, ygyro, zgyro, xmag, ymag, zmag,
    abs_pressure, diff_pressure, pressure_alt, temperature, fields_updated, id.
    """
    if frame.time_us <= 0:
        raise ProtocolError(f"HIL_SENSOR time_usec must be > 0 (it is PX4's clock), got {frame.time_us}")
    fields = FIELDS_ACCEL | FIELDS_GYRO
    xacc, yacc, zacc = frame.imu.accel_frd_m_s2.tolist()
    xgyro, ygyro, zgyro = frame.imu.gyro_frd_rad_s.tolist()
    xmag = ymag = zmag = 0.0
    abs_pressure = pressure_alt = temperature = 0.0
    if frame.mag is not None:
        fields |= FIELDS_MAG
        xmag, ymag, zmag = frame.mag.field_frd_gauss.tolist()
    if frame.baro is not None:
        fields |= FIELDS_BARO
        abs_pressure = float(frame.baro.pressure_hpa)
        pressure_alt = float(frame.baro.pressure_altitude_m)
        temperature = float(frame.baro.temperature_degc)
    return (
        int(frame.time_us),
        xacc,
        yacc,
        zacc,
        xgyro,
        ygyro,
        zgyro,
        xmag,
        ymag,
        zmag,
        abs_pressure,
        0.0,
        pressure_alt,
        temperature,
        fields,
        sensor_id,
    )


def hil_sensor(frame: SensorFrame, sensor_id: int = 0) -> mavlink.MAVLink_hil_sensor_message:
    """HIL_SENSOR for one tick as a pymavlink message (same values as :func:`hil_sensor_values`)."""
    v = hil_sensor_values(frame, sensor_id)
    return mavlink.MAVLink_hil_sensor_message(
        time_usec=v[0],
        xacc=v[1],
        yacc=v[2],
        zacc=v[3],
        xgyro=v[4],
        ygyro=v[5],
        zgyro=v[6],
        xmag=v[7],
        ymag=v[8],
        zmag=v[9],
        abs_pressure=v[10],
        diff_pressure=v[11],
        pressure_alt=v[12],
        temperature=v[13],
        fields_updated=v[14],
        id=v[15],
    )


def _clip_int(value: float, limit: int = _INT16_MAX) -> int:
    v = round(value)  # an int (a NaN raises, as it must not reach the wire)
    return limit if v > limit else -limit if v < -limit else v


def hil_gps_values(sample: GpsSample, gps_id: int = 0) -> tuple:
    """HIL_GPS's payload in wire order, in PX4's units (eph/epv in cm, velocities in cm/s, course in
    cdeg), for :meth:`MavCodec.encode_values`: time_usec, lat, lon, alt, eph, epv, vel, vn, ve, vd,
    cog, fix_type, satellites_visible, id, yaw."""
    vn, ve, vd = np.asarray(sample.velocity_ned_m_s, dtype=float).tolist()
    ground_speed = math.hypot(vn, ve)
    cog_cdeg = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) % 36000
    return (
        int(sample.time_us),
        int(round(sample.lat_deg * 1e7)),
        int(round(sample.lon_deg * 1e7)),
        int(round(sample.alt_m * 1000.0)),
        min(65534, max(1, int(round(sample.eph_m * 100.0)))),
        min(65534, max(1, int(round(sample.epv_m * 100.0)))),
        min(65534, int(round(ground_speed * 100.0))),
        _clip_int(vn * 100.0),
        _clip_int(ve * 100.0),
        _clip_int(vd * 100.0),
        cog_cdeg,
        int(sample.fix_type),
        int(sample.satellites_visible),
        gps_id,
        0,
    )


def hil_gps(sample: GpsSample, gps_id: int = 0) -> mavlink.MAVLink_hil_gps_message:
    """HIL_GPS as a pymavlink message (same values as :func:`hil_gps_values`)."""
    v = hil_gps_values(sample, gps_id)
    return mavlink.MAVLink_hil_gps_message(
        time_usec=v[0],
        lat=v[1],
        lon=v[2],
        alt=v[3],
        eph=v[4],
        epv=v[5],
        vel=v[6],
        vn=v[7],
        ve=v[8],
        vd=v[9],
        cog=v[10],
        fix_type=v[11],
        satellites_visible=v[12],
        id=v[13],
        yaw=v[14],
    )


def hil_state_quaternion_values(truth: VehicleTruth, position: Geodetic) -> tuple:
    """Ground truth in HIL_STATE_QUATERNION's wire order: time_usec, attitude (w, x, y, z), roll/pitch/
    yaw speed, lat, lon, alt, vx, vy, vz, ind_airspeed, true_airspeed, xacc, yacc, zacc."""
    # tolist(): plain Python floats. round() of a numpy float64 costs ~3 us (numpy's __round__), ten of
    # them per message made this builder ~90 us; the arithmetic is unchanged (same bytes on the wire).
    q = truth.quat_ned_frd.tolist()
    p, q_rate, r = truth.angular_velocity_frd_rad_s.tolist()
    vn, ve, vd = truth.velocity_ned_m_s.tolist()
    an, ae, ad = truth.acceleration_ned_m_s2.tolist()
    airspeed_cm_s = min(65535, round(math.sqrt(vn * vn + ve * ve + vd * vd) * 100.0))  # round(float) is an int
    return (
        int(truth.time_us),
        q[0],
        q[1],
        q[2],
        q[3],
        p,
        q_rate,
        r,
        round(position.lat_deg * 1e7),
        round(position.lon_deg * 1e7),
        round(position.alt_m * 1000.0),
        _clip_int(vn * 100.0),
        _clip_int(ve * 100.0),
        _clip_int(vd * 100.0),
        airspeed_cm_s,
        airspeed_cm_s,
        _clip_int(an / _G0_M_S2 * 1000.0),
        _clip_int(ae / _G0_M_S2 * 1000.0),
        _clip_int(ad / _G0_M_S2 * 1000.0),
    )


def hil_state_quaternion(truth: VehicleTruth, position: Geodetic) -> mavlink.MAVLink_hil_state_quaternion_message:
    """Ground truth: attitude, rates, WGS-84 position, NED velocity (cm/s) and acceleration (mG)."""
    v = hil_state_quaternion_values(truth, position)
    return mavlink.MAVLink_hil_state_quaternion_message(
        time_usec=v[0],
        attitude_quaternion=list(v[1:5]),
        rollspeed=v[5],
        pitchspeed=v[6],
        yawspeed=v[7],
        lat=v[8],
        lon=v[9],
        alt=v[10],
        vx=v[11],
        vy=v[12],
        vz=v[13],
        ind_airspeed=v[14],
        true_airspeed=v[15],
        xacc=v[16],
        yacc=v[17],
        zacc=v[18],
    )


@dataclass(slots=True)  # not frozen: one per tick (see atdm_sitl.plant.state.VehicleTruth)
class ActuatorControls:
    """One HIL_ACTUATOR_CONTROLS from the flight stack.

    ``controls`` are the 16 output channels as PX4 sends them: motors in [0, 1], servos and
    offboard actuators in [-1, 1], NaN possible for unassigned outputs. ``time_us`` equals the
    HIL_SENSOR time PX4 last consumed (its clock) when lockstep is on.
    """

    time_us: int
    controls: np.ndarray
    armed: bool
    lockstep: bool
    mode: int
    flags: int


def _actuator_controls_from_values(v: tuple) -> ActuatorControls:
    # Wire order: time_usec, flags, controls[16], mode. (Positional: the per-tick path.)
    mode, flags = v[18], v[1]
    return ActuatorControls(
        v[0], np.array(v[2:18]), mode & MODE_FLAG_ARMED != 0, flags & FLAG_LOCKSTEP != 0, mode, flags
    )


#: For ``MavCodec(..., fast=(ACTUATOR_CONTROLS_DECODER,))``: HIL_ACTUATOR_CONTROLS straight to
#: :class:`ActuatorControls` (~3 us instead of ~12 us through pymavlink + :func:`actuator_controls`).
ACTUATOR_CONTROLS_DECODER = FastDecoder(HIL_ACTUATOR_CONTROLS, _actuator_controls_from_values)


def actuator_controls_values(time_us: int, controls, mode: int, flags: int) -> tuple:
    """HIL_ACTUATOR_CONTROLS in wire order (for peers and tests that send one without pymavlink)."""
    return (int(time_us), int(flags), *(float(c) for c in controls), int(mode))


def actuator_controls(msg: mavlink.MAVLink_hil_actuator_controls_message) -> ActuatorControls:
    controls = np.asarray(msg.controls, dtype=float)
    if controls.shape != (16,):
        raise ProtocolError(f"HIL_ACTUATOR_CONTROLS carries 16 controls, got {controls.shape}")
    return ActuatorControls(
        time_us=int(msg.time_usec),
        controls=controls,
        armed=bool(msg.mode & MODE_FLAG_ARMED),
        lockstep=bool(msg.flags & FLAG_LOCKSTEP),
        mode=int(msg.mode),
        flags=int(msg.flags),
    )


@dataclass(frozen=True, slots=True)
class MessageIntervalRequest:
    """MAV_CMD_SET_MESSAGE_INTERVAL: ``interval_us`` > 0 a period, -1 disable, 0 default rate."""

    message_id: int
    interval_us: int


def message_interval_request(msg: mavlink.MAVLink_message) -> MessageIntervalRequest | None:
    """The request carried by a COMMAND_LONG, or None if it is another command."""
    if msg.get_type() != "COMMAND_LONG" or msg.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        return None
    if not (math.isfinite(msg.param1) and math.isfinite(msg.param2)):
        return None  # NaN/inf from a hostile or broken peer: no request (answered UNSUPPORTED), not a crash
    return MessageIntervalRequest(message_id=int(msg.param1), interval_us=int(msg.param2))


def command_ack(
    command: int, accepted: bool, target_system: int, target_component: int
) -> mavlink.MAVLink_command_ack_message:
    result = mavlink.MAV_RESULT_ACCEPTED if accepted else mavlink.MAV_RESULT_UNSUPPORTED
    return mavlink.MAVLink_command_ack_message(
        command=command,
        result=result,
        progress=0,
        result_param2=0,
        target_system=target_system,
        target_component=target_component,
    )


# ---- the flight stack's side: HIL_SENSOR and HIL_GPS without pymavlink (per-tick fast path) ----------


@dataclass(frozen=True, slots=True)
class HilSensor:
    """One HIL_SENSOR as it is on the wire (SI units and FRD as the message defines them: m/s^2,
    rad/s, gauss, hPa, m, degC). ``mag_frd_gauss`` / ``baro`` are None unless ALL bits of their
    ``fields_updated`` group are set (PX4's rule); ``baro`` = (abs_pressure_hpa, temperature_degc,
    pressure_alt_m)."""

    time_us: int
    accel_frd_m_s2: tuple[float, float, float]
    gyro_frd_rad_s: tuple[float, float, float]
    mag_frd_gauss: tuple[float, float, float] | None
    baro: tuple[float, float, float] | None
    fields_updated: int
    sensor_id: int


def _hil_sensor_from_values(v: tuple) -> HilSensor:
    # Wire order: see hil_sensor_values.
    f = v[14]
    return HilSensor(
        v[0],
        v[1:4],
        v[4:7],
        v[7:10] if f & FIELDS_MAG == FIELDS_MAG else None,
        (v[10], v[13], v[12]) if f & FIELDS_BARO == FIELDS_BARO else None,
        f,
        v[15],
    )


#: For ``MavCodec(..., fast=(HIL_SENSOR_DECODER, ...))``: HIL_SENSOR straight to :class:`HilSensor`.
HIL_SENSOR_DECODER = FastDecoder(HIL_SENSOR, _hil_sensor_from_values)


@dataclass(frozen=True, slots=True)
class HilGps:
    """One HIL_GPS in its wire units (lat/lon degE7, alt mm MSL, eph/epv cm, velocities cm/s NED,
    cog cdeg); the reader converts (PX4 reads eph/epv as cm)."""

    time_us: int
    lat_e7: int
    lon_e7: int
    alt_mm: int
    eph_cm: int
    epv_cm: int
    vel_cm_s: int
    vn_cm_s: int
    ve_cm_s: int
    vd_cm_s: int
    cog_cdeg: int
    fix_type: int
    satellites_visible: int
    gps_id: int
    yaw_cdeg: int


#: For ``MavCodec(..., fast=(HIL_GPS_DECODER, ...))``: HIL_GPS straight to :class:`HilGps` (the
#: dataclass takes the wire-order tuple as it is).
HIL_GPS_DECODER = FastDecoder(HIL_GPS, lambda v: HilGps(*v))
