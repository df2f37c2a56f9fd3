"""THE step order of a HIL session, written once. One tick = one IMU period (4 ms at 250 Hz = 4
physics steps at 1 kHz)::

    truth  = plant.truth()                      # state at sim time t
    frame  = sensors.sample(truth)              # IMU always; mag / baro / GPS when due
    send [HIL_STATE_QUATERNION(t - tick)] HIL_SENSOR(t) [+ HIL_GPS] [+ arm telemetry]   # one write
    build HIL_STATE_QUATERNION(t) at the interval PX4 asked for      # while the flight stack computes
    lockstep: wait (deadline) for HIL_ACTUATOR_CONTROLS with time_usec >= t; free-run: poll
    plant.set_*(latest controls); plant.step(n)  # advance to t + tick
    pacer.wait(t + tick)

Phases of a connection: **free-run** from connect until the first HIL_ACTUATOR_CONTROLS (sensors go
out paced at real time x ``--speed``, unanswered); **lockstep** once controls arrive with the
lockstep flag (the plant advances only after the reply for the current time, each wait with a
deadline); **disconnected** (rotors off, plant paused, listening again). The sim clock continues
across reconnects. Why each rule (ground truth one tick late, the clock, the deadlines): the
protocol in docs/hil-protocol.md and :class:`LockstepLoop`.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from atdm_sitl.errors import DeadlineError
from atdm_sitl.mavlink.codec import CodecStats, MavCodec
from atdm_sitl.mavlink.hil_messages import (
    ActuatorControls,
    CommandLong,
    DebugFloatArray,
    Heartbeat,
    HilStateQuaternion,
    command_ack,
    message_interval_request,
)
from atdm_sitl.mavlink.hil_protocol import CONTROL_CHANNELS
from atdm_sitl.mavlink.hil_server import HilServer
from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.cadence import Cadence
from atdm_sitl.sensors.suite import SensorFrame, SensorSuite
from atdm_sitl.sim.arm_channels import GRIPPER_CHANNEL, JOINT_CHANNELS, ArmChannelMap
from atdm_sitl.sim.hil_convert import hil_gps, hil_sensor, hil_state_quaternion
from atdm_sitl.sim.pacing import Pacer

#: What the simulator end receives: the flight stack's replies and its handshake. The ground truth it
#: sends PX4 never comes back; anything else arrives as an OtherMessage and is ignored.
_VOCABULARY = (ActuatorControls, Heartbeat, CommandLong)
#: How pymavlink names a CRC-valid frame whose id its dialect does not have.
UNKNOWN_MESSAGE_PREFIX = "UNKNOWN_"


def encode_sensor_frames(codec: MavCodec, frame: SensorFrame) -> bytes:
    """One tick's sensor messages: HIL_SENSOR, then HIL_GPS when the receiver reported."""
    out = codec.encode_value(hil_sensor(frame))
    if frame.gps is not None:
        out += codec.encode_value(hil_gps(frame.gps))
    return out


class ArmTelemetrySource(Protocol):
    """What the loop needs of :class:`atdm_sitl.sim.arm_telemetry.ArmTelemetry`."""

    interval_us: int

    def arrays(self, time_us: int, targets: Sequence[float]) -> list[DebugFloatArray]: ...


#: The arm telemetry's due time without a source: never.
_NEVER_US = 1 << 62


class PlantLike(Protocol):
    """What the loop needs of :class:`atdm_sitl.plant.plant.Plant`."""

    physics_dt_s: float

    @property
    def time_us(self) -> int: ...
    def set_rotor_commands(self, u: np.ndarray) -> None: ...
    def set_arm_targets(self, angles_rad: np.ndarray, gripper_opening: float) -> None: ...
    def step(self, n: int = 1, *, sensordata: bool = True) -> None: ...
    def truth(self) -> VehicleTruth: ...


