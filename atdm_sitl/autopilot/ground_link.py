"""The ground link: MAVLink 2 over UDP toward MAVSDK (API, 14540+N) and a ground station (14550+N),
and the onboard stream of estimate and setpoints to 14030+N (:mod:`.onboard_stream`).

Runs in its own thread on the WALL clock: MAVSDK's timeouts (heartbeat loss after 3 s, command
retries, mission re-requests) are wall-clock, so heartbeats and answers must keep coming while
the simulation is paused or slow. The flight core is reached only through thread-safe calls that
return at once (:class:`~atdm_sitl.autopilot.commander.Commander`, :class:`ParamStore`) and
through :class:`FlightTelemetry` snapshots the app publishes.

Identity and facts (docs/mavlink-ground-link.md, checked in MAVSDK's
``core/system_impl.cpp``, ``plugins/telemetry/telemetry_impl.cpp``, ``core/mavlink_parameter_client.cpp``):
- sysid N+1, compid 1 (MAVSDK only treats compid 1 as the autopilot); our socket is bound to
  127.0.0.1 on an ephemeral port; we send to 127.0.0.1:14540+N and :14550+N and to every peer
  that has sent us something (MAVSDK ``udpin`` answers the source address).
- HEARTBEAT 1 Hz, also every second of simulation time (faster than real time) and at once when
  the arming state or the mode changes: MAV_TYPE_HEXAROTOR, MAV_AUTOPILOT_PX4 (MAVSDK decodes
  flight modes only for PX4/ArduPilot), base_mode custom | armed, PX4 custom_mode.
- SYS_STATUS: MAVSDK's health: gyro/accel/mag from the sensor bits, global AND local position
  from the GPS bit (present & enabled & healthy), "armable" from PREARM_CHECK; receiving
  LOCAL_POSITION_NED also sets local-position health, so it is sent only while valid. Its battery
  fields and BATTERY_STATUS (MAVSDK's ``telemetry.battery()``) carry the battery simulator's reading.
- COMMAND_ACK from 1/1 at once; commands are idempotent (MAVSDK retries); unknown ->
  UNSUPPORTED; refusals come with a STATUSTEXT.
- Parameters use PX4's bytewise encoding (see :mod:`atdm_sitl.autopilot.params`).

With a :class:`~atdm_sitl.mavlink.tlog.TlogWriter` every frame the link sends and every frame it
parses goes into that telemetry log, one record per frame, stamped with the wall time it was seen
(what QGroundControl would have logged on this link).
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from atdm_sitl.autopilot import commander as cm
from atdm_sitl.autopilot.commands import (
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_TEMPORARILY_REJECTED,
    RESULT_UNSUPPORTED,
    SEVERITY_WARNING,
    CommandRequest,
    CommandResult,
    MissionItemReached,
    StatusText,
    VehicleStatus,
)
from atdm_sitl.autopilot.flight_tasks import ManualInput
from atdm_sitl.autopilot.mavlink_streams import (
    FlightTelemetry,
    autopilot_version,
    mission_current,
    param_value,
    statustext,
    stream_message,
)
from atdm_sitl.autopilot.mission import MissionServer
from atdm_sitl.autopilot.navigator import HomePosition
from atdm_sitl.autopilot.onboard_stream import OnboardStream, onboard_port
from atdm_sitl.autopilot.params import ParamStore, decode_wire_value
from atdm_sitl.errors import LinkError
from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.mavlink.tlog import TlogWriter

log = logging.getLogger(__name__)

API_BASE_PORT = 14540
GCS_BASE_PORT = 14550
AUTOPILOT_COMPONENT_ID = 1

# Commands the link answers itself.
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512

#: Default stream rates (Hz) of the messages sent unasked: PX4's "normal" UDP profile magnitudes.
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 20.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 5.0,
}
#: HEARTBEAT also goes out after this much SIMULATION time (us; PX4's 1 Hz on its lockstep clock).
HEARTBEAT_SIM_INTERVAL_US = 1_000_000
#: Loop period bound: how late a due stream or a re-request may be (s).
TICK_S = 0.01
#: Peers silent for this long are no longer sent to (s).
PEER_TIMEOUT_S = 10.0
#: Without a new sensor frame for this long (wall clock) SYS_STATUS reports nothing healthy (s).
SENSOR_TIMEOUT_S = 2.0
#: MANUAL_CONTROL older than this counts as lost (s, wall clock; PX4 COM_RC_LOSS_T default 0.5 s).
MANUAL_TIMEOUT_S = 0.5


@dataclass(slots=True)
class LinkStats:
    messages_in: int = 0
    messages_out: int = 0
    send_errors: int = 0
    errors: int = 0
    commands: dict[int, int] = field(default_factory=dict)


class GroundLink:
    """One vehicle's MAVLink ground link. ``start()`` spawns the thread; ``close()`` stops it.

    ``telemetry`` is called from the link thread and must return the latest FlightTelemetry
    without blocking (the app stores a frozen snapshot in an attribute); so must
    ``attitude_setpoint`` (the controller's, w x y z, or None) for the onboard stream.
    """

    def __init__(
        self,
        instance: int,
        commander: cm.Commander,
        params: ParamStore,
        *,
        telemetry: Callable[[], FlightTelemetry] = FlightTelemetry,
        attitude_setpoint: Callable[[], object] = lambda: None,
        host: str = "127.0.0.1",
        clock: Callable[[], float] = time.monotonic,
        tlog: TlogWriter | None = None,
    ) -> None:
        if not 0 <= instance <= 253:
            raise LinkError(f"instance must be 0..253 (sysid = instance + 1), got {instance}")
        self.instance = instance
        self.system_id = instance + 1
        self._commander = commander
        self._params = params
        self._telemetry = telemetry
        self._clock = clock
        self._tlog = tlog
        self._codec = MavCodec(self.system_id, AUTOPILOT_COMPONENT_ID)
        self._mission = MissionServer(self.system_id, AUTOPILOT_COMPONENT_ID)
        self._destinations = [(host, API_BASE_PORT + instance), (host, GCS_BASE_PORT + instance)]
        self._peers: dict[tuple[str, int], float] = {}
        self._onboard = OnboardStream(attitude_setpoint)
        self._onboard_address = (host, onboard_port(instance))
        # Its own socket, like PX4's own instance for the link: the ICMP "port unreachable" of a
        # stream nobody listens to would otherwise fail the next send of this one (a COMMAND_ACK).
        self._onboard_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._onboard_sock.bind((host, 0))
        # ... and its own sequence numbers, as each of PX4's MAVLink instances counts its own: a reader
        # of the ground link (its telemetry log) sees no gap for frames that went to another link.
        self._onboard_codec = MavCodec(self.system_id, AUTOPILOT_COMPONENT_ID)
        self._onboard_sock.setblocking(False)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, 0))
        self._sock.setblocking(False)
        self._intervals_s = {mid: 1.0 / hz for mid, hz in DEFAULT_RATES_HZ.items()}
        self._next_due = {mid: 0.0 for mid in self._intervals_s}
        self._last_mission_current: tuple[int, int, int] | None = None
        self._last_heartbeat_key: tuple | None = None
        self._heartbeat_sim_us = 0
        self._last_home: HomePosition | None = None
        self._manual_at: float | None = None
        self._last_sim_time_us = -1
        self._sim_time_moved_at = clock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.stats = LinkStats()
        self._boot_wall = clock()

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    # ---- lifecycle -------------------------------------------------------------------------------
    def start(self) -> GroundLink:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"ground-link-{self.instance}", daemon=True)
            self._thread.start()
        return self

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=timeout_s)
            if self._thread.is_alive():
                raise LinkError(f"ground link thread did not stop within {timeout_s} s")
            self._thread = None
        self._sock.close()
        self._onboard_sock.close()

    def __enter__(self) -> GroundLink:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- the loop --------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            now = self._clock()
            due = min(min(self._next_due.values(), default=now + TICK_S), self._onboard.next_due())
            wait = max(0.0, min(TICK_S, due - now))
            readable, _, _ = select.select([self._sock], [], [], wait)
            try:
                if readable:
                    self._receive_all()
                self.tick(self._clock())
            except Exception:
                # A dead link thread would look like a lost vehicle to MAVSDK (no heartbeats); log
                # the bug with its traceback, count it, and keep serving.
                self.stats.errors += 1
                log.exception("ground link %d: error while handling MAVLink", self.instance)

    def _receive_all(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:
                # ICMP port unreachable from a destination nobody listens on (e.g. no GCS on
                # 14550+N): harmless for UDP, keep reading.
                continue
            now = self._clock()
            self._peers[addr] = now
            for msg in self._codec.decode(data):
                self.stats.messages_in += 1
                if self._tlog is not None:
                    self._tlog.write(time.time_ns() // 1000, bytes(msg.get_msgbuf()))
                for reply in self.handle(msg, now):
                    self._send(reply, addr)

    def tick(self, now: float) -> None:
        """Periodic work: streams due, mission re-requests, commander events."""
        if self._manual_at is not None and now - self._manual_at > MANUAL_TIMEOUT_S:
            self._manual_at = None
            self._commander.set_manual_input(None)  # sticks lost: centred, i.e. hold
        for reply in self._mission.poll(now):
            self._send_to_partner(reply)
        status = self._commander.status()
        if status.time_us != self._last_sim_time_us:
            self._last_sim_time_us, self._sim_time_moved_at = status.time_us, now
        for event in self._commander.drain_events():
            if isinstance(event, MissionItemReached):
                self._broadcast(mavlink.MAVLink_mission_item_reached_message(event.seq))
            elif isinstance(event, StatusText):
                self._broadcast(statustext(event.severity, event.text))
        if status.home is not None and status.home is not self._last_home:
            # A new home (first fix, every arming): at once, MAVSDK's "home ok" health waits for it.
            self._last_home = status.home
            msg = self._stream_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION, status, FlightTelemetry())
            if msg is not None:
                self._broadcast(msg)
        progress = status.mission
        key = (progress.seq, progress.total, int(progress.state))
        if key != self._last_mission_current:
            # On change, at once (MAVSDK's progress and "finished" come from MISSION_CURRENT).
            self._last_mission_current = key
            self._broadcast(mission_current(status))
            self._next_due[mavlink.MAVLINK_MSG_ID_MISSION_CURRENT] = now + self._intervals_s.get(
                mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 1.0
            )
        beat = (status.armed, status.mode)
        sim_since_beat_us = status.time_us - self._heartbeat_sim_us
        if beat != self._last_heartbeat_key or not 0 <= sim_since_beat_us < HEARTBEAT_SIM_INTERVAL_US:
            # Arming state or mode changed, or a second of SIMULATION time passed: a HEARTBEAT now.
            # MAVSDK reads both from it only, and this link's 1 Hz is wall-clock: at 20x real time
            # that is 20 s of simulation apart, longer than COM_DISARM_PRFLT (10 s), so a ground
            # station that waits to see "armed" before sending its take-off could see the vehicle
            # only after the auto-disarm. PX4 in lockstep sends it per second of simulation time (its
            # clock is the simulator's); the wall-clock 1 Hz stays the floor for a stalled simulation.
            self._last_heartbeat_key = beat
            self._heartbeat_sim_us = status.time_us
            self._next_due[mavlink.MAVLINK_MSG_ID_HEARTBEAT] = now
        telemetry = None
        for mid, due in list(self._next_due.items()):
            if now < due:
                continue
            interval = self._intervals_s.get(mid)
            if interval is None:
                del self._next_due[mid]
                continue
            self._next_due[mid] = max(due + interval, now)  # no catch-up bursts after a stall
            if telemetry is None:
                telemetry = self._telemetry()
            msg = self._stream_message(mid, status, telemetry)
            if msg is not None:
                self._broadcast(msg)
        if now >= self._onboard.next_due():
            for msg in self._onboard.due(now, status, telemetry or self._telemetry()):
                try:
                    self._onboard_sock.sendto(self._onboard_codec.encode(msg), self._onboard_address)
                    self.stats.messages_out += 1
                except OSError:  # nobody listening (a pending ICMP error), or a full buffer
                    self.stats.send_errors += 1
        cutoff = now - PEER_TIMEOUT_S
        for addr in [a for a, seen in self._peers.items() if seen < cutoff]:
            del self._peers[addr]

    # ---- incoming --------------------------------------------------------------------------------
    def handle(self, msg, now: float) -> list:
        """Replies to one decoded message (sent back to its sender); side effects on the flight core."""
        name = msg.get_type()
        if name.startswith("MISSION_"):
            replies = self._mission.handle(msg, now)
            plan = self._mission.take_new_plan()
            if plan is not None:
                self._commander.load_mission(plan)
            seq = self._mission.take_set_current()
            if seq is not None and self._commander.set_mission_current(seq):
                replies.append(mission_current(self._commander.status()))
            return replies
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            return self._on_command(msg)
        if name == "PARAM_REQUEST_READ" and self._for_us(msg):
            name_id = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            wire = (
                self._params.wire_at(msg.param_index)
                if msg.param_index >= 0
                else self._params.wire(name_id.rstrip("\0"))
            )
            return [] if wire is None else [param_value(wire)]
        if name == "PARAM_REQUEST_LIST" and self._for_us(msg):
            return [param_value(self._params.wire_at(i)) for i in range(self._params.count)]
        if name == "PARAM_SET" and self._for_us(msg):
            return self._on_param_set(msg)
        if name == "SET_POSITION_TARGET_LOCAL_NED" and self._for_us(msg):
            self._on_position_target(msg)
            return []
        if name == "MANUAL_CONTROL" and msg.target in (0, self.system_id):
            # x/y/r in [-1000, 1000], z in [0, 1000] (MAVSDK ManualControl: z 0..1 scaled by 1000).
            self._commander.set_manual_input(
                ManualInput(msg.x / 1000.0, msg.y / 1000.0, msg.z / 1000.0, msg.r / 1000.0)
            )
            self._manual_at = now
            return []
        if name == "TIMESYNC" and msg.tc1 == 0:
            # PX4 answers a time-sync request with its own time in tc1 and the requester's ts1.
            return [mavlink.MAVLink_timesync_message(int((self._clock() - self._boot_wall) * 1e9) + 1, msg.ts1)]
        return []

    def _for_us(self, msg) -> bool:
        return msg.target_system in (0, self.system_id) and msg.target_component in (0, AUTOPILOT_COMPONENT_ID)

    def _on_command(self, msg) -> list:
        if not self._for_us(msg):
            return []
        self.stats.commands[msg.command] = self.stats.commands.get(msg.command, 0) + 1
        is_int = msg.get_type() == "COMMAND_INT"
        p5 = float(msg.x) if is_int else msg.param5
        p6 = float(msg.y) if is_int else msg.param6
        p7 = msg.z if is_int else msg.param7
        request = CommandRequest(
            msg.command, msg.param1, msg.param2, msg.param3, msg.param4, p5, p6, p7, frame=msg.frame if is_int else None
        )
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        extra: list = []
        link_commands = (CMD_SET_MESSAGE_INTERVAL, CMD_GET_MESSAGE_INTERVAL, CMD_REQUEST_MESSAGE)
        if msg.command in link_commands and not (math.isfinite(request.param1) and 0 <= request.param1 < 2**24):
            result = CommandResult(RESULT_DENIED)  # param1 must be a message id
        elif msg.command == CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(request.param1), request.param2)
        elif msg.command == CMD_GET_MESSAGE_INTERVAL:
            mid = int(request.param1)
            interval = self._intervals_s.get(mid)
            extra.append(
                mavlink.MAVLink_message_interval_message(mid, -1 if interval is None else round(interval * 1e6))
            )
            result = CommandResult(RESULT_ACCEPTED)
        elif msg.command == CMD_REQUEST_MESSAGE:
            reply = self._requested_message(int(request.param1))
            result = CommandResult(RESULT_ACCEPTED if reply is not None else RESULT_DENIED)
            if reply is not None:
                extra.append(reply)
        elif msg.command == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            extra.append(autopilot_version(self.system_id))
            result = CommandResult(RESULT_ACCEPTED)
        elif msg.command == CMD_GET_HOME_POSITION:
            reply = self._requested_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            result = CommandResult(RESULT_ACCEPTED if reply is not None else RESULT_TEMPORARILY_REJECTED)
            if reply is not None:
                extra.append(reply)
        else:
            result = self._commander.handle_command(request)
        out = [mavlink.MAVLink_command_ack_message(msg.command, result.result, 0, 0, src[0], src[1])]
        if result.text:
            out.append(statustext(result.severity, result.text))
        return out + extra

    def _set_interval(self, mid: int, interval_us: float) -> CommandResult:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 default, > 0 that interval."""
        if mid not in DEFAULT_RATES_HZ and mid not in (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,):
            return CommandResult(RESULT_UNSUPPORTED)
        if not math.isfinite(interval_us):
            return CommandResult(RESULT_DENIED)
        if interval_us < 0:
            self._intervals_s.pop(mid, None)
            self._next_due.pop(mid, None)
        else:
            interval_s = 1.0 / DEFAULT_RATES_HZ.get(mid, 1.0) if interval_us == 0 else interval_us * 1e-6
            self._intervals_s[mid] = max(interval_s, 0.001)
            self._next_due[mid] = self._clock()
        return CommandResult(RESULT_ACCEPTED)

    def _requested_message(self, mid: int):
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return autopilot_version(self.system_id)
        return self._stream_message(mid, self._commander.status(), self._telemetry())

    def _on_param_set(self, msg) -> list:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\0")
        wire = self._params.wire(name)
        if wire is None:
            return [statustext(SEVERITY_WARNING, f"Parameter {name} unknown")]
        if msg.param_type == wire.param_type:
            value = decode_wire_value(msg.param_value, msg.param_type)
            if not self._params.set(name, value):
                spec = self._params.spec(name)
                return [
                    param_value(self._params.wire(name)),
                    statustext(SEVERITY_WARNING, f"{name}: {value:g} outside [{spec.min_value:g}, {spec.max_value:g}]"),
                ]
        # A wrong type is answered with the current value and type (MAVSDK reports WrongType).
        return [param_value(self._params.wire(name))]

    def _on_position_target(self, msg) -> None:
        mask = int(msg.type_mask)
        pos = np.array([msg.x, msg.y, msg.z], dtype=float)
        vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        for i in range(3):
            if mask & (1 << i):
                pos[i] = np.nan
            if mask & (1 << (3 + i)):
                vel[i] = np.nan
        yaw = math.nan if mask & 1024 else float(msg.yaw)
        frame = int(msg.coordinate_frame)
        if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_FRD):
            return  # PX4 also ignores offset frames for offboard setpoints
        body = frame in (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_BODY_FRD)
        if body:
            pos[:] = np.nan  # body-frame positions are not supported (PX4 rejects them too)
        self._commander.set_offboard_target(pos, vel, yaw, body_velocity=body)

    # ---- outgoing --------------------------------------------------------------------------------
    def _log_sent(self, data: bytes) -> None:
        if self._tlog is not None:
            self._tlog.write(time.time_ns() // 1000, data)

    def _send(self, msg, addr) -> None:
        data = self._codec.encode(msg)
        self._log_sent(data)
        try:
            self._sock.sendto(data, addr)
            self.stats.messages_out += 1
        except OSError:
            self.stats.send_errors += 1

    def _send_to_partner(self, msg) -> None:
        # Mission re-requests go to the transfer partner's address(es): every known peer.
        for addr in list(self._peers) or self._destinations:
            self._send(msg, addr)

    def _broadcast(self, msg) -> None:
        data = self._codec.encode(msg)
        self._log_sent(data)  # one frame, however many peers it goes to
        targets = set(self._destinations) | set(self._peers)
        for addr in targets:
            try:
                self._sock.sendto(data, addr)
                self.stats.messages_out += 1
            except OSError:
                self.stats.send_errors += 1

    def _stream_message(self, mid: int, status: VehicleStatus, telemetry: FlightTelemetry):
        # No sensor frame for SENSOR_TIMEOUT_S of wall time: the simulator is gone or stalled.
        stale = mid == mavlink.MAVLINK_MSG_ID_SYS_STATUS and self._clock() - self._sim_time_moved_at > SENSOR_TIMEOUT_S
        return stream_message(mid, status, telemetry, sensors_stale=stale)
