"""INNFOS (MINTASCA) SCA CAN protocol: frames <-> typed values. Pure: no bus, no clock.

Sources (restated in shared/docs/motors-can.md): innfos/wiki ``en/pages/CAN_Communication_Protocol.md``
(frame classes, command tables A.1/A.2, mode table B, alarm table C, worked examples D) and
mintasca/INNFOS_CAN_SDK_STM32 ``SCA/SCA_Protocol.h`` / ``SCA_Protocol.c`` (the command codes the
wiki omits: 0x45 voltage, 0x53 current full scale, 0x5F/0x60 temperatures, 0x58/0x59 and 0x5A/0x5B
limits, 0x6B-0x6E motor protect/recover temperatures, 0x8B/0x8C position-limit enable, 0x94 CVP).

Frame layout: CAN 2.0A data frame, arbitration ID = device address (request and reply share it),
``data[0]`` = command, parameters big-endian fixed point (TI IQmath, value = raw / 2**Q):

======================  =================================  ==========================================
class                   request                            reply
======================  =================================  ==========================================
read 1 (u8)             ``[cmd]``                          ``[cmd, u8]``
read 2 (IQ8 / IQ10)     ``[cmd]``                          ``[cmd, int16]`` (0x45 voltage: uint16 IQ10,
                                                           0xFF alarm word: raw uint16)
read 3 (IQ24)           ``[cmd]``                          ``[cmd, int32]``
read 4 (CVP 0x94)       ``[0x94]``                         ``[0x94, int24 IQ16 R, int16 IQ14, int16 IQ14]``
read 5 (serial 0x02)    ``[0x02]``                         ``[0x02, 4 bytes]``
write 1 (u8)            ``[cmd, u8]``                      ``[cmd, 1 ok | 0 fail]``
write 2 (IQ8)           ``[cmd, int16]``                   ``[cmd, 1 | 0]``
write 3 (IQ24)          ``[cmd, int32]``                   ``[cmd, 1 | 0]``; **none** for 0x08/0x09/0x0A
write 4 (action)        ``[cmd]``                          ``[cmd, 1 | 0]``
======================  =================================  ==========================================

Scaling: velocity and current are normalised to full scale (6000 rpm; the current full scale the
drive reports with 0x53, 16.5 A for the NE30); position is in motor revolutions (before the 36:1
gearbox), +-128 R. Voltage (0x45) is IQ10: the STM32 SDK reads it into an int16, which tops out at
32 V below the 42 V nominal supply, so we carry it unsigned (uint16 IQ10, 0-64 V). The alarm word: the wiki lists 0xFF among the IQ8 reads but calls it "special";
the STM32 SDK divides it by 2**8 before testing bits 0x0001..0x0400, which cannot work for the low
bits, so we carry it raw (uint16), as motors-can.md states.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

from atdm_sitl.errors import ProtocolError

#: Velocity full scale of every SCA (SCA_Protocol.h ``Velocity_Max``), rpm at the motor.
VELOCITY_FULL_SCALE_RPM = 6000.0
#: Position range of the multi-turn counter (IQ24 in int32, IQ16 in int24): [-128, 128) motor revolutions.
POSITION_RANGE_R = 128.0


class Cmd(enum.IntEnum):
    HEARTBEAT = 0x00
    SERIAL_NUMBER = 0x02
    READ_CURRENT = 0x04
    READ_VELOCITY = 0x05
    READ_POSITION = 0x06
    SET_MODE = 0x07
    SET_CURRENT = 0x08
    SET_VELOCITY = 0x09
    SET_POSITION = 0x0A
    SAVE = 0x0D
    SET_POWER = 0x2A
    READ_POWER = 0x2B
    READ_VOLTAGE = 0x45
    READ_CURRENT_FULL_SCALE = 0x53
    READ_MODE = 0x55
    SET_CURRENT_LIMIT = 0x58
    READ_CURRENT_LIMIT = 0x59
    SET_VELOCITY_LIMIT = 0x5A
    READ_VELOCITY_LIMIT = 0x5B
    READ_MOTOR_TEMP = 0x5F
    READ_INVERTER_TEMP = 0x60
    SET_INVERTER_PROTECT_TEMP = 0x61
    READ_INVERTER_PROTECT_TEMP = 0x62
    SET_INVERTER_RECOVER_TEMP = 0x63
    READ_INVERTER_RECOVER_TEMP = 0x64
    SET_MOTOR_PROTECT_TEMP = 0x6B
    READ_MOTOR_PROTECT_TEMP = 0x6C
    SET_MOTOR_RECOVER_TEMP = 0x6D
    READ_MOTOR_RECOVER_TEMP = 0x6E
    SET_POSITION_LIMIT_HIGH = 0x83
    SET_POSITION_LIMIT_LOW = 0x84
    READ_POSITION_LIMIT_HIGH = 0x85
    READ_POSITION_LIMIT_LOW = 0x86
    READ_POSITION_LIMIT_ENABLE = 0x8B
    SET_POSITION_LIMIT_ENABLE = 0x8C
    READ_CVP = 0x94
    READ_LAST_STATE = 0xB0
    CLEAR_ALARM = 0xFE
    READ_ALARM = 0xFF


class Mode(enum.IntEnum):
    """Appendix B of the wiki."""

    CURRENT = 1
    VELOCITY = 2
    POSITION = 3
    PROFILE_POSITION = 6
    PROFILE_VELOCITY = 7
    HOMING = 8


class Alarm(enum.IntFlag):
    """Appendix C of the wiki; several bits can be set at once. Latched until 0xFE."""

    OVER_VOLTAGE = 0x0001
    UNDER_VOLTAGE = 0x0002
    LOCKED_ROTOR = 0x0004
    OVER_TEMPERATURE = 0x0008
    PARAMETER_RW = 0x0010
    MULTI_TURN = 0x0020
    INVERTER_TEMP_SENSOR = 0x0040
    CAN_COMM = 0x0080
    MOTOR_TEMP_SENSOR = 0x0100
    POSITION_STEP = 0x0200
    GATE_DRIVER = 0x0400
    #: NOT an INNFOS alarm: the simulator's way to surface "tendon broken / no load" that the plant
    #: detected. A real host decodes it as "device exception" (a bit outside the table), which the
    #: STM32 SDK reports as WARN_DVICE.
    SIM_LOAD_LOST = 0x8000


class Layout(enum.Enum):
    """Parameter layout after the command byte."""

    NONE = "none"  # no parameter
    U8 = "u8"
    I16 = "i16"
    I32 = "i32"
    U16 = "u16"  # raw word (alarm)
    SERIAL = "serial"  # 4 opaque bytes
    CVP = "cvp"  # int24 + int16 + int16


_LAYOUT_SIZE = {
    Layout.NONE: 0,
    Layout.U8: 1,
    Layout.I16: 2,
    Layout.I32: 4,
    Layout.U16: 2,
    Layout.SERIAL: 4,
    Layout.CVP: 7,
}


class Quantity(enum.Enum):
    """What an IQ number means, so a caller can turn it into SI units."""

    RAW = "raw"  # a flag, mode, word or unscaled IQ value
    VELOCITY = "velocity"  # fraction of VELOCITY_FULL_SCALE_RPM
    CURRENT = "current"  # fraction of the current full scale (0x53)
    POSITION = "position"  # motor revolutions
    CELSIUS = "celsius"
    VOLT = "volt"
    AMPERE = "ampere"  # absolute amperes (0x53 itself)


@dataclass(frozen=True, slots=True)
class CommandSpec:
    cmd: int
    name: str
    is_write: bool
    request: Layout
    reply: Layout  # NONE here means "no reply at all" only when no_reply is set
    q: int | None  # IQ format of the parameter (request for writes, reply for reads)
    quantity: Quantity
    no_reply: bool = False

    @property
    def request_dlc(self) -> int:
        return 1 + _LAYOUT_SIZE[self.request]

    @property
    def reply_dlc(self) -> int:
        return 0 if self.no_reply else 1 + _LAYOUT_SIZE[self.reply]


def _r(cmd: Cmd, reply: Layout, q: int | None = None, quantity: Quantity = Quantity.RAW) -> CommandSpec:
    return CommandSpec(int(cmd), cmd.name, False, Layout.NONE, reply, q, quantity)


def _w(
    cmd: Cmd, request: Layout, q: int | None = None, quantity: Quantity = Quantity.RAW, no_reply: bool = False
) -> CommandSpec:
    return CommandSpec(int(cmd), cmd.name, True, request, Layout.U8, q, quantity, no_reply)


#: Every command this codec knows, by code. Anything else is "unknown" (a drive ignores it).
COMMANDS: dict[int, CommandSpec] = {
    s.cmd: s
    for s in (
        _r(Cmd.HEARTBEAT, Layout.U8),
        _r(Cmd.SERIAL_NUMBER, Layout.SERIAL),
        _r(Cmd.READ_CURRENT, Layout.I32, 24, Quantity.CURRENT),
        _r(Cmd.READ_VELOCITY, Layout.I32, 24, Quantity.VELOCITY),
        _r(Cmd.READ_POSITION, Layout.I32, 24, Quantity.POSITION),
        _w(Cmd.SET_MODE, Layout.U8),
        _w(Cmd.SET_CURRENT, Layout.I32, 24, Quantity.CURRENT, no_reply=True),
        _w(Cmd.SET_VELOCITY, Layout.I32, 24, Quantity.VELOCITY, no_reply=True),
        _w(Cmd.SET_POSITION, Layout.I32, 24, Quantity.POSITION, no_reply=True),
        _w(Cmd.SAVE, Layout.NONE),
        _w(Cmd.SET_POWER, Layout.U8),
        _r(Cmd.READ_POWER, Layout.U8),
        _r(Cmd.READ_VOLTAGE, Layout.U16, 10, Quantity.VOLT),
        _r(Cmd.READ_CURRENT_FULL_SCALE, Layout.I16, 8, Quantity.AMPERE),
        _r(Cmd.READ_MODE, Layout.U8),
        _w(Cmd.SET_CURRENT_LIMIT, Layout.I32, 24, Quantity.CURRENT),
        _r(Cmd.READ_CURRENT_LIMIT, Layout.I32, 24, Quantity.CURRENT),
        _w(Cmd.SET_VELOCITY_LIMIT, Layout.I32, 24, Quantity.VELOCITY),
        _r(Cmd.READ_VELOCITY_LIMIT, Layout.I32, 24, Quantity.VELOCITY),
        _r(Cmd.READ_MOTOR_TEMP, Layout.I16, 8, Quantity.CELSIUS),
        _r(Cmd.READ_INVERTER_TEMP, Layout.I16, 8, Quantity.CELSIUS),
        _w(Cmd.SET_INVERTER_PROTECT_TEMP, Layout.I16, 8, Quantity.CELSIUS),
        _r(Cmd.READ_INVERTER_PROTECT_TEMP, Layout.I16, 8, Quantity.CELSIUS),
        _w(Cmd.SET_INVERTER_RECOVER_TEMP, Layout.I16, 8, Quantity.CELSIUS),
        _r(Cmd.READ_INVERTER_RECOVER_TEMP, Layout.I16, 8, Quantity.CELSIUS),
        _w(Cmd.SET_MOTOR_PROTECT_TEMP, Layout.I16, 8, Quantity.CELSIUS),
        _r(Cmd.READ_MOTOR_PROTECT_TEMP, Layout.I16, 8, Quantity.CELSIUS),
        _w(Cmd.SET_MOTOR_RECOVER_TEMP, Layout.I16, 8, Quantity.CELSIUS),
        _r(Cmd.READ_MOTOR_RECOVER_TEMP, Layout.I16, 8, Quantity.CELSIUS),
        _w(Cmd.SET_POSITION_LIMIT_HIGH, Layout.I32, 24, Quantity.POSITION),
        _w(Cmd.SET_POSITION_LIMIT_LOW, Layout.I32, 24, Quantity.POSITION),
        _r(Cmd.READ_POSITION_LIMIT_HIGH, Layout.I32, 24, Quantity.POSITION),
        _r(Cmd.READ_POSITION_LIMIT_LOW, Layout.I32, 24, Quantity.POSITION),
        _r(Cmd.READ_POSITION_LIMIT_ENABLE, Layout.U8),
        _w(Cmd.SET_POSITION_LIMIT_ENABLE, Layout.U8),
        _r(Cmd.READ_CVP, Layout.CVP),
        _r(Cmd.READ_LAST_STATE, Layout.U8),
        _w(Cmd.CLEAR_ALARM, Layout.NONE),
        _r(Cmd.READ_ALARM, Layout.U16),
    )
}

#: Setpoint writes that the drive never answers (wiki A.2.3, "no return data").
NO_REPLY_COMMANDS = frozenset(c for c, s in COMMANDS.items() if s.no_reply)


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
        vel = max(-1.0, min(velocity_rpm / VELOCITY_FULL_SCALE_RPM, 32767 / 16384))
        cur = max(-1.0, min(current_a / full_scale_a, 32767 / 16384))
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
    vel = max(-1.0, min(velocity_rpm / VELOCITY_FULL_SCALE_RPM, 32767 / 16384))
    cur = max(-1.0, min(current_a / full_scale_a, 32767 / 16384))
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
