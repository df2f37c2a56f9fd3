"""The ULog file format: encoders that return the bytes of each message. Pure: no files, no clocks.

Written from PX4's "ULog File Format" specification (docs.px4.io, dev_log/ulog_file_format) and
checked against what pyulog's reader (``pyulog/core.py``) accepts. Little endian throughout.

File = a 16-byte header (magic ``ULog\\x01\\x12\\x35``, version 1, ``uint64_t`` start time in us),
then a stream of messages, each ``uint16_t msg_size`` (payload bytes, without these 3), ``uint8_t
msg_type``, payload:

* definitions section: 'B' flag bits (must be the first message), then 'F' formats, 'I' info,
  'M' multi info, 'P' parameters, 'Q' default parameters. It ends at the first 'A' or 'L'/'C'
  (pyulog reads formats only here, so every format comes before the first subscription).
* data section: 'A' subscriptions (``msg_id`` from 0 upward, never reused), 'D' data, 'L'/'C'
  log strings, 'S' sync markers, and 'I'/'M'/'P' (a parameter changed in flight).

Formats here are flat (basic types and fixed-size arrays of them; no nested types). A format whose
fields do not fill a multiple of its largest alignment (8 bytes with a ``uint64_t timestamp``) ends
with ``uint8_t[k] _padding0``, as PX4's generated uORB structs do; by the specification a trailing
padding field is not written in 'D' messages (pyulog rejects data that carries it).
"""

from __future__ import annotations

import enum
import functools
import struct
from collections.abc import Sequence
from dataclasses import dataclass

MAGIC = b"ULog\x01\x12\x35"
FILE_VERSION = 1
SYNC_MAGIC = bytes((0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12))
#: msg_size is a uint16_t.
MAX_PAYLOAD_BYTES = 0xFFFF

MSG_FLAG_BITS = ord("B")
MSG_FORMAT = ord("F")
MSG_INFO = ord("I")
MSG_INFO_MULTIPLE = ord("M")
MSG_PARAMETER = ord("P")
MSG_PARAMETER_DEFAULT = ord("Q")
MSG_ADD_LOGGED = ord("A")
MSG_DATA = ord("D")
MSG_LOGGING = ord("L")
MSG_LOGGING_TAGGED = ord("C")
MSG_SYNC = ord("S")

#: compat_flags[0] bit 0: the log carries 'Q' default-parameter messages (for the parameters whose
#: value differs from their default; none written = every value is its default).
COMPAT_DEFAULT_PARAMETERS = 0x01
#: incompat_flags[0] bit 0: data appended after the end (appended_offsets set). Never set here.
INCOMPAT_DATA_APPENDED = 0x01
#: 'Q' default_types bits: the system default, the current setup's (airframe) default.
DEFAULT_TYPE_SYSTEM = 0x01
DEFAULT_TYPE_CURRENT_SETUP = 0x02


class LogLevel(enum.IntEnum):
    """'L'/'C' log_level: the Linux kernel levels as ASCII digits (the MAVLink MAV_SEVERITY order)."""

    EMERGENCY = ord("0")
    ALERT = ord("1")
    CRITICAL = ord("2")
    ERROR = ord("3")
    WARNING = ord("4")
    NOTICE = ord("5")
    INFO = ord("6")
    DEBUG = ord("7")

    @classmethod
    def from_mav_severity(cls, severity: int) -> LogLevel:
        """MAV_SEVERITY 0 (emergency) .. 7 (debug) -> the same level (out of range: DEBUG)."""
        return cls(ord("0") + severity) if 0 <= severity <= 7 else cls.DEBUG


#: ULog basic type -> (struct code, size in bytes).
BASIC_TYPES: dict[str, tuple[str, int]] = {
    "int8_t": ("b", 1),
    "uint8_t": ("B", 1),
    "int16_t": ("h", 2),
    "uint16_t": ("H", 2),
    "int32_t": ("i", 4),
    "uint32_t": ("I", 4),
    "int64_t": ("q", 8),
    "uint64_t": ("Q", 8),
    "float": ("f", 4),
    "double": ("d", 8),
    "bool": ("?", 1),
    "char": ("c", 1),
}
#: The only timestamp type PX4 writes (the specification also allows narrower ones).
TIMESTAMP_FIELD = "timestamp"
PADDING_PREFIX = "_padding"

_HEADER = struct.Struct("<HB")
_U8 = struct.Struct("<B")
_FLAG_BITS = struct.Struct("<8B8B3Q")
_ADD_LOGGED = struct.Struct("<BH")
_LOGGING = struct.Struct("<BQ")
_LOGGING_TAGGED = struct.Struct("<BHQ")
_FILE_HEADER = struct.Struct("<7sBQ")


