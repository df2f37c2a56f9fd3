"""The message formats our flight logs carry: PX4 uORB topics (names, field names and types as in
PX4-Autopilot ``msg/*.msg``) and our own arm topics. Declarative.

Each PX4 format holds the subset of the message's fields that we have values for (a reader sees
only what is filled, no zeros standing in for unknowns), in the order PX4's message generator lays
them out: largest type first, declaration order within a size. ``float32`` is ULog ``float``,
``float64`` ``double``; every ``timestamp`` is microseconds of simulation time.
"""

from __future__ import annotations

from atdm_sitl.arm.transmission import ROLES
from atdm_sitl.ulog.format import Field, MessageFormat


def _fmt(name: str, *declarations: str) -> MessageFormat:
    """A format from ``"type name"`` / ``"type[n] name"`` declarations."""
    fields = []
    for decl in declarations:
        type_part, field_name = decl.split()
        if "[" in type_part:
            type_name, length = type_part.rstrip("]").split("[")
            fields.append(Field(type_name, field_name, int(length)))
        else:
            fields.append(Field(type_part, field_name))
    return MessageFormat(name, fields)


# msg/VehicleLocalPosition.msg: EKF2's local NED position about its origin (ref_*).
VEHICLE_LOCAL_POSITION = _fmt(
    "vehicle_local_position",
    "uint64_t timestamp",
    "uint64_t timestamp_sample",
    "uint64_t ref_timestamp",
    "double ref_lat",
    "double ref_lon",
    "float x",
    "float y",
    "float z",
    "float vx",
    "float vy",
    "float vz",
    "float ax",
    "float ay",
    "float az",
    "float heading",
    "float ref_alt",
    "bool xy_valid",
    "bool z_valid",
    "bool v_xy_valid",
    "bool v_z_valid",
    "bool heading_good_for_control",
    "bool xy_global",
    "bool z_global",
)
# msg/VehicleGlobalPosition.msg
VEHICLE_GLOBAL_POSITION = _fmt(
    "vehicle_global_position",
    "uint64_t timestamp",
    "uint64_t timestamp_sample",
    "double lat",
    "double lon",
    "float alt",
    "bool lat_lon_valid",
    "bool alt_valid",
)
# msg/VehicleAttitude.msg: q (w, x, y, z) rotates FRD into NED.
VEHICLE_ATTITUDE = _fmt(
    "vehicle_attitude",
    "uint64_t timestamp",
    "uint64_t timestamp_sample",
    "float[4] q",
)
# msg/VehicleAttitudeSetpoint.msg: multicopter thrust_body = (0, 0, -collective / full thrust).
VEHICLE_ATTITUDE_SETPOINT = _fmt(
    "vehicle_attitude_setpoint",
    "uint64_t timestamp",
    "float[4] q_d",
    "float[3] thrust_body",
)
# msg/VehicleRatesSetpoint.msg (rad/s, FRD).
VEHICLE_RATES_SETPOINT = _fmt(
    "vehicle_rates_setpoint",
    "uint64_t timestamp",
    "float roll",
    "float pitch",
    "float yaw",
    "float[3] thrust_body",
)
# msg/VehicleLocalPositionSetpoint.msg: NaN = not controlled on that axis.
VEHICLE_LOCAL_POSITION_SETPOINT = _fmt(
    "vehicle_local_position_setpoint",
    "uint64_t timestamp",
    "float x",
    "float y",
    "float z",
    "float yaw",
    "float vx",
    "float vy",
    "float vz",
)
# msg/VehicleAngularVelocity.msg (rad/s, FRD, bias corrected).
VEHICLE_ANGULAR_VELOCITY = _fmt(
    "vehicle_angular_velocity",
    "uint64_t timestamp",
    "uint64_t timestamp_sample",
    "float[3] xyz",
)
# msg/SensorCombined.msg: one IMU sample (gyro and accelerometer share the timestamp).
SENSOR_COMBINED = _fmt(
    "sensor_combined",
    "uint64_t timestamp",
    "float[3] gyro_rad",
    "uint32_t gyro_integral_dt",
    "int32_t accelerometer_timestamp_relative",
    "float[3] accelerometer_m_s2",
    "uint32_t accelerometer_integral_dt",
)
# msg/VehicleAirData.msg
VEHICLE_AIR_DATA = _fmt(
    "vehicle_air_data",
    "uint64_t timestamp",
    "uint64_t timestamp_sample",
    "float baro_alt_meter",
    "float baro_pressure_pa",
    "float ambient_temperature",
)
# msg/VehicleMagnetometer.msg (gauss, FRD).
VEHICLE_MAGNETOMETER = _fmt(
    "vehicle_magnetometer",
    "uint64_t timestamp",
    "uint64_t timestamp_sample",
    "float[3] magnetometer_ga",
)
# msg/SensorGps.msg (topic vehicle_gps_position).
VEHICLE_GPS_POSITION = _fmt(
    "vehicle_gps_position",
    "uint64_t timestamp",
    "uint64_t timestamp_sample",
    "double latitude_deg",
    "double longitude_deg",
    "double altitude_msl_m",
    "float eph",
    "float epv",
    "float vel_m_s",
    "float vel_n_m_s",
    "float vel_e_m_s",
    "float vel_d_m_s",
    "float cog_rad",
    "uint8_t fix_type",
    "bool vel_ned_valid",
    "uint8_t satellites_used",
)
# msg/ActuatorMotors.msg: control in [-1, 1] (ours [0, 1]), NaN = no motor on that output.
ACTUATOR_MOTORS_CONTROLS = 12
ACTUATOR_MOTORS = _fmt(
    "actuator_motors",
    "uint64_t timestamp",
    "uint64_t timestamp_sample",
    f"float[{ACTUATOR_MOTORS_CONTROLS}] control",
    "uint16_t reversible_flags",
)
# msg/VehicleStatus.msg
VEHICLE_STATUS = _fmt(
    "vehicle_status",
    "uint64_t timestamp",
    "uint64_t armed_time",
    "uint64_t nav_state_timestamp",
    "uint8_t arming_state",
    "uint8_t nav_state",
    "uint8_t hil_state",
    "uint8_t vehicle_type",
    "uint8_t system_type",
    "uint8_t system_id",
    "uint8_t component_id",
    "bool pre_flight_checks_pass",
)
# msg/VehicleLandDetected.msg
VEHICLE_LAND_DETECTED = _fmt(
    "vehicle_land_detected",
    "uint64_t timestamp",
    "bool landed",
)
# msg/HomePosition.msg
HOME_POSITION = _fmt(
    "home_position",
    "uint64_t timestamp",
    "double lat",
    "double lon",
    "float alt",
    "float x",
    "float y",
    "float z",
    "float yaw",
    "bool valid_alt",
    "bool valid_hpos",
    "bool valid_lpos",
)
# msg/EstimatorStatus.msg: solution_status_flags bits as ESTIMATOR_STATUS_FLAGS (see the logger).
ESTIMATOR_STATUS = _fmt(
    "estimator_status",
    "uint64_t timestamp",
    "uint64_t timestamp_sample",
    "uint16_t solution_status_flags",
)
# Ours: the arm and gripper commands the autopilot sends (HIL_ACTUATOR_CONTROLS channels 6..10, PX4
# "Offboard Actuator Set 1..5", in [-1, 1], 0 = the stowed pose; the simulator maps them to joint
# angles and gripper opening, see atdm_sitl/sim/arm_channels.py).
ATDM_ARM_STATUS = _fmt(
    "atdm_arm_status",
    "uint64_t timestamp",
    "float th1_target",
    "float th2_target",
    "float th3_target",
    "float th4_target",
    "float gripper_target",
)

