"""ROBOTIS Dynamixel Protocol 2.0: packets, byte stuffing, CRC, status errors, XM430 control table.

Pure: bytes in, typed values out. Sources: ROBOTIS e-manual ``docs/en/dxl/protocol2.md`` and
``docs/en/dxl/x/xm430-w350.md``; DynamixelSDK ``protocol2_packet_handler.py`` (the reference
implementation the tests run against).

Packet: ``FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAMS | CRC_L CRC_H``; LEN counts INST, PARAMS and
CRC (params + 3). Byte stuffing: wherever ``FF FF FD`` appears from INST to the end of PARAMS, an
extra ``FD`` follows it (and LEN counts the stuffed length); the CRC covers the stuffed packet.
CRC-16: polynomial 0x8005, initial 0, not reflected, no final XOR (CRC-16/BUYPASS).
Status packets carry INST 0x55 and an error byte first in PARAMS.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, field

from atdm_sitl.errors import ProtocolError

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC  # 253 is reserved, 254 broadcast


class Instruction(enum.IntEnum):
    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    BULK_READ = 0x92
    BULK_WRITE = 0x93


class StatusError(enum.IntEnum):
    """Low 7 bits of the status error byte; bit 7 is the hardware alert flag."""

    NONE = 0
    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7


ALERT_BIT = 0x80


class HardwareError(enum.IntFlag):
    """Hardware Error Status (address 70) of the X series."""

    INPUT_VOLTAGE = 0x01
    OVERHEATING = 0x04
    MOTOR_ENCODER = 0x08
    ELECTRICAL_SHOCK = 0x10
    OVERLOAD = 0x20
    #: NOT a ROBOTIS bit (bit 6 is unused): the simulator's "tendon broken / no load" from the plant.
    SIM_LOAD_LOST = 0x40


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16 poly 0x8005, init 0, MSB first (the e-manual's ``update_crc``)."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert ``FD`` after every ``FF FF FD`` in INST+PARAMS."""
    out = bytearray()
    for b in body:
        out.append(b)
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # drop the stuffing byte
        i += 1
    return bytes(out)


class DynamixelDecodeError(ProtocolError):
    """Not a valid Protocol 2.0 packet."""


class CrcError(DynamixelDecodeError):
    pass


@dataclass(frozen=True, slots=True)
class Packet:
    """An instruction or status packet, parameters unstuffed."""

    device_id: int
    instruction: int
    params: bytes = b""

    @property
    def is_status(self) -> bool:
        return self.instruction == Instruction.STATUS

    @property
    def error(self) -> int:
        """Status error byte (status packets only)."""
        return self.params[0] if self.is_status and self.params else 0

    @property
    def data(self) -> bytes:
        """Status payload after the error byte."""
        return self.params[1:] if self.is_status else self.params

    def encode(self) -> bytes:
        body = stuff(bytes([self.instruction]) + bytes(self.params))
        length = len(body) + 2
        pkt = HEADER + bytes([self.device_id]) + struct.pack("<H", length) + body
        return pkt + struct.pack("<H", crc16(pkt))


def status(device_id: int, error: int = 0, data: bytes = b"") -> Packet:
    return Packet(device_id, Instruction.STATUS, bytes([error]) + bytes(data))


def decode(pkt: bytes) -> Packet:
    """One complete packet (header to CRC) -> :class:`Packet`; raises on header, length or CRC."""
    pkt = bytes(pkt)
    if len(pkt) < 10 or pkt[:4] != HEADER:
        raise DynamixelDecodeError(f"not a Protocol 2.0 packet: {pkt[:10].hex(' ')}")
    length = pkt[5] | (pkt[6] << 8)
    if len(pkt) != 7 + length:
        raise DynamixelDecodeError(f"LEN says {7 + length} bytes, got {len(pkt)}")
    want = crc16(pkt[:-2])
    got = pkt[-2] | (pkt[-1] << 8)
    if want != got:
        raise CrcError(f"CRC 0x{got:04X} != computed 0x{want:04X}")
    body = unstuff(pkt[7:-2])
    return Packet(pkt[4], body[0], body[1:])


