"""The MAVLink messages the ground link sends, built from the commander's status snapshot and the
app's telemetry. Pure: a snapshot in, a pymavlink message out (or None when there is nothing valid
to say); the link (:mod:`.ground_link`) decides when and to whom.

What each field says follows PX4's mavlink module where MAVSDK reads it (see :mod:`.ground_link`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from atdm_sitl.autopilot.battery import WARNING_CRITICAL, WARNING_EMERGENCY, WARNING_LOW, BatteryStatus
from atdm_sitl.autopilot.commands import VehicleStatus
from atdm_sitl.autopilot.geo import ned_to_geo
from atdm_sitl.autopilot.interfaces import ControlOutput, GpsSample
from atdm_sitl.autopilot.px4_modes import FlightMode, heartbeat_base_mode
from atdm_sitl.mavlink.codec import mavlink
from atdm_sitl.rotations import euler_zyx_from_matrix, to_matrix


@dataclass(frozen=True, slots=True)
class FlightTelemetry:
    """What the app publishes besides the commander's status: the latest raw GPS sample, the latest
    actuator command (GPS_RAW_INT, VFR_HUD throttle) and the battery's latest reading (SYS_STATUS,
    BATTERY_STATUS; None: no battery simulated)."""

    gps: GpsSample | None = None
    control: ControlOutput | None = None
    battery: BatteryStatus | None = None


# MAV_PROTOCOL_CAPABILITY bits (common.xml). No MISSION_FLOAT: uploads must use MISSION_ITEM_INT.
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
# MAV_SYS_STATUS_SENSOR bits we have.
SENSOR_GYRO = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
SENSOR_ACCEL = mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
SENSOR_MAG = mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
SENSOR_BARO = mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
SENSOR_GPS = mavlink.MAV_SYS_STATUS_SENSOR_GPS
SENSOR_BATTERY = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
PREARM_CHECK = mavlink.MAV_SYS_STATUS_PREARM_CHECK
SENSORS_PRESENT = SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG | SENSOR_BARO | SENSOR_GPS | PREARM_CHECK

#: STATUSTEXT.text length (MAVLink).
STATUSTEXT_LEN = 50


def flight_sw_version() -> int:
    """PX4 encoding of AUTOPILOT_VERSION.flight_sw_version: major<<24 | minor<<16 | patch<<8 | 255
    (255 = FIRMWARE_VERSION_TYPE_OFFICIAL), from our package version."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        parts = [int(p) for p in version("atdm-sitl").split(".")[:3] if p.isdigit()]
    except PackageNotFoundError:
        parts = []
    parts += [0] * (3 - len(parts))
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | 255


def statustext(severity: int, text: str):
    return mavlink.MAVLink_statustext_message(severity, text[:STATUSTEXT_LEN].encode())


def param_value(wire):
    return mavlink.MAVLink_param_value_message(
        wire.name.encode(), wire.value_field, wire.param_type, wire.count, wire.index
    )


def mission_current(status: VehicleStatus):
    """MISSION_CURRENT as PX4 fills it (``MavlinkMissionManager::send_mission_current``): total
    UINT16_MAX without a mission; mission_mode 1 in Mission mode, 2 suspended."""
    progress = status.mission
    total = progress.total if progress.total > 0 else 0xFFFF
    mission_mode = 1 if status.mode is FlightMode.MISSION else 2
    return mavlink.MAVLink_mission_current_message(progress.seq, total, int(progress.state), mission_mode)


def autopilot_version(system_id: int):
    uid = (0x4154444D << 16) | system_id  # "ATDM" + sysid: unique per instance
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, flight_sw_version(), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid
    )