@dataclass(frozen=True, slots=True)
class LockstepConfig:
    """Deadlines (wall seconds) of the loop. Defaults are our choice, explained per field."""

    #: Wait for PX4's reply to one HIL_SENSOR. PX4 normally answers within ~1 ms; 250 ms leaves room
    #: for a loaded 2-core machine while a dead peer costs only 4 ticks per second of silence.
    reply_deadline_s: float = 0.25
    #: Silence in lockstep after which the peer is reported lost and dropped (PX4 logs its own
    #: "poll timeout" after 1 s without sensors).
    peer_lost_after_s: float = 5.0
    #: How long the session waits for a flight stack to connect (first or again) before giving up.
    connect_timeout_s: float = 120.0
    #: A send that cannot complete within this drops the connection (never a half frame).
    send_timeout_s: float = 1.0
    #: Never advance without the reply: a reply later than ``reply_deadline_s`` is waited for, up to
    #: ``peer_lost_after_s``, and a peer silent that long is dropped. For flights that must come out the
    #: same on every run (studies, campaigns): a deadline missed under load would otherwise step the
    #: plant with the last controls, at a moment set by the wall clock.
    strict: bool = False
    #: PX4 system/component ids of the simulator end (PX4's own simulator uses sysid 1, comp 51?
    #: any id works: simulator_mavlink does not filter by source).
    system_id: int = 1
    component_id: int = 200


@dataclass(slots=True)
class LinkCounters:
    """What summary.json reports about the link."""

    ticks: int = 0
    free_run_ticks: int = 0
    lockstep_ticks: int = 0
    lockstep_timeouts: int = 0
    connections: int = 0
    reconnects: int = 0
    disconnects: int = 0
    peers_lost: int = 0
    heartbeats: int = 0
    actuator_controls: int = 0
    stale_replies: int = 0
    #: Sim time of the first tick of the latest connection's lockstep phase (0: never engaged).
    lockstep_since_us: int = 0
    ground_truth_interval_us: int = 0
    messages_in: dict[str, int] = field(default_factory=dict)
    messages_out: dict[str, int] = field(default_factory=dict)
    bad_crc: int = 0
    bad_bytes: int = 0
    #: CRC-valid frames of ids our dialect does not know (pymavlink's ``UNKNOWN_<id>``): one count,
    #: not one ``messages_in`` key per id, so a hostile peer cannot grow the summary.
    unknown_messages: int = 0

    def absorb(self, stats: CodecStats) -> None:
        for name, n in stats.by_type_in.items():
            if name.startswith(UNKNOWN_MESSAGE_PREFIX):
                self.unknown_messages += n
                continue
            self.messages_in[name] = self.messages_in.get(name, 0) + n
        for name, n in stats.by_type_out.items():
            self.messages_out[name] = self.messages_out.get(name, 0) + n
        self.bad_crc += stats.bad_crc
        self.bad_bytes += stats.bad_bytes


