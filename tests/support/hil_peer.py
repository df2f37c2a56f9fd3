"""A scripted PX4-like flight stack for the HIL tests: a real TCP client speaking our MavCodec.

It does what PX4's ``simulator_mavlink`` does on connect (one HEARTBEAT, then
COMMAND_LONG SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION, 5000 us)) and then answers HIL_SENSOR
messages according to a script: a policy function decides, per received HIL_SENSOR, whether to reply
with HIL_ACTUATOR_CONTROLS (time_usec = that sensor's time, like PX4 under lockstep), to stay silent,
to send garbage, or to hang up. It records everything it received for the assertions.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.mavlink.hil_protocol import (
    CONTROL_CHANNELS,
    FLAG_LOCKSTEP,
    MODE_FLAG_ARMED,
    MODE_FLAG_CUSTOM,
    STATE_QUATERNION_INTERVAL_US,
)

REPLY, SILENT, HANG_UP = "reply", "silent", "hang_up"


@dataclass
class PeerLog:
    sensors: list = field(default_factory=list)
    gps: list = field(default_factory=list)
    ground_truth: list = field(default_factory=list)
    #: For each ground truth message: how many HIL_SENSOR had arrived before it (stream order).
    ground_truth_after_sensors: list = field(default_factory=list)
    acks: list = field(default_factory=list)
    #: The simulator's arm telemetry (DEBUG_FLOAT_ARRAY), as pymavlink decoded it.
    arm: list = field(default_factory=list)
    replies: int = 0


def hover_controls(hover: float = 0.666, arm_channels: np.ndarray | None = None) -> np.ndarray:
    c = np.zeros(CONTROL_CHANNELS)
    c[:6] = hover
    if arm_channels is not None:
        c[6 : 6 + len(arm_channels)] = arm_channels
    return c


class ScriptedPeer(threading.Thread):
    """Connects to 127.0.0.1:port and follows ``policy(index, hil_sensor_msg) -> action``.

    ``controls(index, msg)`` gives the 16 controls of each reply; ``armed`` sets mode 129 vs 1.
    ``garbage_every`` > 0 writes random bytes between replies. Stops after ``max_sensors`` or on
    ``stop()``; every socket wait has a timeout.
    """

    def __init__(
        self,
        port: int,
        policy: Callable[[int, object], str],
        *,
        controls: Callable[[int, object], np.ndarray] = lambda i, m: hover_controls(),
        armed: bool = True,
        lockstep_flag: bool = True,
        garbage_every: int = 0,
        max_sensors: int = 10**9,
        seed: int = 0,
        connect_timeout_s: float = 5.0,
        start_delay_s: float = 0.0,
    ) -> None:
        super().__init__(daemon=True)
        self.port, self.policy, self.controls = port, policy, controls
        self.armed, self.lockstep_flag, self.garbage_every = armed, lockstep_flag, garbage_every
        self.max_sensors = max_sensors
        self.connect_timeout_s = connect_timeout_s
        self.start_delay_s = start_delay_s
        self.codec = MavCodec(system_id=1, component_id=1)
        self.log = PeerLog()
        self.error: BaseException | None = None
        self._stop_event = threading.Event()
        self._rng = np.random.default_rng(seed)
        self.garbage_bytes_sent = 0
        #: time_usec of HIL_SENSORs that arrived before this peer had answered the previous one. Legit
        #: in free-run (before the simulator has seen the first reply); a breach of lockstep after.
        self.early_times_us: list[int] = []

    def stop(self) -> None:
        self._stop_event.set()

    def run(self) -> None:
        try:
            self._run()
        except BaseException as exc:
            self.error = exc

    def _connect(self) -> socket.socket:
        deadline = time.monotonic() + self.connect_timeout_s
        while True:  # PX4 retries connect() until the simulator listens
            try:
                s = socket.create_connection(("127.0.0.1", self.port), timeout=1.0)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return s
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.01)

    def _run(self) -> None:
        if self._stop_event.wait(self.start_delay_s):
            return
        sock = self._connect()
        sock.settimeout(0.05)
        try:
            hb = mavlink.MAVLink_heartbeat_message(
                type=mavlink.MAV_TYPE_GENERIC,
                autopilot=12,
                base_mode=0,
                custom_mode=0,
                system_status=0,
                mavlink_version=3,
            )
            req = mavlink.MAVLink_command_long_message(
                target_system=0,
                target_component=0,
                command=mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                confirmation=0,
                param1=float(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION),
                param2=float(STATE_QUATERNION_INTERVAL_US),
                param3=0,
                param4=0,
                param5=0,
                param6=0,
                param7=0,
            )
            sock.sendall(self.codec.encode(hb) + self.codec.encode(req))
            index = 0
            while not self._stop_event.is_set() and index < self.max_sensors:
                try:
                    data = sock.recv(65536)
                except TimeoutError:
                    continue
                if not data:
                    return
                answered_in_batch = False
                for msg in self.codec.decode(data):
                    kind = msg.get_type()
                    if kind == "HIL_GPS":
                        self.log.gps.append(msg)
                    elif kind == "HIL_STATE_QUATERNION":
                        self.log.ground_truth.append(msg)
                        self.log.ground_truth_after_sensors.append(len(self.log.sensors))
                    elif kind == "COMMAND_ACK":
                        self.log.acks.append(msg)
                    elif kind == "DEBUG_FLOAT_ARRAY":
                        self.log.arm.append(msg)
                    elif kind == "HIL_SENSOR":
                        self.log.sensors.append(msg)
                        if answered_in_batch:
                            self.early_times_us.append(msg.time_usec)
                        action = self.policy(index, msg)
                        if action == HANG_UP:
                            return
                        if action == REPLY:
                            self._reply(sock, index, msg)
                            answered_in_batch = True
                        index += 1
        finally:
            sock.close()

    def _reply(self, sock: socket.socket, index: int, msg) -> None:
        mode = MODE_FLAG_CUSTOM | (MODE_FLAG_ARMED if self.armed else 0)
        controls = self.controls(index, msg) if self.armed else np.zeros(CONTROL_CHANNELS)
        out = self.codec.encode(
            mavlink.MAVLink_hil_actuator_controls_message(
                time_usec=msg.time_usec,
                controls=[float(c) for c in controls],
                mode=mode,
                flags=FLAG_LOCKSTEP if self.lockstep_flag else 0,
            )
        )
        if self.garbage_every and index % self.garbage_every == 0:
            junk = (
                self._rng.integers(0, 256, size=37, dtype=np.uint8)
                .tobytes()
                .replace(b"\xfd", b"\x00")
                .replace(b"\xfe", b"\x00")
            )
            self.garbage_bytes_sent += len(junk)
            out = junk + out
        sock.sendall(out)
        self.log.replies += 1