@dataclass(frozen=True, slots=True)
class Field:
    """One field of a format: a basic type, a name, and ``array_length`` elements (0 = a scalar).
    A ``char`` array is one value (bytes), every other array contributes ``array_length`` values."""

    type_name: str
    name: str
    array_length: int = 0

    def __post_init__(self) -> None:
        if self.type_name not in BASIC_TYPES:
            raise ValueError(f"field {self.name}: {self.type_name!r} is not a ULog basic type")
        if not self.name or any(c in self.name for c in " :;[]"):
            raise ValueError(f"field name {self.name!r} must be non-empty without ' :;[]'")
        if self.array_length < 0 or self.array_length == 1:
            raise ValueError(f"field {self.name}: array_length must be 0 (scalar) or >= 2")

    @property
    def size(self) -> int:
        return BASIC_TYPES[self.type_name][1] * max(1, self.array_length)

    @property
    def declaration(self) -> str:
        """``type name`` or ``type[n] name`` as the format string carries it."""
        if self.array_length:
            return f"{self.type_name}[{self.array_length}] {self.name}"
        return f"{self.type_name} {self.name}"

    @property
    def struct_code(self) -> str:
        code = BASIC_TYPES[self.type_name][0]
        if self.array_length:
            return f"{self.array_length}s" if code == "c" else f"{self.array_length}{code}"
        return code

    @property
    def value_count(self) -> int:
        return 1 if not self.array_length or self.type_name == "char" else self.array_length


class MessageFormat:
    """A loggable message type: a name and its fields, in the order the data carries them.

    Needs a ``uint64_t timestamp`` field (every subscribed message has one, in microseconds). Declare
    fields largest type first (PX4's generated order) so they need no padding between them.
    """

    __slots__ = ("_payload", "fields", "name", "padding_bytes", "value_count")

    def __init__(self, name: str, fields: Sequence[Field]) -> None:
        if not name or any(c in name for c in " :;[]"):
            raise ValueError(f"message name {name!r} must be non-empty without ' :;[]'")
        names = [f.name for f in fields]
        if len(set(names)) != len(names):
            raise ValueError(f"{name}: duplicate field names")
        ts = [f for f in fields if f.name == TIMESTAMP_FIELD]
        if not ts or ts[0].type_name != "uint64_t" or ts[0].array_length:
            raise ValueError(f"{name}: needs a 'uint64_t timestamp' field")
        if any(f.name.startswith(PADDING_PREFIX) for f in fields):
            raise ValueError(f"{name}: padding fields are added by the format, not declared")
        self.name = name
        self.fields = tuple(fields)
        size = sum(f.size for f in self.fields)
        align = max(BASIC_TYPES[f.type_name][1] for f in self.fields)
        self.padding_bytes = -size % align
        self.value_count = sum(f.value_count for f in self.fields)
        self._payload = "<" + "".join(f.struct_code for f in self.fields)

    @property
    def definition(self) -> str:
        """The 'F' message text: ``name:type field;...;`` (with the trailing padding field)."""
        decls = [f.declaration for f in self.fields]
        if self.padding_bytes:
            decls.append(f"uint8_t[{self.padding_bytes}] {PADDING_PREFIX}0")
        return f"{self.name}:" + "".join(d + ";" for d in decls)

    @property
    def payload_size(self) -> int:
        """Bytes of one sample in a 'D' message (the trailing padding is not written)."""
        return struct.calcsize(self._payload)

    @property
    def payload_struct(self) -> str:
        return self._payload

    def field_names(self) -> list[str]:
        """The flattened names a reader shows (``q[0]`` .. ``q[3]``), in data order."""
        out: list[str] = []
        for f in self.fields:
            if f.array_length:
                out.extend(f"{f.name}[{i}]" for i in range(f.array_length))
            else:
                out.append(f.name)
        return out