class LockstepLoop:
    """Runs the plant against one flight stack at a time over a :class:`HilServer`.

    The ground truth of tick t travels in front of the next tick's HIL_SENSOR. PX4 reads it for its
    ``*_groundtruth`` topics (logging) and stamps it with its own clock, which is still t then
    (``SimulatorMavlink::handle_message_hil_state_quaternion``; the clock only moves with the next
    HIL_SENSOR): the same stamps as if it had come right after HIL_SENSOR(t), one socket write less
    per tick, and the frame is built in the time the loop would otherwise spend waiting.

    Free-run: PX4's startup script blocks until the first HIL_SENSOR, so sensors go out without
    waiting, paced at real time (x ``speed``; 1x when unpaced: PX4 boots in wall time and its
    boot-time timeouts are in sim time); silence is normal. Lockstep starts with the first
    HIL_ACTUATOR_CONTROLS that has the lockstep flag; a flight stack built without it stays paced.
    A missed reply deadline is counted (``lockstep_timeouts``) and the plant advances with the last
    controls, so a stalled peer never deadlocks the simulation; after ``peer_lost_after_s`` without a
    byte the peer is dropped. Under ``LockstepConfig.strict`` the plant never advances without the
    reply: it waits up to ``peer_lost_after_s`` and then drops the peer (same flight on every run).
    Disconnected: rotor commands go to zero (ESCs lose their signal) and the plant pauses.

    PX4's clock is ``HIL_SENSOR.time_usec``, non-zero and strictly increasing: the plant starts at
    t = 0, so a session first advances one tick. A restarted PX4 sets its clock from the first
    HIL_SENSOR it receives (``px4_clock_settime`` in ``SimulatorMavlink::handle_message_hil_sensor``),
    so the sim clock continues across reconnects; resetting the plant under a running PX4 would stall
    it, so a plant reset means restarting the flight stack.

    The per-tick messages are hand-packed value classes (:mod:`atdm_sitl.mavlink.hil_messages`).
    The tick's physics steps leave MuJoCo's sensor stage to the readout that starts the next tick
    (``Plant.step(n, sensordata=False)``). The hand-off is cheapest with the two ends on their own
    cores, each polling for the other (:mod:`atdm_sitl.mavlink.stream_io`), or else on one core
    (:mod:`atdm_sitl.sim.affinity`; ``on_connect`` pins the flight stack's HIL thread).
    """

    def __init__(
        self,
        plant: PlantLike,
        sensors: SensorSuite,
        server: HilServer,
        channels: ArmChannelMap,
        *,
        speed: float | None = None,
        config: LockstepConfig | None = None,
        log: logging.Logger | None = None,
        clock: Callable[[], float] = time.monotonic,
        on_connect: Callable[[], None] | None = None,
        on_lockstep: Callable[[], None] | None = None,
        arm_telemetry: ArmTelemetrySource | None = None,
    ) -> None:
        """``on_connect`` runs on the simulation thread each time a flight stack connects (the runner
        pins the flight stack's HIL thread there, :mod:`atdm_sitl.sim.affinity`); ``on_lockstep`` each
        time a connection engages lockstep (from then on the plant advances with the flight stack).
        ``arm_telemetry``: its arrays go out with the sensors every ``interval_us`` of sim time."""
        self.plant, self.sensors, self.server, self.channels = plant, sensors, server, channels
        self._on_connect_hook = on_connect
        self._on_lockstep_hook = on_lockstep
        self.config = config or LockstepConfig()
        self.log = log or logging.getLogger("atdm_sitl.lockstep")
        self._clock = clock
        self.tick_us = sensors.tick_us
        steps = self.tick_us * 1e-6 / plant.physics_dt_s
        if abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
            raise ValueError(
                f"the sensor tick ({self.tick_us} us) must be a whole number of physics steps ({plant.physics_dt_s} s)"
            )
        self.steps_per_tick = int(round(steps))
        self.counters = LinkCounters()
        cfg = self.config
        self._reply_wait_s = cfg.peer_lost_after_s if cfg.strict else cfg.reply_deadline_s
        self._lockstep_pacer = Pacer(speed)
        self._free_run_pacer = Pacer(speed if speed is not None else 1.0)
        self._codec: MavCodec | None = None
        self._lockstep = False
        self._controls: ActuatorControls | None = None
        self._gt_cadence: Cadence | None = None
        self._ground_truth = b""  # the last tick's HIL_STATE_QUATERNION frame, sent with the next HIL_SENSOR
        self._last_rx_wall = 0.0
        self._ever_connected = False
        self._arm_key = b""
        self._arm_targets: list[float] = []
        self._arm_telemetry = arm_telemetry
        self._arm_due_us = 0 if arm_telemetry is not None else _NEVER_US
        self._apply_idle()

    # -- public -----------------------------------------------------------------------------------

    @property
    def lockstep(self) -> bool:
        return self._lockstep

    @property
    def latest_controls(self) -> ActuatorControls | None:
        return self._controls

    def run(
        self,
        duration_s: float | None,
        should_stop: Callable[[], bool] = lambda: False,
        after_tick: Callable[[], None] | None = None,
    ) -> LinkCounters:
        """Simulate ``duration_s`` of simulation time (None: no end) or until ``should_stop()``;
        returns counters.

        ``after_tick`` runs after every tick, on the simulation thread (recording, studies that move
        the arm on the plant side). Raises :class:`DeadlineError` if no flight stack connects within
        ``connect_timeout_s``.
        """
        if self.plant.time_us == 0:
            self.plant.step(self.steps_per_tick)  # PX4's clock must start above zero
        end_us = None if duration_s is None else self.plant.time_us + int(round(duration_s * 1e6))
        while (end_us is None or self.plant.time_us < end_us) and not should_stop():
            if not self.server.connected and not self._wait_for_peer(should_stop):
                break
            self.tick()
            if after_tick is not None:
                after_tick()
        return self.report()

    def report(self) -> LinkCounters:
        """A copy of the counters including the current connection's message counts."""
        snap = copy.deepcopy(self.counters)
        if self._codec is not None:
            snap.absorb(self._codec.stats)
        return snap

    def tick(self) -> None:
        """One sensor period: sense, send, (wait for) reply, actuate, step, pace."""
        truth = self.plant.truth()
        frame = self.sensors.sample(truth)
        assert self._codec is not None
        codec = self._codec
        out = self._ground_truth + encode_sensor_frames(codec, frame)
        if truth.time_us >= self._arm_due_us:
            out += self._encode_arm_telemetry(codec, truth.time_us)
        self.server.send(out, self.config.send_timeout_s)
        self._ground_truth = b""
        if self._gt_cadence is not None and self._gt_cadence.due(truth.time_us):
            # For the flight stack's log, not for its reply: goes out with the next tick (module docstring).
            self._ground_truth = codec.encode_value(
                hil_state_quaternion(truth, self.sensors.geodetic.linear(truth.position_ned_m))
            )
        if self._lockstep:
            self._await_reply(truth.time_us)
        else:
            self._handle(self.server.receive(0.0))
        if not self.server.connected:
            # Finish this tick with the rotors off, so the sensor grid and PX4's clock stay strictly
            # increasing for the next peer; then the plant pauses until someone connects.
            self._on_disconnect()
            self.plant.step(self.steps_per_tick)
            self.counters.ticks += 1
            return
        self._apply_controls()
        # Every tick starts with a readout, which runs MuJoCo's sensors itself: none in the steps.
        self.plant.step(self.steps_per_tick, sensordata=False)
        self.counters.ticks += 1
        if self._lockstep:
            self.counters.lockstep_ticks += 1
            self._lockstep_pacer.wait(self.plant.time_us)
        else:
            self.counters.free_run_ticks += 1
            self._free_run_pacer.wait(self.plant.time_us)

    def _encode_arm_telemetry(self, codec: MavCodec, time_us: int) -> bytes:
        source = self._arm_telemetry
        assert source is not None
        self._arm_due_us = time_us + source.interval_us
        return b"".join(codec.encode_value(a) for a in source.arrays(time_us, self._arm_targets))

    # -- connection lifecycle ---------------------------------------------------------------------

    def _wait_for_peer(self, should_stop: Callable[[], bool]) -> bool:
        deadline = self._clock() + self.config.connect_timeout_s
        self.log.info(
            "listening for a flight stack on %s:%d (sim time %.3f s)",
            self.server.host,
            self.server.port,
            self.plant.time_us * 1e-6,
        )
        while not should_stop():
            remaining = deadline - self._clock()
            if remaining <= 0:
                raise DeadlineError(
                    f"no flight stack connected to {self.server.host}:{self.server.port} "
                    f"within {self.config.connect_timeout_s:g} s"
                )
            if self.server.accept(min(0.2, remaining)):
                self._on_connect()
                return True
        return False

    def _on_connect(self) -> None:
        self.counters.connections += 1
        if self._ever_connected:
            self.counters.reconnects += 1
        self._ever_connected = True
        self._codec = MavCodec(self.config.system_id, self.config.component_id, vocabulary=_VOCABULARY)
        self._lockstep = False
        self._controls = None
        self._gt_cadence = None
        self._ground_truth = b""
        self._last_rx_wall = self._clock()
        self._free_run_pacer.reset(self.plant.time_us)
        self.log.info(
            "flight stack connected from %s at sim time %.3f s: free-running until its first HIL_ACTUATOR_CONTROLS",
            self.server.peer,
            self.plant.time_us * 1e-6,
        )
        if self._on_connect_hook is not None:
            self._on_connect_hook()

    def _on_disconnect(self) -> None:
        self.counters.disconnects += 1
        if self._codec is not None:
            self.counters.absorb(self._codec.stats)
            self._codec = None
        self._lockstep = False
        self._controls = None
        self._gt_cadence = None
        self._ground_truth = b""
        self._apply_idle()
        self.log.warning(
            "flight stack disconnected at sim time %.3f s; rotors off, plant paused, listening again",
            self.plant.time_us * 1e-6,
        )

    # -- receiving --------------------------------------------------------------------------------

    def _await_reply(self, time_us: int) -> None:
        deadline = self._clock() + self._reply_wait_s
        while self.server.connected:
            if self._controls is not None and self._controls.time_us >= time_us:
                return
            remaining = deadline - self._clock()
            if remaining <= 0:
                break
            self._handle(self.server.receive(remaining))
        if not self.server.connected:
            return
        self.counters.lockstep_timeouts += 1
        n = self.counters.lockstep_timeouts
        strict = self.config.strict
        if n <= 10 or n % 100 == 0:
            self.log.warning(
                "lockstep timeout #%d: no HIL_ACTUATOR_CONTROLS for t=%d us within %.3f s; %s",
                n,
                time_us,
                self._reply_wait_s,
                "dropping the flight stack (strict lockstep)" if strict else "advancing with the last controls",
            )
        silence = self._clock() - self._last_rx_wall
        if strict or silence > self.config.peer_lost_after_s:
            self.counters.peers_lost += 1
            self.log.error("flight stack lost: silent for %.1f s in lockstep; dropping it", silence)
            self.server.disconnect()

    def _handle(self, data: bytes) -> None:
        if not data or self._codec is None:
            return
        self._last_rx_wall = self._clock()
        for msg in self._codec.decode(data):
            match msg:
                case ActuatorControls():
                    self._on_controls(msg)
                case Heartbeat():
                    self.counters.heartbeats += 1
                case CommandLong():
                    self._on_command(msg)

    def _on_controls(self, controls: ActuatorControls) -> None:
        self.counters.actuator_controls += 1
        # A reply from the future (time_usec beyond the plant's clock: no honest peer sends one) would
        # satisfy every later lockstep wait at once, so the loop would stop reading the peer: refused.
        if controls.time_us > self.plant.time_us or (
            self._controls is not None and controls.time_us < self._controls.time_us
        ):
            self.counters.stale_replies += 1
            return
        first = self._controls is None
        self._controls = controls
        if first:
            if controls.lockstep:
                self._lockstep = True
                self.counters.lockstep_since_us = self.plant.time_us + self.tick_us
                self._lockstep_pacer.reset(self.plant.time_us)
                self.log.info(
                    "first HIL_ACTUATOR_CONTROLS at sim time %.3f s: lockstep engaged", self.plant.time_us * 1e-6
                )
                if self._on_lockstep_hook is not None:
                    self._on_lockstep_hook()
            else:
                self.log.info("first HIL_ACTUATOR_CONTROLS without the lockstep flag: staying paced")

    def _on_command(self, cmd: CommandLong) -> None:
        request = message_interval_request(cmd)
        accepted = False
        if request is not None and request.message_id == HilStateQuaternion.SPEC.msg_id:
            accepted = True
            if request.interval_us > 0:
                self._gt_cadence = Cadence(request.interval_us, self.plant.time_us)
                self.counters.ground_truth_interval_us = request.interval_us
            elif request.interval_us < 0:
                self._gt_cadence = None
                self.counters.ground_truth_interval_us = 0
            else:  # 0 = "default rate": ours is every tick
                self._gt_cadence = Cadence(self.tick_us, self.plant.time_us)
                self.counters.ground_truth_interval_us = self.tick_us
            self.log.info("HIL_STATE_QUATERNION interval set to %d us", request.interval_us)
        assert self._codec is not None
        self.server.send(self._codec.encode_value(command_ack(cmd, accepted)), self.config.send_timeout_s)

    # -- actuation --------------------------------------------------------------------------------

    def _apply_controls(self) -> None:
        if self._controls is None:
            self._apply_idle()
            return
        # Decoded controls are an array (ActuatorControls.from_payload); tuples are the encoder side's.
        self._actuate(self._controls.controls, self._controls.armed)  # type: ignore[arg-type]

    def _apply_idle(self) -> None:
        self._actuate(np.zeros(CONTROL_CHANNELS), armed=False)

    def _actuate(self, controls: np.ndarray, armed: bool) -> None:
        self.plant.set_rotor_commands(self.channels.rotor_commands(controls, armed))
        # The arm channels change rarely (a script's set_actuator), the motors every tick: map them
        # and update the plant's targets only when they changed.
        key = controls[JOINT_CHANNELS.start : GRIPPER_CHANNEL + 1].tobytes()
        if key != self._arm_key:
            self._arm_key = key
            angles, opening = self.channels.arm_command(controls)
            self._arm_targets = [*angles.tolist(), opening]
            self.plant.set_arm_targets(angles, opening)
