"""INNFOS (MINTASCA) SCA CAN protocol: frames <-> typed values. Pure: no bus, no clock.

The frame classes, command codes, IQ formats and scaling are in :mod:`.innfos_commands` (with the
sources they come from); this module packs and unpacks them.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from atdm_sitl.can.innfos_commands import COMMANDS, VELOCITY_FULL_SCALE_RPM, Alarm, Cmd, CommandSpec, Layout, Mode
from atdm_sitl.errors import ProtocolError


class InnfosDecodeError(ProtocolError):
    """Bytes that are not a valid INNFOS frame of the class their command byte claims."""


class UnknownCommandError(InnfosDecodeError):
    """The command byte is not in :data:`COMMANDS`."""


# --------------------------------------------------------------------------------------------------
# Fixed point
# --------------------------------------------------------------------------------------------------


def to_fixed(value: float, q: int, bits: int) -> int:
    """``round(value * 2**q)`` as a signed ``bits``-wide integer; out of range is an error, never a wrap."""
    raw = round(value * (1 << q))
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    if not lo <= raw <= hi:
        raise ValueError(f"{value!r} does not fit IQ{q} in {bits} bits ([{lo / (1 << q):g}, {hi / (1 << q):g}])")
    return raw


def from_fixed(raw: int, q: int) -> float:
    return raw / (1 << q)


def _pack(layout: Layout, raw: int | bytes) -> bytes:
    if layout is Layout.NONE:
        return b""
    if layout is Layout.U8:
        return struct.pack(">B", raw)
    if layout is Layout.I16:
        return struct.pack(">h", raw)
    if layout is Layout.U16:
        return struct.pack(">H", raw)
    if layout is Layout.I32:
        return struct.pack(">i", raw)
    if layout is Layout.SERIAL:
        assert isinstance(raw, (bytes, bytearray)) and len(raw) == 4
        return bytes(raw)
    raise AssertionError(layout)


def _unpack(layout: Layout, body: bytes) -> int | bytes:
    if layout is Layout.NONE:
        return 0
    if layout is Layout.U8:
        return body[0]
    if layout is Layout.I16:
        return struct.unpack(">h", body)[0]
    if layout is Layout.U16:
        return struct.unpack(">H", body)[0]
    if layout is Layout.I32:
        return struct.unpack(">i", body)[0]
    if layout is Layout.SERIAL:
        return bytes(body)
    raise AssertionError(layout)


#: Largest int16 IQ14 fraction (the CVP reply's velocity and current fields saturate there).
_IQ14_MAX = 32767 / 16384


# --------------------------------------------------------------------------------------------------
# Typed frames
# --------------------------------------------------------------------------------------------------


class _CommandValue:
    """What a frame carrying one parameter of command ``cmd`` knows about it (``cmd``/``raw`` fields
    come from the dataclass that mixes this in)."""

    __slots__ = ()
    cmd: int
    raw: int

    @property
    def spec(self) -> CommandSpec:
        return COMMANDS[self.cmd]

    @property
    def value(self) -> float:
        """The IQ-decoded parameter (e.g. 0.01667 for 100 rpm, 60.0 for 60 R)."""
        q = self.spec.q
        return float(self.raw) if q is None else from_fixed(self.raw, q)


@dataclass(frozen=True, slots=True)
class Request(_CommandValue):
    """A host -> drive frame. ``raw`` is the parameter as sent (0 when the command has none)."""

    cmd: int
    raw: int

    def encode(self) -> bytes:
        return bytes([self.cmd]) + _pack(self.spec.request, self.raw)


@dataclass(frozen=True, slots=True)
class ValueReply(_CommandValue):
    """Reply to a read of class 1-3: ``raw`` as received, ``value`` IQ-decoded."""

    cmd: int
    raw: int

    def encode(self) -> bytes:
        return bytes([self.cmd]) + _pack(self.spec.reply, self.raw)


@dataclass(frozen=True, slots=True)
class WriteAck:
    cmd: int
    ok: bool

    def encode(self) -> bytes:
        return bytes([self.cmd, 1 if self.ok else 0])


@dataclass(frozen=True, slots=True)
class AlarmReply:
    word: int

    @property
    def cmd(self) -> int:
        return int(Cmd.READ_ALARM)

    @property
    def alarms(self) -> Alarm:
        return Alarm(self.word)

    def encode(self) -> bytes:
        return bytes([Cmd.READ_ALARM]) + struct.pack(">H", self.word)


@dataclass(frozen=True, slots=True)
class SerialReply:
    serial: bytes

    @property
    def cmd(self) -> int:
        return int(Cmd.SERIAL_NUMBER)

    def encode(self) -> bytes:
        return bytes([Cmd.SERIAL_NUMBER]) + bytes(self.serial)


@dataclass(frozen=True, slots=True)
class CvpReply:
    """0x94: position int24 IQ16 (R), velocity int16 IQ14 (of 6000 rpm), current int16 IQ14 (of full scale)."""

    position_raw: int
    velocity_raw: int
    current_raw: int

    @property
    def cmd(self) -> int:
        return int(Cmd.READ_CVP)

    @property
    def position_r(self) -> float:
        return from_fixed(self.position_raw, 16)

    @property
    def velocity_rpm(self) -> float:
        return from_fixed(self.velocity_raw, 14) * VELOCITY_FULL_SCALE_RPM

    def current_a(self, full_scale_a: float) -> float:
        return from_fixed(self.current_raw, 14) * full_scale_a

    @classmethod
    def from_values(cls, position_r: float, velocity_rpm: float, current_a: float, full_scale_a: float) -> CvpReply:
        """Saturates velocity and current at full scale, as the drive's int16 telemetry does."""
        vel = max(-1.0, min(velocity_rpm / VELOCITY_FULL_SCALE_RPM, _IQ14_MAX))
        cur = max(-1.0, min(current_a / full_scale_a, _IQ14_MAX))
        return cls(to_fixed(position_r, 16, 24), to_fixed(vel, 14, 16), to_fixed(cur, 14, 16))

    def encode(self) -> bytes:
        p = self.position_raw & 0xFFFFFF
        return bytes([Cmd.READ_CVP, p >> 16, (p >> 8) & 0xFF, p & 0xFF]) + struct.pack(
            ">hh", self.velocity_raw, self.current_raw
        )