def _message(msg_type: int, payload: bytes) -> bytes:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ValueError(f"ULog message {chr(msg_type)!r} of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    return _HEADER.pack(len(payload), msg_type) + payload


# ---- header and definitions section ---------------------------------------------------------------
def file_header(start_time_us: int) -> bytes:
    """The 16-byte file header: magic, version, the logging start time (us)."""
    return _FILE_HEADER.pack(MAGIC, FILE_VERSION, start_time_us)


def flag_bits(compat_flags: int = 0, incompat_flags: int = 0) -> bytes:
    """'B': the compat/incompat flag bits of byte 0 (bytes 1..7 zero), no appended data."""
    if incompat_flags & ~INCOMPAT_DATA_APPENDED:
        raise ValueError(f"undefined incompat flag bits {incompat_flags:#x}: no reader could parse the log")
    if incompat_flags:
        raise ValueError("appended data is not written here (its offsets would be needed)")
    return _message(MSG_FLAG_BITS, _FLAG_BITS.pack(compat_flags, *[0] * 7, incompat_flags, *[0] * 7, 0, 0, 0))


def format_definition(fmt: MessageFormat) -> bytes:
    """'F': one message format."""
    return _message(MSG_FORMAT, fmt.definition.encode("ascii"))


InfoValue = str | bytes | int | float


def _typed(key: str, value: InfoValue, type_name: str | None) -> bytes:
    """``key_len, "type key", value`` as 'I', 'M', 'P' and 'Q' carry it. Without ``type_name``: str
    -> ``char[n]``, int -> ``int32_t``, float -> ``float`` (the types PX4 uses for parameters)."""
    if not key or any(c in key for c in " :;[]"):
        raise ValueError(f"info/parameter key {key!r} must be non-empty without ' :;[]'")
    if isinstance(value, str):
        value = value.encode("utf-8")
    if isinstance(value, bytes):
        if type_name not in (None, f"char[{len(value)}]"):
            raise ValueError(f"{key}: a string value is char[{len(value)}], not {type_name}")
        type_name, raw = f"char[{len(value)}]", value
    else:
        if type_name is None:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{key}: give the type of {value!r}")
            type_name = "int32_t" if isinstance(value, int) else "float"
        if type_name not in BASIC_TYPES or type_name == "char":
            raise ValueError(f"{key}: {type_name!r} is not a numeric ULog basic type")
        raw = struct.pack("<" + BASIC_TYPES[type_name][0], value)
    type_key = f"{type_name} {key}".encode("ascii")
    if len(type_key) > 255:
        raise ValueError(f"{key}: key longer than 255 bytes")
    return _U8.pack(len(type_key)) + type_key + raw


def info(key: str, value: InfoValue, type_name: str | None = None) -> bytes:
    """'I': a key/value (at most once per key in a log), e.g. ``sys_name``, ``ver_sw``."""
    return _message(MSG_INFO, _typed(key, value, type_name))


def info_multiple(key: str, value: InfoValue, *, continued: bool = False, type_name: str | None = None) -> bytes:
    """'M': a key that may repeat; ``continued`` appends to the previous value of that key."""
    return _message(MSG_INFO_MULTIPLE, _U8.pack(1 if continued else 0) + _typed(key, value, type_name))


def _check_param(name: str, value: int | float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"parameter {name}: int32_t or float only, got {value!r}")


def parameter(name: str, value: int | float) -> bytes:
    """'P': a parameter value, ``int32_t`` for an int and ``float`` otherwise."""
    _check_param(name, value)
    return _message(MSG_PARAMETER, _typed(name, value, None))


def default_parameter(name: str, value: int | float, default_types: int = DEFAULT_TYPE_SYSTEM) -> bytes:
    """'Q': a parameter's default, for the default kinds set in ``default_types``."""
    _check_param(name, value)
    if not 0 < default_types <= DEFAULT_TYPE_SYSTEM | DEFAULT_TYPE_CURRENT_SETUP:
        raise ValueError(f"default_types {default_types:#x}: bit 0 (system) and/or bit 1 (current setup)")
    return _message(MSG_PARAMETER_DEFAULT, _U8.pack(default_types) + _typed(name, value, None))


# ---- data section ---------------------------------------------------------------------------------
def add_logged(msg_id: int, message_name: str, multi_id: int = 0) -> bytes:
    """'A': subscribe ``message_name`` (a format's name), instance ``multi_id``, as ``msg_id``."""
    return _message(MSG_ADD_LOGGED, _ADD_LOGGED.pack(multi_id, msg_id) + message_name.encode("ascii"))


def log_message(level: int, timestamp_us: int, text: str) -> bytes:
    """'L': a log string (printf/STATUSTEXT output) at ``level`` (:class:`LogLevel`)."""
    return _message(MSG_LOGGING, _LOGGING.pack(level, timestamp_us) + text.encode("utf-8"))


def tagged_log_message(level: int, tag: int, timestamp_us: int, text: str) -> bytes:
    """'C': a log string with a ``uint16_t`` tag naming its source."""
    return _message(MSG_LOGGING_TAGGED, _LOGGING_TAGGED.pack(level, tag, timestamp_us) + text.encode("utf-8"))


def sync() -> bytes:
    """'S': the sync marker a reader can resynchronise on after a corrupt message."""
    return _message(MSG_SYNC, SYNC_MAGIC)


class DataEncoder:
    """'D' messages of one subscription: ``encode(*values)`` returns the whole message, values in the
    format's field order (arrays flattened, a char array as one bytes value). The header and
    ``msg_id`` are constants, so one ``struct.pack`` builds the message."""

    __slots__ = ("encode", "format", "msg_id", "multi_id")

    def __init__(self, fmt: MessageFormat, msg_id: int, multi_id: int = 0) -> None:
        size = 2 + fmt.payload_size
        if size > MAX_PAYLOAD_BYTES:
            raise ValueError(f"{fmt.name}: a sample of {size} bytes does not fit a ULog message")
        self.format = fmt
        self.msg_id = msg_id
        self.multi_id = multi_id
        packer = struct.Struct("<HBH" + fmt.payload_struct[1:])
        self.encode = functools.partial(packer.pack, size, MSG_DATA, msg_id)

    def add_logged(self) -> bytes:
        """The 'A' message that announces this subscription."""
        return add_logged(self.msg_id, self.format.name, self.multi_id)
