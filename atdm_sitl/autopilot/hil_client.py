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
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections.abc import Callable

import numpy as np

from atdm_sitl.autopilot.interfaces import MOTOR_COUNT, AUX_FIRST_CHANNEL, ControlOutput, GpsSample, SensorFrame
from atdm_sitl.autopilot.px4_modes import MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_FLAG_SAFETY_ARMED
from atdm_sitl.mavlink.codec import MavCodec, mavlink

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


def gps_sample(msg) -> GpsSample:
    """GpsSample of one HIL_GPS (PX4 reads eph/epv as cm)."""
    return GpsSample(
        time_us=int(msg.time_usec), lat_deg=msg.lat * 1e-7, lon_deg=msg.lon * 1e-7, alt_msl_m=msg.alt * 1e-3,
        velocity_ned_m_s=np.array([msg.vn, msg.ve, msg.vd], dtype=float) * 1e-2,
        eph_m=msg.eph * 1e-2, epv_m=msg.epv * 1e-2, fix_type=int(msg.fix_type),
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
    return mavlink.MAVLink_hil_actuator_controls_message(time_usec=int(time_us), controls=controls, mode=mode,
                                                         flags=FLAG_LOCKSTEP)


class HilClient:
    """TCP client toward the simulator of instance ``instance``. Not thread-safe (the flight core's)."""

    def __init__(self, instance: int, host: str = "127.0.0.1", *, port: int | None = None,
                 attempt_timeout_s: float = 1.0, retry_interval_s: float = 0.2, send_timeout_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.instance = instance
        self.address = (host, BASE_PORT + instance if port is None else port)
        self._codec = MavCodec(instance + 1, 1)
        self._attempt_timeout_s = attempt_timeout_s
        self._retry_interval_s = retry_interval_s
        self._send_timeout_s = send_timeout_s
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
            # From now on the timeout bounds every send (recv only runs after select said readable).
            sock.settimeout(self._send_timeout_s)
            self._sock = sock
            self.connects += 1
            self._codec = MavCodec(self._codec.system_id, self._codec.component_id)  # fresh parser state
            self._pending_gps = None
            hello = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                      MODE_FLAG_CUSTOM_MODE_ENABLED, 0, mavlink.MAV_STATE_STANDBY, 3)
            interval = mavlink.MAVLink_command_long_message(
                0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                float(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION), float(STATE_QUATERNION_INTERVAL_US), 0, 0, 0, 0, 0)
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
        ready, _, _ = select.select([sock], [], [], max(0.0, timeout_s))
        if not ready:
            return []
        try:
            data = sock.recv(65536)
        except (BlockingIOError, InterruptedError, TimeoutError):
            return []
        except OSError:
            self.close()
            return []
        if not data:
            self.close()
            return []
        msgs = self._codec.decode(data)
        frames: list[SensorFrame] = []
        consumed: set[int] = set()
        for i, msg in enumerate(msgs):
            name = msg.get_type()
            if name == "HIL_GPS" and getattr(msg, "id", 0) == 0 and i not in consumed:
                self._pending_gps = gps_sample(msg)
            elif name == "HIL_SENSOR" and getattr(msg, "id", 0) == 0:
                # A GPS that follows this sensor in the same burst belongs to its tick.
                for j in range(i + 1, len(msgs)):
                    nxt = msgs[j]
                    if nxt.get_type() == "HIL_SENSOR":
                        break
                    if nxt.get_type() == "HIL_GPS" and getattr(nxt, "id", 0) == 0:
                        self._pending_gps = gps_sample(nxt)
                        consumed.add(j)
                gps, self._pending_gps = self._pending_gps, None
                frames.append(sensor_frame(msg, gps))
                self.frames_in += 1
            # HIL_STATE_QUATERNION (ground truth) and COMMAND_ACK are deliberately ignored.
        return frames

    def reply(self, time_us: int, control: ControlOutput | None, armed: bool) -> bool:
        """Send the one HIL_ACTUATOR_CONTROLS for the HIL_SENSOR of ``time_us``."""
        if self._sock is None:
            return False
        ok = self._send(self._codec.encode(actuator_controls_message(time_us, control, armed)))
        if ok:
            self.replies_out += 1
        return ok

    def _send(self, data: bytes) -> bool:
        sock = self._sock
        if sock is None:
            return False
        try:
            sock.sendall(data)
        except OSError:
            # Possibly a partial frame on the wire: the stream is unusable, drop it.
            self.close()
            return False
        return True