class PacketParser:
    """Byte stream -> packets, resynchronising on garbage (what a servo's UART state machine does).

    ``feed()`` returns every complete packet, in order, as ``Packet`` or the decode error it raised
    (so a caller can count CRC errors); bytes that cannot start a header are skipped.
    """

    #: A length above this is treated as garbage (an XM430's buffer is far smaller).
    MAX_LENGTH = 1024

    def __init__(self) -> None:
        self._buf = bytearray()
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> list[Packet | DynamixelDecodeError]:
        self._buf += data
        out: list[Packet | DynamixelDecodeError] = []
        while True:
            start = self._buf.find(HEADER[:3])
            if start < 0:
                keep = 2 if self._buf.endswith(b"\xff\xff") else (1 if self._buf.endswith(b"\xff") else 0)
                self.skipped_bytes += len(self._buf) - keep
                del self._buf[: len(self._buf) - keep]
                return out
            if start:
                self.skipped_bytes += start
                del self._buf[:start]
            if len(self._buf) < 7:
                return out
            if self._buf[3] != 0x00:
                self.skipped_bytes += 1
                del self._buf[:1]
                continue
            length = self._buf[5] | (self._buf[6] << 8)
            if length < 3 or length > self.MAX_LENGTH:
                self.skipped_bytes += 1
                del self._buf[:1]
                continue
            if len(self._buf) < 7 + length:
                return out
            raw = bytes(self._buf[: 7 + length])
            try:
                out.append(decode(raw))
                del self._buf[: 7 + length]
            except DynamixelDecodeError as exc:
                out.append(exc)
                # A bad packet: drop its first byte and rescan, so a real header inside it is found.
                self.skipped_bytes += 1
                del self._buf[:1]

    def reset(self) -> None:
        self._buf.clear()


# --------------------------------------------------------------------------------------------------
# Instruction builders (the host side; dynamixel_sdk is the other implementation tests compare with)
# --------------------------------------------------------------------------------------------------


def ping(device_id: int) -> Packet:
    return Packet(device_id, Instruction.PING)


def read(device_id: int, address: int, length: int) -> Packet:
    return Packet(device_id, Instruction.READ, struct.pack("<HH", address, length))


def write(device_id: int, address: int, data: bytes) -> Packet:
    return Packet(device_id, Instruction.WRITE, struct.pack("<H", address) + bytes(data))


def reg_write(device_id: int, address: int, data: bytes) -> Packet:
    return Packet(device_id, Instruction.REG_WRITE, struct.pack("<H", address) + bytes(data))


def action(device_id: int = BROADCAST_ID) -> Packet:
    return Packet(device_id, Instruction.ACTION)


def reboot(device_id: int) -> Packet:
    return Packet(device_id, Instruction.REBOOT)


def factory_reset(device_id: int, option: int = 0xFF) -> Packet:
    return Packet(device_id, Instruction.FACTORY_RESET, bytes([option]))


def clear_multiturn(device_id: int) -> Packet:
    return Packet(device_id, Instruction.CLEAR, b"\x01\x44\x58\x4c\x22")


def sync_read(address: int, length: int, ids: list[int]) -> Packet:
    return Packet(BROADCAST_ID, Instruction.SYNC_READ, struct.pack("<HH", address, length) + bytes(ids))


def sync_write(address: int, length: int, items: dict[int, bytes]) -> Packet:
    params = struct.pack("<HH", address, length)
    for dxl_id, data in items.items():
        if len(data) != length:
            raise ValueError(f"sync write: ID {dxl_id} data is {len(data)} bytes, not {length}")
        params += bytes([dxl_id]) + bytes(data)
    return Packet(BROADCAST_ID, Instruction.SYNC_WRITE, params)


def bulk_read(items: list[tuple[int, int, int]]) -> Packet:
    """items: (id, address, length)."""
    return Packet(
        BROADCAST_ID, Instruction.BULK_READ, b"".join(bytes([i]) + struct.pack("<HH", a, n) for i, a, n in items)
    )


