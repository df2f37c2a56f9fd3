"""``InnfosDriver``: host-side driver for INNFOS SCA drives over ANY python-can bus.

It would run unchanged against hardware (SocketCAN, a USB-CAN adapter): it only uses
``bus.send`` / ``bus.recv``. On the simulated bus (:class:`atdm_sitl.can.simbus.SimCanBus`) its
deadlines are simulation time, because the handle carries the medium's clock (``bus.sim_clock``);
elsewhere they are ``time.monotonic``.

Request/reply matching: a reply is matched by (device ID, command byte) — the protocol has nothing
else (no sequence number). Consequences, by design:

- A reply that arrives while nothing is outstanding for its (ID, command) is a *late reply*: counted
  in ``late_replies`` and dropped, never handed to a later request of another command.
- A late reply to attempt k that arrives after retry k+1 was sent satisfies the retry: both
  attempts asked the same question and the answer is equally valid.

Setpoints (0x08/0x09/0x0A) get no reply: they are fire-and-forget, and the driver never retries them.
Cable limit: a current setpoint (or current limit) whose strand tension ``K_t I / r_capstan`` would
exceed the working load is refused with :class:`atdm_sitl.errors.LimitError` — never clipped.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

from atdm_sitl.can import innfos_codec as ic
from atdm_sitl.can.errors import AlarmError, CommandRejectedError, ReplyTimeoutError
from atdm_sitl.can.innfos_commands import COMMANDS, Alarm, Cmd, Mode
from atdm_sitl.errors import LimitError

#: Largest position the driver sends: the +-128 R counter less one revolution of margin.
MAX_POSITION_R = 127.0


@dataclass(frozen=True, slots=True)
class TensionLimit:
    """What ties a drive's current to its cable's strand tension."""

    capstan_radius_m: float
    working_load_n: float
    torque_constant_n_m_a: float  # output side

    @property
    def max_current_a(self) -> float:
        return self.working_load_n * self.capstan_radius_m / self.torque_constant_n_m_a

    def tension_n(self, current_a: float) -> float:
        return abs(current_a) * self.torque_constant_n_m_a / self.capstan_radius_m


@dataclass(frozen=True, slots=True)
class MotorState:
    """One CVP reading, motor side, with the bus timestamp of the reply."""

    device_id: int
    time_s: float
    position_r: float
    velocity_rpm: float
    current_a: float


class InnfosDriver:
    """All INNFOS drives on one bus. Methods take the device ID."""

    def __init__(
        self,
        bus: can.BusABC,
        *,
        timeout_s: float = 0.005,
        retries: int = 2,
        tension_limits: dict[int, TensionLimit] | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.bus = bus
        self.timeout_s = timeout_s
        self.retries = retries
        self.tension_limits = dict(tension_limits or {})
        self.clock = clock or getattr(bus, "sim_clock", None) or time.monotonic
        self.full_scale_a: dict[int, float] = {}
        self._pending: dict[tuple[int, int], ic.Reply | None] = {}
        self._reply_times: dict[tuple[int, int], float] = {}
        self.late_replies = 0
        self.undecodable = 0
        self.timeouts = 0
        self.retransmissions = 0

    # ------------------------------------------------------------------ plumbing
    def _send(self, device_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=device_id, data=data, is_extended_id=False))

    def _route(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or not msg.data:
            return
        key = (msg.arbitration_id, msg.data[0])
        if key not in self._pending:
            # Nothing outstanding: a late reply (counted) or another host's request (ignored).
            try:
                ic.decode_reply(bytes(msg.data))
                self.late_replies += 1
            except ic.InnfosDecodeError:
                pass
            return
        try:
            reply = ic.decode_reply(bytes(msg.data))
        except ic.InnfosDecodeError:
            self.undecodable += 1
            return
        if self._pending[key] is None:
            self._pending[key] = reply
            self._reply_times[key] = msg.timestamp

    def poll(self) -> None:
        """Route every frame already received (non-blocking)."""
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            self._route(msg)

    def _wait(self, keys: Iterable[tuple[int, int]], deadline: float) -> None:
        keys = list(keys)
        while any(self._pending[k] is None for k in keys):
            left = deadline - self.clock()
            if left <= 1e-9:
                return
            msg = self.bus.recv(timeout=left)
            if msg is not None:
                self._route(msg)

    def begin(self, requests: list[tuple[int, bytes]]) -> list[tuple[int, bytes]]:
        """Register and send requests that HAVE replies, without waiting (see :meth:`finish`)."""
        keys = [(i, d[0]) for i, d in requests]
        if len(set(keys)) != len(keys):
            raise ValueError("one outstanding request per (device, command)")
        for k in keys:
            if COMMANDS[k[1]].no_reply:
                raise ValueError(f"{COMMANDS[k[1]].name} gets no reply; use the setpoint methods")
            if k in self._pending:
                raise ValueError(f"a request 0x{k[0]:03X}:{COMMANDS[k[1]].name} is already outstanding")
            self._pending[k] = None
        try:
            for device_id, data in requests:
                self._send(device_id, data)
        except BaseException:
            for k in keys:
                self._pending.pop(k, None)
            raise
        return list(requests)

    def finish(self, requests: list[tuple[int, bytes]]) -> dict[tuple[int, int], ic.Reply]:
        """Collect the replies of :meth:`begin`, retrying the missing ones; raises
        :class:`ReplyTimeoutError` naming what stayed unanswered after ``retries``."""
        keys = [(i, d[0]) for i, d in requests]
        try:
            todo = list(requests)
            for attempt in range(self.retries + 1):
                if attempt:
                    self.retransmissions += len(todo)
                    for device_id, data in todo:
                        self._send(device_id, data)
                self._wait([(i, d[0]) for i, d in todo], self.clock() + self.timeout_s)
                todo = [(i, d) for i, d in todo if self._pending[(i, d[0])] is None]
                if not todo:
                    break
            if todo:
                self.timeouts += len(todo)
                names = ", ".join(f"0x{i:03X}:{COMMANDS[d[0]].name}" for i, d in todo)
                raise ReplyTimeoutError(
                    f"no reply after {self.retries + 1} attempts of {self.timeout_s * 1e3:g} ms: {names}"
                )
            return {k: self._pending[k] for k in keys}  # type: ignore[misc]
        finally:
            for k in keys:
                self._pending.pop(k, None)

    def transact(self, requests: list[tuple[int, bytes]]) -> dict[tuple[int, int], ic.Reply]:
        """Send every request, then collect every reply (:meth:`begin` + :meth:`finish`)."""
        return self.finish(self.begin(requests))

    def request(self, device_id: int, data: bytes) -> ic.Reply:
        return self.transact([(device_id, data)])[(device_id, data[0])]

    def _write_ok(self, device_id: int, data: bytes) -> None:
        reply = self.request(device_id, data)
        assert isinstance(reply, ic.WriteAck)
        if not reply.ok:
            raise CommandRejectedError(f"drive 0x{device_id:03X} refused {COMMANDS[data[0]].name} ({data.hex(' ')})")

    # ------------------------------------------------------------------ commands
    def handshake(self, device_id: int) -> bool:
        r = self.request(device_id, ic.make_read(Cmd.HEARTBEAT))
        return isinstance(r, ic.ValueReply) and r.raw == 1

    def read_value(self, device_id: int, cmd: int) -> float:
        r = self.request(device_id, ic.make_read(cmd))
        assert isinstance(r, ic.ValueReply)
        return r.value

    def current_full_scale(self, device_id: int) -> float:
        if device_id not in self.full_scale_a:
            self.full_scale_a[device_id] = self.read_value(device_id, Cmd.READ_CURRENT_FULL_SCALE)
        return self.full_scale_a[device_id]

    def power(self, device_id: int, on: bool) -> None:
        self._write_ok(device_id, ic.make_power(on))

    def set_mode(self, device_id: int, mode: Mode) -> None:
        self._write_ok(device_id, ic.make_mode(mode))

    def _check_current(self, device_id: int, current_a: float, what: str) -> None:
        lim = self.tension_limits.get(device_id)
        if lim is not None and abs(current_a) > lim.max_current_a + 1e-12:
            raise LimitError(
                f"drive 0x{device_id:03X}: {what} {current_a:.3f} A would pull "
                f"{lim.tension_n(current_a):.0f} N per strand, above the cable working load "
                f"{lim.working_load_n:.0f} N (max {lim.max_current_a:.3f} A); refused, not clipped"
            )

    def set_current_limit(self, device_id: int, current_a: float) -> None:
        self._check_current(device_id, current_a, "current limit")
        self._write_ok(device_id, ic.make_current_limit(current_a, self.current_full_scale(device_id)))

    def set_velocity_limit(self, device_id: int, velocity_rpm: float) -> None:
        self._write_ok(device_id, ic.make_velocity_limit(velocity_rpm))

    def set_current(self, device_id: int, current_a: float) -> None:
        self._check_current(device_id, current_a, "current setpoint")
        self._send(device_id, ic.make_current(current_a, self.current_full_scale(device_id)))

    def set_velocity(self, device_id: int, velocity_rpm: float) -> None:
        self._send(device_id, ic.make_velocity(velocity_rpm))

    def set_position(self, device_id: int, position_r: float) -> None:
        if not -MAX_POSITION_R <= position_r <= MAX_POSITION_R:
            raise LimitError(
                f"drive 0x{device_id:03X}: position {position_r:.3f} R is outside the drive's "
                f"+-{MAX_POSITION_R:g} R counter; refused"
            )
        self._send(device_id, ic.make_position(position_r))

    def read_cvp(self, device_id: int) -> MotorState:
        return self.read_cvps([device_id])[device_id]

    def read_cvps(self, device_ids: Iterable[int]) -> dict[int, MotorState]:
        ids = list(device_ids)
        replies = self.transact([(i, ic.make_read(Cmd.READ_CVP)) for i in ids])
        return {i: self._state(i, replies[(i, Cmd.READ_CVP)]) for i in ids}

    def _state(self, device_id: int, r: ic.Reply) -> MotorState:
        assert isinstance(r, ic.CvpReply)
        t = self._reply_times.pop((device_id, int(Cmd.READ_CVP)), float("nan"))
        return MotorState(device_id, t, r.position_r, r.velocity_rpm, r.current_a(self.current_full_scale(device_id)))

    def cycle(self, positions_r: dict[int, float]) -> dict[int, MotorState]:
        """One control cycle: a position setpoint to each drive, then every drive's CVP."""
        return self.cycle_finish(self.cycle_begin(positions_r))

    def cycle_begin(self, positions_r: dict[int, float]) -> list[tuple[int, bytes]]:
        """Send the setpoints and CVP requests; several buses' cycles can then overlap."""
        for i, pos in positions_r.items():
            self.set_position(i, pos)
        return self.begin([(i, ic.make_read(Cmd.READ_CVP)) for i in positions_r])

    def cycle_finish(self, pending: list[tuple[int, bytes]]) -> dict[int, MotorState]:
        replies = self.finish(pending)
        return {i: self._state(i, replies[(i, Cmd.READ_CVP)]) for i, _ in pending}

    def read_alarms(self, device_id: int) -> Alarm:
        r = self.request(device_id, ic.make_read(Cmd.READ_ALARM))
        assert isinstance(r, ic.AlarmReply)
        return r.alarms

    def check_alarms(self, device_id: int) -> None:
        """Raise :class:`AlarmError` if the drive reports any alarm."""
        alarms = self.read_alarms(device_id)
        if alarms:
            raise AlarmError(f"drive 0x{device_id:03X} alarm {alarms!r}", alarms)

    def clear_alarms(self, device_id: int) -> bool:
        r = self.request(device_id, ic.make_action(Cmd.CLEAR_ALARM))
        return isinstance(r, ic.WriteAck) and r.ok

    def configure(self, device_id: int, mode: Mode = Mode.POSITION) -> None:
        """Handshake, program the cable-safe current limit, power on, select ``mode``."""
        if not self.handshake(device_id):
            raise CommandRejectedError(f"drive 0x{device_id:03X} did not shake hands")
        self.current_full_scale(device_id)
        lim = self.tension_limits.get(device_id)
        if lim is not None:
            self.set_current_limit(device_id, lim.max_current_a)
        self.power(device_id, True)
        self.set_mode(device_id, mode)
