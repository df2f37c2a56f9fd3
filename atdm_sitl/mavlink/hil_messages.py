"""The HIL vocabulary: one value class per message PX4's simulator link carries, each with its one
encoder (``pack_payload``: the payload in wire order, PX4's units) and its one decoder
(``from_payload``: the unpacked payload tuple), both by hand with the message's struct (same bytes
as pymavlink, tests/test_hil_fastpath.py).

Units on the wire (docs/hil-protocol.md; PX4 ``SimulatorMavlink.cpp``): HIL_SENSOR SI and FRD
(m/s^2, rad/s, gauss), ``abs_pressure`` hPa, ``temperature`` degC; HIL_GPS lat/lon degE7, alt mm
MSL, eph/epv **cm** (PX4: ``eph * 1e-2f``), velocities cm/s, cog cdeg; HIL_STATE_QUATERNION
attitude (w, x, y, z) FRD->NED, lat/lon degE7, alt mm, velocity cm/s, acceleration mG. The values
hold SI units; the encoder converts (rounding, clipping to the field's range), the decoder scales
back.

Each class's ``SPEC`` is its message's layout (from pymavlink's class) and ``_pack`` that layout's
``pack``, looked up once. Mutable slotted classes: one or more are built per tick on both ends, and
the receiver of a HIL_SENSOR attaches the tick's HIL_GPS to it before handing it on; nobody changes
one after that. ``eq=False`` where a field is a numpy array (``==`` of arrays has no single truth
value).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from atdm_sitl.errors import ProtocolError
from atdm_sitl.mavlink.codec import FrameSpec, frame_spec, mavlink
from atdm_sitl.mavlink.hil_protocol import (
    FIELDS_ACCEL,
    FIELDS_BARO,
    FIELDS_GYRO,
    FIELDS_MAG,
    FLAG_LOCKSTEP,
    FLOAT_ARRAY_LEN,
    G0_M_S2,
    MODE_FLAG_ARMED,
)

__all__ = [
    "HIL_VOCABULARY",
    "ActuatorControls",
    "CommandAck",
    "CommandLong",
    "DebugFloatArray",
    "Heartbeat",
    "HilGps",
    "HilSensor",
    "HilStateQuaternion",
    "MessageIntervalRequest",
    "command_ack",
    "message_interval_request",
]

_INT16_MAX = 32767
#: HIL_GPS eph/epv/vel are uint16 with 65535 = unknown: a known value stays at most 65534.
_UINT16_KNOWN_MAX = 65534
_UINT16_MAX = 65535
_SENSOR_GROUPS = FIELDS_ACCEL | FIELDS_GYRO


def _clip_int(value: float, limit: int = _INT16_MAX) -> int:
    v = round(value)  # an int (a NaN raises, as it must not reach the wire)
    return limit if v > limit else -limit if v < -limit else v


@dataclass(slots=True, eq=False)
class HilSensor:
    """HIL_SENSOR (simulator -> flight stack, the flight stack's clock): one IMU sample, plus mag and
    baro when they updated. ``mag_frd_gauss`` / ``baro_*`` are None unless their ``fields_updated``
    group is set in full (PX4's rule; the encoder sets a group iff its values are given).

    ``gps`` is not part of the message: the receiver attaches the HIL_GPS that came with this tick
    (the estimator's frame is one HIL_SENSOR with its GPS). ``sensor_id`` 0 drives PX4's lockstep
    clock; ``time_us`` must be > 0 and strictly increasing. diff_pressure (an airspeed sensor) is
    neither sent (0) nor kept: a multicopter has none.
    """

    SPEC: ClassVar[FrameSpec] = frame_spec(mavlink.MAVLink_hil_sensor_message)
    _pack: ClassVar[Callable[..., bytes]] = SPEC.payload.pack

    time_us: int
    accel_frd_m_s2: np.ndarray
    gyro_frd_rad_s: np.ndarray
    mag_frd_gauss: np.ndarray | None = None
    baro_pressure_hpa: float | None = None
    baro_temperature_c: float | None = None
    baro_pressure_alt_m: float | None = None
    gps: HilGps | None = None
    sensor_id: int = 0

    def pack_payload(self) -> bytes:
        """Wire order: time_usec, xacc, yacc, zacc, xgyro, ygyro, zgyro, xmag, ymag, zmag,
        abs_pressure, diff_pressure, pressure_alt, temperature, fields_updated, id."""
        if self.time_us <= 0:
            raise ProtocolError(f"HIL_SENSOR time_usec must be > 0 (it is PX4's clock), got {self.time_us}")
        fields = _SENSOR_GROUPS
        xacc, yacc, zacc = self.accel_frd_m_s2.tolist()
        xgyro, ygyro, zgyro = self.gyro_frd_rad_s.tolist()
        mag = self.mag_frd_gauss
        if mag is None:
            xmag = ymag = zmag = 0.0
        else:
            fields |= FIELDS_MAG
            xmag, ymag, zmag = mag.tolist()
        if self.baro_pressure_hpa is None:
            abs_pressure = pressure_alt = temperature = 0.0
        else:
            fields |= FIELDS_BARO
            abs_pressure = float(self.baro_pressure_hpa)
            # One barometer reading sets all three fields (sensors/baro.py).
            pressure_alt = float(self.baro_pressure_alt_m)  # type: ignore[arg-type]
            temperature = float(self.baro_temperature_c)  # type: ignore[arg-type]
        return self._pack(
            int(self.time_us),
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
            self.sensor_id,
        )

    @staticmethod
    def from_payload(v: tuple, system_id: int = 0, component_id: int = 0) -> HilSensor:
        f = v[14]
        mag = np.array(v[7:10]) if f & FIELDS_MAG == FIELDS_MAG else None
        if f & FIELDS_BARO == FIELDS_BARO:
            return HilSensor(v[0], np.array(v[1:4]), np.array(v[4:7]), mag, v[10], v[13], v[12], None, v[15])
        return HilSensor(v[0], np.array(v[1:4]), np.array(v[4:7]), mag, None, None, None, None, v[15])


@dataclass(slots=True, eq=False)
class HilGps:
    """HIL_GPS (simulator -> flight stack): one fix. Altitude MSL; ``eph_m``/``epv_m`` 1-sigma
    accuracies (cm on the wire); velocity NED; ``fix_type`` as GPS_FIX_TYPE (3 = 3D).

    The message's ``vel`` and ``cog`` are by definition the horizontal speed and direction of
    ``velocity_ned_m_s``: the encoder derives them, the decoder does not keep them. ``yaw`` is sent 0
    (not available: a single-antenna receiver) and not kept.
    """

    SPEC: ClassVar[FrameSpec] = frame_spec(mavlink.MAVLink_hil_gps_message)
    _pack: ClassVar[Callable[..., bytes]] = SPEC.payload.pack

    time_us: int
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    velocity_ned_m_s: np.ndarray
    eph_m: float
    epv_m: float
    fix_type: int
    satellites_visible: int
    gps_id: int = 0

    def pack_payload(self) -> bytes:
        """Wire order: time_usec, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, fix_type,
        satellites_visible, id, yaw."""
        vn, ve, vd = self.velocity_ned_m_s.tolist()
        ground_speed = math.hypot(vn, ve)
        cog_cdeg = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0)) % 36000
        return self._pack(
            int(self.time_us),
            int(round(self.lat_deg * 1e7)),
            int(round(self.lon_deg * 1e7)),
            int(round(self.alt_msl_m * 1000.0)),
            min(_UINT16_KNOWN_MAX, max(1, int(round(self.eph_m * 100.0)))),
            min(_UINT16_KNOWN_MAX, max(1, int(round(self.epv_m * 100.0)))),
            min(_UINT16_KNOWN_MAX, int(round(ground_speed * 100.0))),
            _clip_int(vn * 100.0),
            _clip_int(ve * 100.0),
            _clip_int(vd * 100.0),
            cog_cdeg,
            int(self.fix_type),
            int(self.satellites_visible),
            self.gps_id,
            0,
        )

    @staticmethod
    def from_payload(v: tuple, system_id: int = 0, component_id: int = 0) -> HilGps:
        return HilGps(
            v[0],
            v[1] * 1e-7,
            v[2] * 1e-7,
            v[3] * 1e-3,
            np.array(v[7:10], dtype=float) * 1e-2,
            v[4] * 1e-2,
            v[5] * 1e-2,
            v[11],
            v[12],
            v[13],
        )


@dataclass(slots=True)
class HilStateQuaternion:
    """HIL_STATE_QUATERNION (simulator -> flight stack): ground truth, which PX4 logs as its
    ``*_groundtruth`` topics and never flies on. Vectors are plain float sequences (the sender converts
    once; nobody computes with them): attitude (w, x, y, z) FRD->NED, body rates, WGS-84 position,
    NED velocity and kinematic acceleration (mG on the wire), indicated and true airspeed."""

    SPEC: ClassVar[FrameSpec] = frame_spec(mavlink.MAVLink_hil_state_quaternion_message)
    _pack: ClassVar[Callable[..., bytes]] = SPEC.payload.pack

    time_us: int
    quat_ned_frd: Sequence[float]
    angular_velocity_frd_rad_s: Sequence[float]
    lat_deg: float
    lon_deg: float
    alt_m: float
    velocity_ned_m_s: Sequence[float]
    ind_airspeed_m_s: float
    true_airspeed_m_s: float
    acceleration_ned_m_s2: Sequence[float]

    def pack_payload(self) -> bytes:
        """Wire order: time_usec, attitude (w, x, y, z), roll/pitch/yaw speed, lat, lon, alt, vx, vy,
        vz, ind_airspeed, true_airspeed, xacc, yacc, zacc."""
        vn, ve, vd = self.velocity_ned_m_s
        an, ae, ad = self.acceleration_ned_m_s2
        return self._pack(
            int(self.time_us),
            *self.quat_ned_frd,
            *self.angular_velocity_frd_rad_s,
            round(self.lat_deg * 1e7),
            round(self.lon_deg * 1e7),
            round(self.alt_m * 1000.0),
            _clip_int(vn * 100.0),
            _clip_int(ve * 100.0),
            _clip_int(vd * 100.0),
            min(_UINT16_MAX, round(self.ind_airspeed_m_s * 100.0)),
            min(_UINT16_MAX, round(self.true_airspeed_m_s * 100.0)),
            _clip_int(an / G0_M_S2 * 1000.0),
            _clip_int(ae / G0_M_S2 * 1000.0),
            _clip_int(ad / G0_M_S2 * 1000.0),
        )

    @staticmethod
    def from_payload(v: tuple, system_id: int = 0, component_id: int = 0) -> HilStateQuaternion:
        mg = 1e-3 * G0_M_S2
        return HilStateQuaternion(
            v[0],
            v[1:5],
            v[5:8],
            v[8] * 1e-7,
            v[9] * 1e-7,
            v[10] * 1e-3,
            (v[11] * 1e-2, v[12] * 1e-2, v[13] * 1e-2),
            v[14] * 1e-2,
            v[15] * 1e-2,
            (v[16] * mg, v[17] * mg, v[18] * mg),
        )


@dataclass(slots=True, eq=False, init=False)
class ActuatorControls:
    """HIL_ACTUATOR_CONTROLS (flight stack -> simulator): the reply to one HIL_SENSOR.

    ``controls`` are the 16 output channels: motors in [0, 1], servos and offboard actuators in
    [-1, 1], NaN possible for unassigned outputs; decoded as a float array (the simulator maps
    channels with numpy), sent from any sequence of 16 floats. ``time_us`` equals the HIL_SENSOR
    time the flight stack last consumed (its clock) when lockstep is on. ``armed`` and ``lockstep``
    are ``mode``'s and ``flags``' bits, set by the constructor and kept as fields for the per-tick
    reader.
    """

    SPEC: ClassVar[FrameSpec] = frame_spec(mavlink.MAVLink_hil_actuator_controls_message)
    _pack: ClassVar[Callable[..., bytes]] = SPEC.payload.pack

    time_us: int
    controls: np.ndarray | Sequence[float]
    mode: int
    flags: int
    armed: bool
    lockstep: bool

    def __init__(self, time_us: int, controls: np.ndarray | Sequence[float], mode: int, flags: int) -> None:
        self.time_us, self.controls, self.mode, self.flags = time_us, controls, mode, flags
        self.armed = mode & MODE_FLAG_ARMED != 0
        self.lockstep = flags & FLAG_LOCKSTEP != 0

    def pack_payload(self) -> bytes:
        """Wire order: time_usec, flags, controls[16], mode."""
        return self._pack(self.time_us, self.flags, *self.controls, self.mode)

    @staticmethod
    def from_payload(v: tuple, system_id: int = 0, component_id: int = 0) -> ActuatorControls:
        return ActuatorControls(v[0], np.array(v[2:18]), v[18], v[1])


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """HEARTBEAT: PX4 sends one when its simulator link connects (MAV_TYPE, MAV_AUTOPILOT,
    MAV_MODE_FLAG bits, custom mode, MAV_STATE, MAVLink version 3)."""

    SPEC: ClassVar[FrameSpec] = frame_spec(mavlink.MAVLink_heartbeat_message)
    _pack: ClassVar[Callable[..., bytes]] = SPEC.payload.pack

    type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int
    mavlink_version: int = 3

    def pack_payload(self) -> bytes:
        """Wire order: custom_mode, type, autopilot, base_mode, system_status, mavlink_version."""
        return self._pack(
            self.custom_mode, self.type, self.autopilot, self.base_mode, self.system_status, self.mavlink_version
        )

    @staticmethod
    def from_payload(v: tuple, system_id: int = 0, component_id: int = 0) -> Heartbeat:
        return Heartbeat(v[1], v[2], v[3], v[0], v[4], v[5])


@dataclass(frozen=True, slots=True)
class CommandLong:
    """COMMAND_LONG: on this link PX4's SET_MESSAGE_INTERVAL request for ground truth (see
    :func:`message_interval_request`). ``source_system``/``source_component`` are the sender's ids
    from the frame header (decoded, for the acknowledgement; the encoder stamps its codec's own)."""

    SPEC: ClassVar[FrameSpec] = frame_spec(mavlink.MAVLink_command_long_message)
    _pack: ClassVar[Callable[..., bytes]] = SPEC.payload.pack

    target_system: int
    target_component: int
    command: int
    confirmation: int = 0
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    param5: float = 0.0
    param6: float = 0.0
    param7: float = 0.0
    source_system: int = 0
    source_component: int = 0

    def pack_payload(self) -> bytes:
        """Wire order: param1..param7, command, target_system, target_component, confirmation."""
        return self._pack(
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.param5,
            self.param6,
            self.param7,
            self.command,
            self.target_system,
            self.target_component,
            self.confirmation,
        )

    @staticmethod
    def from_payload(v: tuple, system_id: int = 0, component_id: int = 0) -> CommandLong:
        return CommandLong(v[8], v[9], v[7], v[10], v[0], v[1], v[2], v[3], v[4], v[5], v[6], system_id, component_id)


@dataclass(frozen=True, slots=True)
class CommandAck:
    """COMMAND_ACK: the simulator's answer to a COMMAND_LONG (MAV_RESULT)."""

    SPEC: ClassVar[FrameSpec] = frame_spec(mavlink.MAVLink_command_ack_message)
    _pack: ClassVar[Callable[..., bytes]] = SPEC.payload.pack

    command: int
    result: int
    progress: int = 0
    result_param2: int = 0
    target_system: int = 0
    target_component: int = 0

    def pack_payload(self) -> bytes:
        """Wire order: command, result, progress, result_param2, target_system, target_component."""
        return self._pack(
            self.command, self.result, self.progress, self.result_param2, self.target_system, self.target_component
        )

    @staticmethod
    def from_payload(v: tuple, system_id: int = 0, component_id: int = 0) -> CommandAck:
        return CommandAck(*v)


@dataclass(slots=True, eq=False)
class DebugFloatArray:
    """DEBUG_FLOAT_ARRAY (simulator -> flight stack): one array of the simulator's arm telemetry
    (layout: :mod:`atdm_sitl.mavlink.hil_protocol`, ``ARM_*`` / ``DRIVES_*``), stamped with the
    simulation time. ``data``: up to FLOAT_ARRAY_LEN floats, sent NaN-padded, decoded as all of them."""

    SPEC: ClassVar[FrameSpec] = frame_spec(mavlink.MAVLink_debug_float_array_message)
    _pack: ClassVar[Callable[..., bytes]] = SPEC.payload.pack

    time_us: int
    array_id: int
    name: str
    data: Sequence[float]

    def pack_payload(self) -> bytes:
        """Wire order: time_usec, array_id, name (char[10]), data[58]."""
        data = self.data
        if len(data) > FLOAT_ARRAY_LEN:
            raise ProtocolError(f"DEBUG_FLOAT_ARRAY holds {FLOAT_ARRAY_LEN} floats, got {len(data)}")
        return self._pack(
            int(self.time_us), self.array_id, self.name.encode("ascii"), *data, *_NAN_PADS[FLOAT_ARRAY_LEN - len(data)]
        )

    @staticmethod
    def from_payload(v: tuple, system_id: int = 0, component_id: int = 0) -> DebugFloatArray:
        return DebugFloatArray(v[0], v[1], v[2].rstrip(b"\0").decode("ascii", "replace"), v[3:])


_NAN_PADS = tuple((math.nan,) * n for n in range(FLOAT_ARRAY_LEN + 1))

#: Every value class of the simulator link (what either end may receive).
HIL_VOCABULARY = (
    HilSensor,
    HilGps,
    HilStateQuaternion,
    ActuatorControls,
    Heartbeat,
    CommandLong,
    CommandAck,
    DebugFloatArray,
)


@dataclass(frozen=True, slots=True)
class MessageIntervalRequest:
    """MAV_CMD_SET_MESSAGE_INTERVAL: ``interval_us`` > 0 a period, -1 disable, 0 default rate."""

    message_id: int
    interval_us: int


def message_interval_request(cmd: CommandLong) -> MessageIntervalRequest | None:
    """The request a COMMAND_LONG carries, or None if it is another command."""
    if cmd.command != mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
        return None
    if not (math.isfinite(cmd.param1) and math.isfinite(cmd.param2)):
        return None  # NaN/inf from a hostile or broken peer: no request (answered UNSUPPORTED), not a crash
    return MessageIntervalRequest(message_id=int(cmd.param1), interval_us=int(cmd.param2))


def command_ack(cmd: CommandLong, accepted: bool) -> CommandAck:
    """The acknowledgement of ``cmd``, addressed to its sender."""
    result = mavlink.MAV_RESULT_ACCEPTED if accepted else mavlink.MAV_RESULT_UNSUPPORTED
    return CommandAck(cmd.command, result, 0, 0, cmd.source_system, cmd.source_component)