Reply = ValueReply | WriteAck | AlarmReply | SerialReply | CvpReply

# Fast paths for the frames of every 1 kHz cycle (a drive model answers them every physics step).
# Byte-identical to the typed classes (tested): ``encode_cvp(...) == CvpReply.from_values(...).encode()``
# and ``decode_setpoint(d) == (cmd, decode_request(d).value)``.
_SETPOINT_CMDS = frozenset({0x08, 0x09, 0x0A})
_TWO_I16 = struct.Struct(">hh")
_IQ24 = float(1 << 24)


def encode_cvp(position_r: float, velocity_rpm: float, current_a: float, full_scale_a: float) -> bytes:
    """The 0x94 reply's 8 bytes, saturating like :meth:`CvpReply.from_values`."""
    vel = max(-1.0, min(velocity_rpm / VELOCITY_FULL_SCALE_RPM, _IQ14_MAX))
    cur = max(-1.0, min(current_a / full_scale_a, _IQ14_MAX))
    p = to_fixed(position_r, 16, 24) & 0xFFFFFF
    return bytes((0x94, p >> 16, (p >> 8) & 0xFF, p & 0xFF)) + _TWO_I16.pack(round(vel * 16384), round(cur * 16384))


def decode_setpoint(data: bytes) -> tuple[int, float] | None:
    """(command, IQ24 value) when ``data`` is a well-formed 0x08/0x09/0x0A setpoint, else None."""
    if len(data) == 5 and data[0] in _SETPOINT_CMDS:
        return data[0], int.from_bytes(data[1:5], "big", signed=True) / _IQ24
    return None


def _spec_for(data: bytes) -> CommandSpec:
    if len(data) == 0:
        raise InnfosDecodeError("empty frame: an INNFOS frame starts with its command byte")
    spec = COMMANDS.get(data[0])
    if spec is None:
        raise UnknownCommandError(f"unknown INNFOS command 0x{data[0]:02X}")
    return spec


def decode_request(data: bytes) -> Request:
    """Host -> drive. Raises :class:`InnfosDecodeError` on a wrong length or unknown command."""
    data = bytes(data)
    spec = _spec_for(data)
    if len(data) != spec.request_dlc:
        raise InnfosDecodeError(f"{spec.name} (0x{spec.cmd:02X}) request needs DLC {spec.request_dlc}, got {len(data)}")
    raw = _unpack(spec.request, data[1:])
    assert isinstance(raw, int)
    return Request(spec.cmd, raw)