# msg/BatteryStatus.msg (battery 1 of the battery simulator, atdm_sitl/autopilot/battery.py):
# current_a -1 = no current sensor; time_remaining_s and temperature NaN = unknown.
BATTERY_STATUS = _fmt(
    "battery_status",
    "uint64_t timestamp",
    "float voltage_v",
    "float current_a",
    "float discharged_mah",
    "float remaining",
    "float scale",
    "float time_remaining_s",
    "float temperature",
    "uint16_t faults",
    "bool connected",
    "uint8_t cell_count",
    "uint8_t source",
    "uint8_t id",
    "uint8_t warning",
)

# Ours: the arm as the simulator measures it (its HIL arm telemetry, docs/hil-protocol.md; written by
# atdm_sitl/autopilot/arm_log.py). Joint targets are what the simulator derived from the arm channels.
ARM_JOINTS = _fmt(
    "arm_joints",
    "uint64_t timestamp",
    "float th1_target_rad",
    "float th2_target_rad",
    "float th3_target_rad",
    "float th4_target_rad",
    "float gripper_target",
    "float th1_rad",
    "float th2_rad",
    "float th3_rad",
    "float th4_rad",
    "float gripper_opening",
    "float th1_rate_rad_s",
    "float th2_rate_rad_s",
    "float th3_rate_rad_s",
    "float th4_rate_rad_s",
)
#: arm_tendons.tension_n: the cables in atdm_sitl/plant/cables.py CABLE_NAMES order (elbow+, elbow-,
#: pitch+, pitch-, yaw+, yaw-, roll+, roll-); broken_mask bit i = cable i broken.
ARM_CABLES = 8
ARM_TENDONS = _fmt(
    "arm_tendons",
    "uint64_t timestamp",
    f"float[{ARM_CABLES}] tension_n",
    "uint8_t broken_mask",
)
#: arm_drives: per drive role (atdm_sitl/arm/transmission.py ROLES) its current, temperature and
#: alarm word (INNFOS alarm bits / XM430 hardware error bits).
ARM_DRIVES = MessageFormat(
    "arm_drives",
    [Field("uint64_t", "timestamp")]
    + [Field("float", f"{role}_current_a") for role in ROLES]
    + [Field("float", f"{role}_temperature_c") for role in ROLES]
    + [Field("uint32_t", f"{role}_alarm_word") for role in ROLES],
)
#: can_bus: one instance (multi_id) per CAN channel, in the bus layout's order.
CAN_BUS = _fmt(
    "can_bus",
    "uint64_t timestamp",
    "uint32_t error_frames",
    "float load_fraction",
)
#: The arm's topics, in the embedded autopilot's flight.ulg and the session's arm.ulg alike.
ARM_FORMATS: tuple[MessageFormat, ...] = (ARM_JOINTS, ARM_TENDONS, ARM_DRIVES, CAN_BUS)

#: Everything the embedded autopilot's log declares, in the order of its definitions section.
AUTOPILOT_FORMATS: tuple[MessageFormat, ...] = (
    VEHICLE_LOCAL_POSITION,
    VEHICLE_GLOBAL_POSITION,
    VEHICLE_ATTITUDE,
    VEHICLE_ATTITUDE_SETPOINT,
    VEHICLE_RATES_SETPOINT,
    VEHICLE_LOCAL_POSITION_SETPOINT,
    VEHICLE_ANGULAR_VELOCITY,
    SENSOR_COMBINED,
    VEHICLE_AIR_DATA,
    VEHICLE_MAGNETOMETER,
    VEHICLE_GPS_POSITION,
    ACTUATOR_MOTORS,
    VEHICLE_STATUS,
    VEHICLE_LAND_DETECTED,
    HOME_POSITION,
    ESTIMATOR_STATUS,
    ATDM_ARM_STATUS,
    BATTERY_STATUS,
    *ARM_FORMATS,
)