def stream_message(mid: int, status: VehicleStatus, telemetry: FlightTelemetry, *, sensors_stale: bool = False):
    """The message ``mid`` built from the snapshot, or None if there is nothing valid to say.
    ``sensors_stale``: no sensor frame for a while (SYS_STATUS then reports nothing healthy)."""
    est = status.estimate
    time_boot_ms = (status.time_us // 1000) & 0xFFFFFFFF
    if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
        if status.armed:
            state = (
                mavlink.MAV_STATE_CRITICAL
                if status.estimate is not None and not status.estimate.health.local_position_ok
                else mavlink.MAV_STATE_ACTIVE
            )
        else:
            state = mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_HEXAROTOR,
            mavlink.MAV_AUTOPILOT_PX4,
            heartbeat_base_mode(status.armed),
            status.mode.custom_mode,
            state,
            3,
        )
    if mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
        health = 0
        # Simulator gone or stalled: nothing is known to be healthy any more (PX4 reports sensor
        # timeouts the same way).
        if est is not None and not sensors_stale:
            h = est.health
            health |= (SENSOR_GYRO if h.gyro_ok else 0) | (SENSOR_ACCEL if h.accel_ok else 0)
            health |= (SENSOR_MAG if h.mag_ok else 0) | (SENSOR_BARO if h.baro_ok else 0)
            health |= SENSOR_GPS if (h.gps_ok and h.global_position_ok and h.local_position_ok) else 0
        if status.ready_to_arm and not sensors_stale:
            health |= PREARM_CHECK
        present, voltage_mv, current_ca, remaining_pct = SENSORS_PRESENT, 0xFFFF, -1, -1  # MAVLink's "unknown"
        bat = telemetry.battery
        if bat is not None and bat.connected:
            # PX4's SYS_STATUS stream: present and enabled with a battery, healthy without a warning.
            present |= SENSOR_BATTERY
            health |= SENSOR_BATTERY if bat.warning == 0 and not sensors_stale else 0
            voltage_mv, current_ca, remaining_pct = _battery_fields(bat)
        return mavlink.MAVLink_sys_status_message(
            present, present, health, 0, voltage_mv, current_ca, remaining_pct, 0, 0, 0, 0, 0, 0
        )
    if mid == mavlink.MAVLINK_MSG_ID_BATTERY_STATUS:
        return battery_status(telemetry.battery)
    if mid == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, int(status.landed_state))
    if mid == mavlink.MAVLINK_MSG_ID_MISSION_CURRENT:
        return mission_current(status)
    if mid == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
        home = status.home
        if home is None:
            return None
        p = home.position_ned_m
        q = [math.cos(home.yaw_rad / 2), 0.0, 0.0, math.sin(home.yaw_rad / 2)]
        return mavlink.MAVLink_home_position_message(
            round(home.lat_deg * 1e7),
            round(home.lon_deg * 1e7),
            round(home.alt_msl_m * 1e3),
            float(p[0]),
            float(p[1]),
            float(p[2]),
            q,
            0.0,
            0.0,
            0.0,
            status.time_us,
        )
    if mid == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
        gps = telemetry.gps
        if gps is None:
            return mavlink.MAVLink_gps_raw_int_message(
                status.time_us, mavlink.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, 0xFFFF, 0xFFFF, 0xFFFF, 0xFFFF, 0
            )
        vn, ve = float(gps.velocity_ned_m_s[0]), float(gps.velocity_ned_m_s[1])
        speed = math.hypot(vn, ve)
        cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100) % 36000 if speed > 0.2 else 0xFFFF
        return mavlink.MAVLink_gps_raw_int_message(
            gps.time_us,
            gps.fix_type,
            round(gps.lat_deg * 1e7),
            round(gps.lon_deg * 1e7),
            round(gps.alt_msl_m * 1e3),
            _u16(gps.eph_m * 100),
            _u16(gps.epv_m * 100),
            _u16(speed * 100),
            cog,
            min(gps.satellites_visible, 255),
            0,
            _u32(gps.eph_m * 1e3),
            _u32(gps.epv_m * 1e3),
        )
    if est is None:
        return None
    pos, vel = est.position_ned_m, est.velocity_ned_m_s
    if mid in (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION):
        if not est.health.attitude_ok:
            return None
        w = est.angular_velocity_frd_rad_s
        if mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q = [float(c) for c in est.quat_ned_frd]
            return mavlink.MAVLink_attitude_quaternion_message(
                time_boot_ms, *q, float(w[0]), float(w[1]), float(w[2]), [0.0] * 4
            )
        roll, pitch, yaw = euler_zyx_from_matrix(to_matrix(est.quat_ned_frd))
        return mavlink.MAVLink_attitude_message(time_boot_ms, roll, pitch, yaw, float(w[0]), float(w[1]), float(w[2]))
    if mid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        if not est.health.local_position_ok:
            return None
        return mavlink.MAVLink_local_position_ned_message(
            time_boot_ms, *(float(v) for v in pos), *(float(v) for v in vel)
        )
    home_z = float(status.home.position_ned_m[2]) if status.home is not None else 0.0
    if mid == mavlink.MAVLINK_MSG_ID_VFR_HUD:
        throttle = 0
        if telemetry.control is not None and status.armed:
            throttle = round(100 * float(np.mean(telemetry.control.motors)))
        heading = round(math.degrees(est.yaw_rad) % 360.0) % 360
        speed = float(math.hypot(vel[0], vel[1]))
        return mavlink.MAVLink_vfr_hud_message(
            speed,
            speed,
            heading,
            throttle,
            float(est.origin.alt_msl_m - pos[2]) if est.origin else float(-pos[2]),
            float(-vel[2]),
        )
    if est.origin is None or not est.health.global_position_ok:
        return None
    lat, lon = ned_to_geo(est.origin.lat_deg, est.origin.lon_deg, float(pos[0]), float(pos[1]))
    alt_msl = est.origin.alt_msl_m - float(pos[2])
    if mid == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
        hdg = round(math.degrees(est.yaw_rad) % 360.0 * 100) % 36000
        return mavlink.MAVLink_global_position_int_message(
            time_boot_ms,
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt_msl * 1e3),
            round((home_z - float(pos[2])) * 1e3),
            _i16(vel[0] * 100),
            _i16(vel[1] * 100),
            _i16(vel[2] * 100),
            hdg,
        )
    if mid == mavlink.MAVLINK_MSG_ID_ALTITUDE:
        return mavlink.MAVLink_altitude_message(
            status.time_us, alt_msl, alt_msl, float(-pos[2]), home_z - float(pos[2]), math.nan, math.nan
        )
    return None


