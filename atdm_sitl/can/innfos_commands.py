"""INNFOS (MINTASCA) SCA CAN protocol: the command table — codes, parameter layouts, IQ formats, units.

A declarative table: the frame codec (:mod:`.innfos_codec`) reads it, the drive model and the host
driver name commands by it.

Sources (restated in docs/can-protocols.md §1): innfos/wiki ``en/pages/CAN_Communication_Protocol.md``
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
bits, so we carry it raw (uint16), as docs/can-protocols.md §1.3 states.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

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