def decode_reply(data: bytes) -> Reply:
    """Drive -> host. The command byte tells the class, so a reply decodes without its request."""
    data = bytes(data)
    spec = _spec_for(data)
    if spec.no_reply:
        raise InnfosDecodeError(f"{spec.name} (0x{spec.cmd:02X}) is never answered; this is not a reply")
    if len(data) != spec.reply_dlc:
        raise InnfosDecodeError(f"{spec.name} (0x{spec.cmd:02X}) reply needs DLC {spec.reply_dlc}, got {len(data)}")
    if spec.is_write:
        if data[1] not in (0, 1):
            raise InnfosDecodeError(f"{spec.name} acknowledgement must be 0 or 1, got {data[1]}")
        return WriteAck(spec.cmd, data[1] == 1)
    if spec.reply is Layout.CVP:
        p = int.from_bytes(data[1:4], "big", signed=True)
        v, c = struct.unpack(">hh", data[4:8])
        return CvpReply(p, v, c)
    if spec.cmd == Cmd.READ_ALARM:
        return AlarmReply(struct.unpack(">H", data[1:3])[0])
    if spec.reply is Layout.SERIAL:
        return SerialReply(data[1:5])
    raw = _unpack(spec.reply, data[1:])
    assert isinstance(raw, int)
    return ValueReply(spec.cmd, raw)


# --------------------------------------------------------------------------------------------------
# Request builders (sans-I/O: bytes only; the driver sends them)
# --------------------------------------------------------------------------------------------------


def make_read(cmd: int) -> bytes:
    spec = COMMANDS[cmd]
    if spec.is_write:
        raise ValueError(f"{spec.name} is a write")
    return bytes([cmd])


def make_write(cmd: int, value: float) -> bytes:
    """A write of class 1-3 from its IQ value (already normalised for velocity/current)."""
    spec = COMMANDS[cmd]
    if not spec.is_write or spec.request is Layout.NONE:
        raise ValueError(f"{spec.name} takes no parameter")
    if spec.request is Layout.U8:
        raw = int(value)
        if not 0 <= raw <= 255:
            raise ValueError(f"{spec.name}: {value!r} is not a byte")
    else:
        raw = to_fixed(value, spec.q or 0, 16 if spec.request is Layout.I16 else 32)
    return Request(cmd, raw).encode()


def make_action(cmd: int) -> bytes:
    spec = COMMANDS[cmd]
    if not (spec.is_write and spec.request is Layout.NONE):
        raise ValueError(f"{spec.name} is not a parameterless write")
    return bytes([cmd])


def make_power(on: bool) -> bytes:
    return make_write(Cmd.SET_POWER, 1 if on else 0)


def make_mode(mode: Mode) -> bytes:
    return make_write(Cmd.SET_MODE, int(mode))


def make_position(position_r: float) -> bytes:
    """0x0A, motor revolutions (IQ24). No reply."""
    return make_write(Cmd.SET_POSITION, position_r)


def make_velocity(velocity_rpm: float) -> bytes:
    """0x09, motor rpm normalised to 6000 rpm (IQ24). No reply."""
    return make_write(Cmd.SET_VELOCITY, velocity_rpm / VELOCITY_FULL_SCALE_RPM)


def make_current(current_a: float, full_scale_a: float) -> bytes:
    """0x08, amperes normalised to the drive's full scale (IQ24). No reply."""
    return make_write(Cmd.SET_CURRENT, current_a / full_scale_a)


def make_current_limit(current_a: float, full_scale_a: float) -> bytes:
    return make_write(Cmd.SET_CURRENT_LIMIT, current_a / full_scale_a)


def make_velocity_limit(velocity_rpm: float) -> bytes:
    return make_write(Cmd.SET_VELOCITY_LIMIT, velocity_rpm / VELOCITY_FULL_SCALE_RPM)


def describe(data: bytes, *, reply: bool) -> str:
    """One human line for a frame (the CLI monitor and logs)."""
    try:
        if reply:
            r = decode_reply(data)
            if isinstance(r, CvpReply):
                return f"CVP pos={r.position_r:.5f} R vel={r.velocity_rpm:.1f} rpm cur={r.current_raw / 16384:.4f} FS"
            if isinstance(r, AlarmReply):
                return f"ALARM {r.alarms!r}"
            if isinstance(r, WriteAck):
                return f"{COMMANDS[r.cmd].name} -> {'ok' if r.ok else 'FAIL'}"
            if isinstance(r, SerialReply):
                return f"SERIAL {r.serial.hex()}"
            return f"{COMMANDS[r.cmd].name} = {r.value:g}"
        q = decode_request(data)
        return q.spec.name if q.spec.request is Layout.NONE else f"{q.spec.name} {q.value:g}"
    except InnfosDecodeError as exc:
        return f"? {exc}"