#: msg/BatteryStatus.msg warning -> MAV_BATTERY_CHARGE_STATE (PX4's BATTERY_STATUS stream).
_CHARGE_STATE = {
    WARNING_LOW: mavlink.MAV_BATTERY_CHARGE_STATE_LOW,
    WARNING_CRITICAL: mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL,
    WARNING_EMERGENCY: mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY,
}


def _battery_fields(bat: BatteryStatus) -> tuple[int, int, int]:
    """(voltage mV, current cA, remaining %) as SYS_STATUS and BATTERY_STATUS carry them; a current
    below 0 (no sensor) is MAVLink's -1, "not measured"."""
    current_ca = round(bat.current_a * 100.0) if bat.current_a >= 0 else -1
    return min(round(bat.voltage_v * 1000.0), 0xFFFE), current_ca, round(bat.remaining * 100.0)


def battery_status(bat: BatteryStatus | None):
    """BATTERY_STATUS as PX4's stream fills it (``streams/BATTERY_STATUS.hpp``): id = battery id - 1,
    function ALL, type LIPO; no per-cell voltages, so the pack voltage goes in the first cell (in
    UINT16_MAX - 1 mV pieces if larger), the other cells UINT16_MAX; temperature INT16_MAX and
    time_remaining 0 when unknown. None without a connected battery (PX4 sends none then)."""
    if bat is None or not bat.connected:
        return None
    voltage_mv, current_ca, remaining_pct = _battery_fields(bat)
    cells = [0xFFFF] * 10
    i, rest = 0, round(bat.voltage_v * 1000.0)
    while rest > 0xFFFE and i < 9:
        cells[i], rest, i = 0xFFFE, rest - 0xFFFE, i + 1
    cells[i] = rest
    temperature = round(bat.temperature_c * 100.0) if math.isfinite(bat.temperature_c) else 0x7FFF
    time_remaining = max(int(bat.time_remaining_s), 1) if math.isfinite(bat.time_remaining_s) else 0
    return mavlink.MAVLink_battery_status_message(
        bat.battery_id - 1,
        mavlink.MAV_BATTERY_FUNCTION_ALL,
        mavlink.MAV_BATTERY_TYPE_LIPO,
        temperature,
        cells,
        current_ca,
        round(bat.discharged_mah) if bat.discharged_mah >= 0 else -1,
        -1,
        remaining_pct,
        time_remaining,
        _CHARGE_STATE.get(bat.warning, mavlink.MAV_BATTERY_CHARGE_STATE_OK),
        [0, 0, 0, 0],
        mavlink.MAV_BATTERY_MODE_UNKNOWN,
        bat.faults,
    )