def bulk_write(items: list[tuple[int, int, bytes]]) -> Packet:
    """items: (id, address, data)."""
    return Packet(
        BROADCAST_ID,
        Instruction.BULK_WRITE,
        b"".join(bytes([i]) + struct.pack("<HH", a, len(d)) + bytes(d) for i, a, d in items),
    )


# --------------------------------------------------------------------------------------------------
# XM430-W350 control table (e-manual xm430-w350.md, firmware 4x)
# --------------------------------------------------------------------------------------------------


class Access(enum.Enum):
    R = "R"
    RW = "RW"


@dataclass(frozen=True, slots=True)
class Item:
    name: str
    address: int
    size: int
    access: Access
    initial: int
    lo: int | None = None
    hi: int | None = None
    signed: bool = False

    @property
    def eeprom(self) -> bool:
        return self.address < 64


def _i(
    name: str,
    address: int,
    size: int,
    access: str,
    initial: int,
    lo: int | None = None,
    hi: int | None = None,
    signed: bool = False,
) -> Item:
    return Item(name, address, size, Access(access), initial, lo, hi, signed)


#: Address -> item. Values: XM430-W350 factory defaults; ranges as the e-manual gives them.
XM430_CONTROL_TABLE: dict[int, Item] = {
    it.address: it
    for it in (
        _i("model_number", 0, 2, "R", 1020),
        _i("model_information", 2, 4, "R", 0),
        _i("firmware_version", 6, 1, "R", 48),
        _i("id", 7, 1, "RW", 1, 0, 252),
        _i("baud_rate", 8, 1, "RW", 1, 0, 7),
        _i("return_delay_time", 9, 1, "RW", 250, 0, 254),
        _i("drive_mode", 10, 1, "RW", 0, 0, 13),
        _i("operating_mode", 11, 1, "RW", 3, 0, 16),
        _i("secondary_id", 12, 1, "RW", 255, 0, 255),
        _i("protocol_type", 13, 1, "RW", 2, 1, 2),
        _i("homing_offset", 20, 4, "RW", 0, -1044479, 1044479, True),
        _i("moving_threshold", 24, 4, "RW", 10, 0, 1023),
        _i("temperature_limit", 31, 1, "RW", 80, 0, 100),
        _i("max_voltage_limit", 32, 2, "RW", 160, 95, 160),
        _i("min_voltage_limit", 34, 2, "RW", 95, 95, 160),
        _i("pwm_limit", 36, 2, "RW", 885, 0, 885),
        _i("current_limit", 38, 2, "RW", 1193, 0, 1193),
        _i("velocity_limit", 44, 4, "RW", 200, 0, 1023),
        _i("max_position_limit", 48, 4, "RW", 4095, 0, 4095),
        _i("min_position_limit", 52, 4, "RW", 0, 0, 4095),
        _i("startup_configuration", 60, 1, "RW", 0, 0, 3),
        _i("shutdown", 63, 1, "RW", 52, 0, 255),
        _i("torque_enable", 64, 1, "RW", 0, 0, 1),
        _i("led", 65, 1, "RW", 0, 0, 1),
        _i("status_return_level", 68, 1, "RW", 2, 0, 2),
        _i("registered_instruction", 69, 1, "R", 0),
        _i("hardware_error_status", 70, 1, "R", 0),
        _i("velocity_i_gain", 76, 2, "RW", 1920, 0, 16383),
        _i("velocity_p_gain", 78, 2, "RW", 100, 0, 16383),
        _i("position_d_gain", 80, 2, "RW", 0, 0, 16383),
        _i("position_i_gain", 82, 2, "RW", 0, 0, 16383),
        _i("position_p_gain", 84, 2, "RW", 800, 0, 16383),
        _i("bus_watchdog", 98, 1, "RW", 0, 0, 127),
        _i("goal_pwm", 100, 2, "RW", 0, -885, 885, True),
        _i("goal_current", 102, 2, "RW", 0, -1193, 1193, True),
        _i("goal_velocity", 104, 4, "RW", 0, -1023, 1023, True),
        _i("profile_acceleration", 108, 4, "RW", 0, 0, 32767),
        _i("profile_velocity", 112, 4, "RW", 0, 0, 32767),
        _i("goal_position", 116, 4, "RW", 0, -1048575, 1048575, True),
        _i("realtime_tick", 120, 2, "R", 0),
        _i("moving", 122, 1, "R", 0),
        _i("moving_status", 123, 1, "R", 0),
        _i("present_pwm", 124, 2, "R", 0, signed=True),
        _i("present_current", 126, 2, "R", 0, signed=True),
        _i("present_velocity", 128, 4, "R", 0, signed=True),
        _i("present_position", 132, 4, "R", 0, signed=True),
        _i("velocity_trajectory", 136, 4, "R", 0, signed=True),
        _i("position_trajectory", 140, 4, "R", 0, signed=True),
        _i("present_input_voltage", 144, 2, "R", 120),
        _i("present_temperature", 146, 1, "R", 25),
    )
}

