"""The autopilot's end of PX4's simulator link: a thin TCP client, exactly what PX4 does.

PX4 ``src/modules/simulation/simulator_mavlink/SimulatorMavlink.cpp`` (docs/hil-protocol.md):
- connect() to 127.0.0.1:4560+N, retried until the simulator accepts (each attempt has a deadline);
  TCP_NODELAY; then ONE HEARTBEAT and COMMAND_LONG SET_MESSAGE_INTERVAL(115 HIL_STATE_QUATERNION,
  5000 us) — PX4 asks for ground truth for logging; this flight stack never uses it for flight, so
  its frames are dropped by message id after their CRC check, never decoded.
- The clock is HIL_SENSOR.time_usec (sensor id 0). Each HIL_SENSOR gets exactly one
  HIL_ACTUATOR_CONTROLS with the same time_usec, mode = CUSTOM_MODE_ENABLED | SAFETY_ARMED when
  armed (else CUSTOM_MODE_ENABLED), flags bit 0 = lockstep; all controls 0 while disarmed.
- A frame is written completely or the connection is dropped (a half-written frame would corrupt
  the simulator's parser); a lost simulator is reconnected by calling :meth:`connect` again.

The messages are the value classes of :mod:`atdm_sitl.mavlink.hil_messages`: a decoded HIL_SENSOR
(with its tick's HIL_GPS attached) is the estimator's SensorFrame; the simulator's arm telemetry
(DEBUG_FLOAT_ARRAY, ours: PX4 ignores it) is kept for the flight log (:meth:`HilClient.drain_arm`). Replies to the frames of one read
go out in one send (:meth:`HilClient.queue_reply` + :meth:`HilClient.flush`).
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable

import numpy as np

from atdm_sitl.autopilot.interfaces import AUX_FIRST_CHANNEL, MOTOR_COUNT, ControlOutput
from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.mavlink.hil_messages import (
    ActuatorControls,
    CommandAck,
    CommandLong,
    DebugFloatArray,
    Heartbeat,
    HilGps,
    HilSensor,
    HilStateQuaternion,
)
from atdm_sitl.mavlink.hil_protocol import (
    BASE_PORT,
    CONTROL_CHANNELS,
    FLAG_LOCKSTEP,
    MODE_FLAG_ARMED,
    MODE_FLAG_CUSTOM,
    STATE_QUATERNION_INTERVAL_US,
)
from atdm_sitl.mavlink.stream_io import BusyWait, send_all

_ZERO_CONTROLS = (0.0,) * CONTROL_CHANNELS
_AUX_SLOTS = CONTROL_CHANNELS - AUX_FIRST_CHANNEL
#: Zero padding by length, for channels a ControlOutput leaves out (built once).
_PADS = tuple((0.0,) * n for n in range(CONTROL_CHANNELS + 1))


def actuator_controls(time_us: int, control: ControlOutput | None, armed: bool) -> ActuatorControls:
    """HIL_ACTUATOR_CONTROLS: motors in channels 0..5, aux from 6; zeros when disarmed (PX4).

    Motors are clipped to [0, 1], aux to [-1, 1], and non-finite values become 0 -- with comparisons
    on plain floats, as this runs once per sensor tick.
    """
    mode = MODE_FLAG_CUSTOM | (MODE_FLAG_ARMED if armed else 0)
    if not armed or control is None:
        return ActuatorControls(int(time_us), _ZERO_CONTROLS, mode, FLAG_LOCKSTEP)
    m, a = control.motors, control.aux
    motors = (m.tolist() if isinstance(m, np.ndarray) else [float(v) for v in m])[:MOTOR_COUNT]
    aux = (a.tolist() if isinstance(a, np.ndarray) else [float(v) for v in a])[:_AUX_SLOTS]
    # In range as it is, above the range (finite) to the top, below it (finite) to the bottom, NaN
    # and inf to 0; -0.0 becomes 0.0 as max(0.0, v) would make it.
    inf = math.inf
    motors = [v if 0.0 < v <= 1.0 else (1.0 if 1.0 < v < inf else 0.0) for v in motors]
    aux = [v if -1.0 <= v <= 1.0 else (1.0 if 1.0 < v < inf else (-1.0 if -inf < v < -1.0 else 0.0)) for v in aux]
    controls = (*motors, *_PADS[AUX_FIRST_CHANNEL - len(motors)], *aux, *_PADS[_AUX_SLOTS - len(aux)])
    return ActuatorControls(int(time_us), controls, mode, FLAG_LOCKSTEP)


def _codec(system_id: int, component_id: int, arm_telemetry: bool) -> MavCodec:
    """The link's codec; without ``arm_telemetry`` (nobody logs it) the arm's frames are dropped by
    id after their CRC check, as the ground truth always is."""
    keep = (DebugFloatArray,) if arm_telemetry else ()
    skip = (HilStateQuaternion,) if arm_telemetry else (HilStateQuaternion, DebugFloatArray)
    return MavCodec(system_id, component_id, vocabulary=(HilSensor, HilGps, CommandAck, *keep), skip=skip)


def _handshake() -> tuple[Heartbeat, CommandLong]:
    """What PX4 sends once connected: its HEARTBEAT and the ground-truth interval request."""
    return (
        Heartbeat(
            mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, MODE_FLAG_CUSTOM, 0, mavlink.MAV_STATE_STANDBY
        ),
        CommandLong(
            0,
            0,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            param1=float(HilStateQuaternion.SPEC.msg_id),
            param2=float(STATE_QUATERNION_INTERVAL_US),
        ),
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
        arm_telemetry: bool = True,
    ) -> None:
        """``arm_telemetry``: keep the simulator's arm telemetry (:meth:`drain_arm`); False drops it."""
        self.instance = instance
        self.address = (host, BASE_PORT + instance if port is None else port)
        self._arm_telemetry = arm_telemetry
        self._codec = _codec(instance + 1, 1, arm_telemetry)
        self._out: list[bytes] = []
        self._attempt_timeout_s = attempt_timeout_s
        self._retry_interval_s = retry_interval_s
        self._send_timeout_s = send_timeout_s
        # How receive() waits for the next HIL_SENSOR: polls up to busy_wait_s first (when the
        # simulator runs on another core, see atdm_sitl.mavlink.stream_io), else sleeps in select.
        self._wait = BusyWait(busy_wait_s)
        self._clock = clock
        self._sock: socket.socket | None = None
        self._pending_gps: HilGps | None = None
        #: The simulator's arm telemetry received since the last :meth:`drain_arm` (oldest first).
        self.arm_arrays: list[DebugFloatArray] = []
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
            self._codec = _codec(self._codec.system_id, self._codec.component_id, self._arm_telemetry)  # fresh state
            self._pending_gps = None
            self._out = []
            hello, interval = _handshake()
            self._send(self._codec.encode_value(hello) + self._codec.encode_value(interval))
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

    def receive(self, timeout_s: float) -> list[HilSensor]:
        """The sensor frames that arrived within ``timeout_s``, oldest first (may be empty).

        A HIL_GPS is attached to the HIL_SENSOR it follows in the same burst (the simulator sends
        them together for one tick) or else to the next one. Only sensor and receiver id 0 count
        (PX4's primary instances). A closed peer disconnects us.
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
        frames: list[HilSensor] = []
        last: HilSensor | None = None  # the frame of this read a following HIL_GPS belongs to
        for msg in self._codec.decode(data):
            match msg:
                case HilSensor(sensor_id=0):
                    msg.gps, self._pending_gps = self._pending_gps, None
                    frames.append(msg)
                    last = msg
                case HilSensor():
                    last = None
                case HilGps(gps_id=0):
                    if last is not None:
                        last.gps = msg
                    else:
                        self._pending_gps = msg
                case DebugFloatArray():
                    self.arm_arrays.append(msg)
            # HIL_STATE_QUATERNION (ground truth, skipped by id) and COMMAND_ACK are ignored.
        self.frames_in += len(frames)
        return frames

    def drain_arm(self) -> list[DebugFloatArray]:
        """The arm telemetry received since the last call, oldest first."""
        arrays, self.arm_arrays = self.arm_arrays, []
        return arrays

    def reply(self, time_us: int, control: ControlOutput | None, armed: bool) -> bool:
        """Send the one HIL_ACTUATOR_CONTROLS for the HIL_SENSOR of ``time_us`` (with any queued)."""
        return self.queue_reply(time_us, control, armed) and self.flush()

    def queue_reply(self, time_us: int, control: ControlOutput | None, armed: bool) -> bool:
        """Pack the HIL_ACTUATOR_CONTROLS for ``time_us``; it goes out with the next :meth:`flush`."""
        if self._sock is None:
            return False
        self._out.append(self._codec.encode_value(actuator_controls(time_us, control, armed)))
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
