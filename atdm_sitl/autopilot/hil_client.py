"""The autopilot's end of PX4's simulator link: a thin TCP client, exactly what PX4 does.

PX4 ``src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp`` (shared/docs/px4-hil-protocol.md):
- connect() to 127.0.0.1:4560+N, retried until the simulator accepts (each attempt has a deadline);
  TCP_NODELAY; then ONE HEARTBEAT and COMMAND_LONG SET_MESSAGE_INTERVAL(115 HIL_STATE_QUATERNION,
  5000 us) — PX4 asks for ground truth for logging; this flight stack never uses it for flight.
- The clock is HIL_SENSOR.time_usec (sensor id 0). Each HIL_SENSOR gets exactly one
  HIL_ACTUATOR_CONTROLS with the same time_usec, mode = CUSTOM_MODE_ENABLED | SAFETY_ARMED when
  armed (else CUSTOM_MODE_ENABLED), flags bit 0 = lockstep; all controls 0 while disarmed.
- A frame is written completely or the connection is dropped (a half-written frame would corrupt
  the simulator's parser); a lost simulator is reconnected by calling :meth:`connect` again.

Decoding (pure functions below): HIL_SENSOR ``fields_updated`` groups count only when all their bits
are set; abs_pressure hPa, temperature degC, mag gauss, FRD body frame. HIL_GPS lat/lon degE7, alt mm
MSL, eph/epv cm, velocities cm/s NED.

Per-tick cost: HIL_SENSOR and HIL_GPS are unpacked by hand (:data:`hil_messages.HIL_SENSOR_DECODER`,
``HIL_GPS_DECODER``; byte-for-byte the same fields as pymavlink, tests/test_hil_fastpath.py), the
ground truth HIL_STATE_QUATERNION that we ask for like PX4 is dropped by message id after its CRC
check, never decoded, and HIL_ACTUATOR_CONTROLS is packed from its wire-order tuple
(:meth:`MavCodec.encode_values`). Replies to the frames of one read go out in one send
(:meth:`HilClient.queue_reply` + :meth:`HilClient.flush`).
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable

import numpy as np

from atdm_sitl.autopilot.interfaces import AUX_FIRST_CHANNEL, MOTOR_COUNT, ControlOutput, GpsSample, SensorFrame
from atdm_sitl.autopilot.px4_modes import MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_FLAG_SAFETY_ARMED
from atdm_sitl.mavlink import hil_messages as hm
from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.mavlink.stream_io import BusyWait, send_all

BASE_PORT = 4560
FIELDS_ACCEL = 0b111
FIELDS_GYRO = 0b111000
FIELDS_MAG = 0b111000000
FIELDS_BARO = 512 | 2048 | 4096
FLAG_LOCKSTEP = 1
#: PX4 asks the simulator for HIL_STATE_QUATERNION (115) every 5000 us.
STATE_QUATERNION_INTERVAL_US = 5000
#: HIL_ACTUATOR_CONTROLS.controls length.
CONTROL_CHANNELS = 16
_ZERO_CONTROLS = (0.0,) * CONTROL_CHANNELS


def sensor_frame(msg, gps: GpsSample | None = None) -> SensorFrame:
    """SensorFrame of one HIL_SENSOR (plus a GPS sample that came with it)."""
    fields = int(msg.fields_updated)
    mag = baro = None
    if fields & FIELDS_MAG == FIELDS_MAG:
        mag = np.array([msg.xmag, msg.ymag, msg.zmag], dtype=float)
    if fields & FIELDS_BARO == FIELDS_BARO:
        baro = (float(msg.abs_pressure), float(msg.temperature), float(msg.pressure_alt))
    return SensorFrame(
        time_us=int(msg.time_usec),
        accel_frd_m_s2=np.array([msg.xacc, msg.yacc, msg.zacc], dtype=float),
        gyro_frd_rad_s=np.array([msg.xgyro, msg.ygyro, msg.zgyro], dtype=float),
        mag_frd_gauss=mag,
        baro_pressure_hpa=None if baro is None else baro[0],
        baro_temperature_c=None if baro is None else baro[1],
        baro_pressure_alt_m=None if baro is None else baro[2],
        gps=gps,
    )


def sensor_frame_fast(s: hm.HilSensor, gps: GpsSample | None = None) -> SensorFrame:
    """SensorFrame of a hand-decoded HIL_SENSOR (same values as :func:`sensor_frame`)."""
    baro = s.baro
    mag = s.mag_frd_gauss
    return SensorFrame(
        s.time_us,
        np.array(s.accel_frd_m_s2),
        np.array(s.gyro_frd_rad_s),
        None if mag is None else np.array(mag),
        None if baro is None else baro[0],
        None if baro is None else baro[1],
        None if baro is None else baro[2],
        gps,
    )


def gps_sample_fast(g: hm.HilGps) -> GpsSample:
    """GpsSample of a hand-decoded HIL_GPS (same values as :func:`gps_sample`)."""
    return GpsSample(
        time_us=g.time_us,
        lat_deg=g.lat_e7 * 1e-7,
        lon_deg=g.lon_e7 * 1e-7,
        alt_msl_m=g.alt_mm * 1e-3,
        velocity_ned_m_s=np.array([g.vn_cm_s, g.ve_cm_s, g.vd_cm_s], dtype=float) * 1e-2,
        eph_m=g.eph_cm * 1e-2,
        epv_m=g.epv_cm * 1e-2,
        fix_type=g.fix_type,
        satellites_visible=g.satellites_visible,
    )


def gps_sample(msg) -> GpsSample:
    """GpsSample of one HIL_GPS (PX4 reads eph/epv as cm)."""
    return GpsSample(
        time_us=int(msg.time_usec),
        lat_deg=msg.lat * 1e-7,
        lon_deg=msg.lon * 1e-7,
        alt_msl_m=msg.alt * 1e-3,
        velocity_ned_m_s=np.array([msg.vn, msg.ve, msg.vd], dtype=float) * 1e-2,
        eph_m=msg.eph * 1e-2,
        epv_m=msg.epv * 1e-2,
        fix_type=int(msg.fix_type),
        satellites_visible=int(msg.satellites_visible),
    )


def actuator_controls_message(time_us: int, control: ControlOutput | None, armed: bool):
    """HIL_ACTUATOR_CONTROLS: motors in channels 0..5, aux from 6; zeros when disarmed (PX4).

    Non-finite values become 0; motors are clipped to [0, 1], aux to [-1, 1]. Plain floats instead
    of numpy here: this runs once per sensor tick and numpy's per-call overhead would dominate.
    """
    controls = [0.0] * CONTROL_CHANNELS
    if armed and control is not None:
        for i, v in enumerate(np.asarray(control.motors, dtype=float).tolist()[:MOTOR_COUNT]):
            controls[i] = min(1.0, max(0.0, v)) if math.isfinite(v) else 0.0
        for i, v in enumerate(np.asarray(control.aux, dtype=float).tolist()[: CONTROL_CHANNELS - AUX_FIRST_CHANNEL]):
            controls[AUX_FIRST_CHANNEL + i] = min(1.0, max(-1.0, v)) if math.isfinite(v) else 0.0
    mode = MODE_FLAG_CUSTOM_MODE_ENABLED | (MODE_FLAG_SAFETY_ARMED if armed else 0)
    return mavlink.MAVLink_hil_actuator_controls_message(
        time_usec=int(time_us), controls=controls, mode=mode, flags=FLAG_LOCKSTEP
    )


def actuator_controls_values(time_us: int, control: ControlOutput | None, armed: bool) -> tuple:
    """:func:`actuator_controls_message`'s payload in wire order (time_usec, flags, controls[16],
    mode), for :meth:`MavCodec.encode_values`: the same bytes without a pymavlink object."""
    mode = MODE_FLAG_CUSTOM_MODE_ENABLED | (MODE_FLAG_SAFETY_ARMED if armed else 0)
    if not armed or control is None:
        return (int(time_us), FLAG_LOCKSTEP, *_ZERO_CONTROLS, mode)
    m, a = control.motors, control.aux
    motors = (m.tolist() if isinstance(m, np.ndarray) else [float(v) for v in m])[:MOTOR_COUNT]
    aux = (a.tolist() if isinstance(a, np.ndarray) else [float(v) for v in a])[: CONTROL_CHANNELS - AUX_FIRST_CHANNEL]
    # The clip of actuator_controls_message in comparisons only (a per-tick path): in range as it
    # is, above the range (finite) to the top, below it (finite) to the bottom, NaN and inf to 0.
    inf = math.inf
    motors = [v if 0.0 < v <= 1.0 else (1.0 if 1.0 < v < inf else 0.0) for v in motors]  # -0.0 -> 0.0 as max(0.0, .)
    aux = [v if -1.0 <= v <= 1.0 else (1.0 if 1.0 < v < inf else (-1.0 if -inf < v < -1.0 else 0.0)) for v in aux]
    pad = CONTROL_CHANNELS - AUX_FIRST_CHANNEL - len(aux)
    return (
        int(time_us),
        FLAG_LOCKSTEP,
        *motors,
        *([0.0] * (AUX_FIRST_CHANNEL - len(motors))),
        *aux,
        *([0.0] * pad),
        mode,
    )


def _codec(system_id: int, component_id: int) -> MavCodec:
    return MavCodec(
        system_id, component_id, fast=(hm.HIL_SENSOR_DECODER, hm.HIL_GPS_DECODER), skip=(hm.HIL_STATE_QUATERNION,)
    )


class HilClient:
    """TCP client toward the simulator of instance ``instance``. Not thread-safe (the flight core's)."""

    def __init__(
        self,
        instance: int,
        host: str = "127.0.0.1",
        *,
        port: int | None = None,
        attempt_timeout_s: float = 1.0,
        retry_interval_s: float = 0.2,
        send_timeout_s: float = 1.0,
        busy_wait_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.instance = instance
        self.address = (host, BASE_PORT + instance if port is None else port)
        self._codec = _codec(instance + 1, 1)
        self._out: list[bytes] = []
        self._attempt_timeout_s = attempt_timeout_s
        self._retry_interval_s = retry_interval_s
        self._send_timeout_s = send_timeout_s
        # How receive() waits for the next HIL_SENSOR: polls up to busy_wait_s first (when the
        # simulator runs on another core, see atdm_sitl.mavlink.stream_io), else sleeps in select.
        self._wait = BusyWait(busy_wait_s)
        self._clock = clock
        self._sock: socket.socket | None = None
        self._pending_gps: GpsSample | None = None
        self.connects = 0
        self.disconnects = 0
        self.frames_in = 0
        self.replies_out = 0

    @property
    def connected(self) -> bool:
        return self._sock is not None

    def connect(self, deadline_s: float) -> bool:
        """Try to connect until ``deadline_s`` (this client's clock). True when connected."""
        while self._sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.settimeout(self._attempt_timeout_s)
            try:
                sock.connect(self.address)
            except OSError:
                sock.close()
                if self._clock() + self._retry_interval_s >= deadline_s:
                    return False
                time.sleep(self._retry_interval_s)
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(False)  # from now on every wait has its own deadline (stream_io)
            self._sock = sock
            self.connects += 1
            self._codec = _codec(self._codec.system_id, self._codec.component_id)  # fresh parser state
            self._pending_gps = None
            self._out = []
            hello = mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_HEXAROTOR,
                mavlink.MAV_AUTOPILOT_PX4,
                MODE_FLAG_CUSTOM_MODE_ENABLED,
                0,
                mavlink.MAV_STATE_STANDBY,
                3,
            )
            interval = mavlink.MAVLink_command_long_message(
                0,
                0,
                mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                0,
                float(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION),
                float(STATE_QUATERNION_INTERVAL_US),
                0,
                0,
                0,
                0,
                0,
            )
            self._send(self._codec.encode(hello) + self._codec.encode(interval))
        return self._sock is not None

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None
                self.disconnects += 1

    def __enter__(self) -> HilClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def receive(self, timeout_s: float) -> list[SensorFrame]:
        """The sensor frames that arrived within ``timeout_s``, oldest first (may be empty).

        A HIL_GPS is attached to the HIL_SENSOR it follows in the same burst (the simulator sends
        them together for one tick) or else to the next one. A closed peer disconnects us.
        """
        sock = self._sock
        if sock is None:
            return []
        data = self._wait.receive(sock, timeout_s)
        if data is None:  # the simulator closed the stream
            self.close()
            return []
        if not data:
            return []
        msgs = self._codec.decode(data)
        frames: list[SensorFrame] = []
        consumed: set[int] = set()
        # Hand-decoded (hm.HilSensor / hm.HilGps) or pymavlink's (a frame the fast path did not take:
        # split across reads, signed, ...), the same rules for both.
        for i, msg in enumerate(msgs):
            if _is_sensor(msg, id_zero=True):
                # A GPS that follows this sensor in the same burst belongs to its tick.
                for j in range(i + 1, len(msgs)):
                    nxt = msgs[j]
                    if _is_sensor(nxt):
                        break
                    if _is_gps(nxt):
                        self._pending_gps = _gps_of(nxt)
                        consumed.add(j)
                gps, self._pending_gps = self._pending_gps, None
                frames.append(sensor_frame_fast(msg, gps) if type(msg) is hm.HilSensor else sensor_frame(msg, gps))
                self.frames_in += 1
            elif i not in consumed and _is_gps(msg):
                self._pending_gps = _gps_of(msg)
            # HIL_STATE_QUATERNION (ground truth) and COMMAND_ACK are deliberately ignored.
        return frames

    def reply(self, time_us: int, control: ControlOutput | None, armed: bool) -> bool:
        """Send the one HIL_ACTUATOR_CONTROLS for the HIL_SENSOR of ``time_us`` (with any queued)."""
        return self.queue_reply(time_us, control, armed) and self.flush()

    def queue_reply(self, time_us: int, control: ControlOutput | None, armed: bool) -> bool:
        """Pack the HIL_ACTUATOR_CONTROLS for ``time_us``; it goes out with the next :meth:`flush`."""
        if self._sock is None:
            return False
        self._out.append(
            self._codec.encode_values(hm.HIL_ACTUATOR_CONTROLS, actuator_controls_values(time_us, control, armed))
        )
        return True

    def flush(self) -> bool:
        """Send the queued replies in one write. False (and disconnected) if the write failed."""
        out, self._out = self._out, []
        if not out:
            return self._sock is not None
        ok = self._send(out[0] if len(out) == 1 else b"".join(out))
        if ok:
            self.replies_out += len(out)
        return ok

    def _send(self, data: bytes) -> bool:
        sock = self._sock
        if sock is None:
            return False
        if send_all(sock, data, self._send_timeout_s) is None:
            # Possibly a partial frame on the wire: the stream is unusable, drop it.
            self.close()
            return False
        return True


def _is_pymavlink(msg, name: str, *, id_zero: bool = False) -> bool:
    """A pymavlink message of type ``name`` (with id 0 when ``id_zero``)."""
    get_type = getattr(msg, "get_type", None)
    return get_type is not None and get_type() == name and (not id_zero or getattr(msg, "id", 0) == 0)


def _is_sensor(msg, *, id_zero: bool = False) -> bool:
    """A HIL_SENSOR, either decoding (of sensor id 0 when ``id_zero``)."""
    if type(msg) is hm.HilSensor:
        return not id_zero or msg.sensor_id == 0
    return _is_pymavlink(msg, "HIL_SENSOR", id_zero=id_zero)


def _is_gps(msg) -> bool:
    """A HIL_GPS of receiver 0, either decoding."""
    if type(msg) is hm.HilGps:
        return msg.gps_id == 0
    return _is_pymavlink(msg, "HIL_GPS", id_zero=True)


def _gps_of(msg) -> GpsSample:
    return gps_sample_fast(msg) if type(msg) is hm.HilGps else gps_sample(msg)