#: Control-table size in bytes (the indirect-address area 168.. is not modelled).
XM430_TABLE_SIZE = 147
XM430_MODEL_NUMBER = 1020
ADDR = {it.name: it.address for it in XM430_CONTROL_TABLE.values()}
#: Operating modes (address 11).
MODE_CURRENT, MODE_VELOCITY, MODE_POSITION, MODE_EXTENDED_POSITION, MODE_CURRENT_POSITION, MODE_PWM = 0, 1, 3, 4, 5, 16
#: Unit of each quantity (e-manual): Goal Current 2.69 mA, velocity 0.229 rpm, position 4096/rev.
CURRENT_UNIT_A = 2.69e-3
VELOCITY_UNIT_RPM = 0.229
TICKS_PER_REV = 4096
#: Baud Rate (address 8) -> bit/s.
BAUD_RATES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}


def item_at(address: int) -> Item | None:
    return XM430_CONTROL_TABLE.get(address)


def encode_value(item: Item, value: int) -> bytes:
    return int(value).to_bytes(item.size, "little", signed=item.signed)


def decode_value(item: Item, data: bytes) -> int:
    return int.from_bytes(data, "little", signed=item.signed)


#: name -> (address, size, signed): the control table's hot-path lookups, resolved once.
_LAYOUT = {it.name: (it.address, it.size, it.signed) for it in XM430_CONTROL_TABLE.values()}


@dataclass(slots=True)
class ControlTable:
    """A byte image of the control table, initialised with the factory defaults.

    ``generation`` counts every change made through :meth:`set`, :meth:`write` and
    :meth:`factory_reset`, so a servo model can cache decoded items between changes (change the
    image only through these)."""

    image: bytearray = field(default_factory=lambda: bytearray(XM430_TABLE_SIZE))
    generation: int = 0

    def __post_init__(self) -> None:
        if not any(self.image):
            self.factory_reset()

    def factory_reset(self, keep_id: bool = False, keep_baud: bool = False) -> None:
        old_id, old_baud = self.image[7], self.image[8]
        self.image[:] = bytes(XM430_TABLE_SIZE)
        for it in XM430_CONTROL_TABLE.values():
            self.image[it.address : it.address + it.size] = encode_value(it, it.initial)
        if keep_id:
            self.image[7] = old_id
        if keep_baud:
            self.image[8] = old_baud
        self.generation += 1

    def get(self, name: str) -> int:
        a, n, signed = _LAYOUT[name]
        return int.from_bytes(self.image[a : a + n], "little", signed=signed)

    def set(self, name: str, value: int) -> None:
        a, n, signed = _LAYOUT[name]
        self.image[a : a + n] = int(value).to_bytes(n, "little", signed=signed)
        self.generation += 1

    def write(self, address: int, data: bytes) -> None:
        """Raw bytes at ``address`` (a WRITE packet's payload, already validated by the servo)."""
        self.image[address : address + len(data)] = data
        self.generation += 1

    def read(self, address: int, length: int) -> bytes:
        return bytes(self.image[address : address + length])