def _u16(v: float) -> int:
    return int(min(max(round(v), 0), 0xFFFE))


def _u32(v: float) -> int:
    return int(min(max(round(v), 0), 0xFFFFFFFE))


def _i16(v: float) -> int:
    return int(min(max(round(float(v)), -32767), 32767))


#: POSITION_TARGET_LOCAL_NED.type_mask bits (common.xml POSITION_TARGET_TYPEMASK).
_IGNORE_POSITION = 0x007
_IGNORE_VELOCITY = 0x038
_IGNORE_ACCELERATION = 0x1C0
_IGNORE_YAW = 0x400
_IGNORE_YAW_RATE = 0x800
#: ATTITUDE_TARGET.type_mask: body roll, pitch and yaw rates ignored (we send the attitude and thrust).
_IGNORE_BODY_RATES = 0x07


def position_target_local_ned(status: VehicleStatus):
    """The navigator's setpoint in the local NED frame, as PX4's stream of
    ``vehicle_local_position_setpoint`` sends it; None without one (disarmed, no estimate). NaN
    components stay NaN and their group is flagged ignored in ``type_mask`` (velocity-controlled
    axes have no position target)."""
    sp = status.setpoint
    if sp is None:
        return None
    pos, vel = sp.position_ned_m, sp.velocity_ned_m_s
    mask = _IGNORE_ACCELERATION | _IGNORE_YAW_RATE
    if not np.isfinite(pos).all():
        mask |= _IGNORE_POSITION
    if not np.isfinite(vel).all():
        mask |= _IGNORE_VELOCITY
    if not math.isfinite(sp.yaw_rad):
        mask |= _IGNORE_YAW
    return mavlink.MAVLink_position_target_local_ned_message(
        (status.time_us // 1000) & 0xFFFFFFFF,
        mavlink.MAV_FRAME_LOCAL_NED,
        mask,
        *(float(v) for v in pos),
        *(float(v) for v in vel),
        0.0,
        0.0,
        0.0,
        float(sp.yaw_rad),
        0.0,
    )


def attitude_target(status: VehicleStatus, quat_ned_frd, thrust: float):
    """The attitude setpoint (w, x, y, z; NED to FRD) of the position loops and the collective
    thrust in [0, 1]; None while disarmed or without a setpoint (the position loops then hold none)."""
    if not status.armed or quat_ned_frd is None:
        return None
    q = [float(c) for c in quat_ned_frd]
    return mavlink.MAVLink_attitude_target_message(
        (status.time_us // 1000) & 0xFFFFFFFF, _IGNORE_BODY_RATES, q, 0.0, 0.0, 0.0, float(thrust)
    )
