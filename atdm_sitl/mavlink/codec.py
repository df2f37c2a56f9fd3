"""A pure MAVLink 2 codec: bytes in, typed messages out. No sockets, clocks or threads.

PX4 SITL is built with the ``development`` dialect (a superset of ``common``), so that is what we
speak. ``pymavlink.mavutil`` is deliberately not used: it mutates process-global state
(``os.environ['MAVLINK20']`` and its dialect binding), which library code must not do.

Two kinds of message go through a :class:`MavCodec`: *value classes* (a vocabulary such as
:mod:`atdm_sitl.mavlink.hil_messages`), each packed and unpacked by hand with one struct, and
pymavlink's generated message classes for everything else.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import ClassVar, Protocol

from pymavlink.dialects.v20 import development as mavlink

try:
    from fastcrc.crc16 import mcrf4xx  # compiled (the [fast] extra)
except ImportError:
    from atdm_sitl.mavlink.crc import mcrf4xx  # type: ignore[assignment]  # fastcrc types initial as optional

__all__ = [
    "CodecStats",
    "FrameSpec",
    "MavCodec",
    "MessageValue",
    "OtherMessage",
    "frame_of_payload",
    "frame_spec",
    "mavlink",
    "pack_frame",
]

#: MAVLink 2 framing (mavlink.io/en/guide/serialization.html): magic 0xFD, payload length,
#: incompat flags, compat flags, seq, sysid, compid, 24-bit message id, payload, CRC-16/MCRF4XX
#: over everything after the magic plus the message's CRC_EXTRA byte. MAVLink 1 (magic 0xFE) has a
#: 6-byte header (no flags, 8-bit id).
MAGIC_V2 = 0xFD
HEADER_LEN_V2 = 10
HEADER_LEN_V1 = 6
_MAGIC_V2_BYTE = bytes((MAGIC_V2,))
#: The MAVLink 2 header after the magic (what the CRC covers): len, incompat, compat, seq, sysid,
#: compid, message id as its low 16 and high 8 bits.
_HEADER_V2_AFTER_MAGIC = struct.Struct("<BBBBBBHB")
_CRC = struct.Struct("<H")


@dataclass(frozen=True, slots=True)
class FrameSpec:
    """One message's wire layout: id, CRC_EXTRA and the payload struct in wire (sorted) field order.

    Built from pymavlink's own message class by :func:`frame_spec`, so the layout has one source.
    """

    msg_id: int
    name: str
    crc_extra: int
    payload: struct.Struct
    #: ``crc_extra`` as the one byte the CRC runs over last, and the id's low 16 / high 8 bits as the
    #: header has them (built once, not per frame).
    crc_extra_byte: bytes = field(init=False)
    msg_id_low: int = field(init=False)
    msg_id_high: int = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "crc_extra_byte", self.crc_extra.to_bytes(1, "little"))
        object.__setattr__(self, "msg_id_low", self.msg_id & 0xFFFF)
        object.__setattr__(self, "msg_id_high", self.msg_id >> 16)


def frame_spec(cls: type[mavlink.MAVLink_message]) -> FrameSpec:
    """The :class:`FrameSpec` of a pymavlink message class (e.g. ``mavlink.MAVLink_hil_sensor_message``)."""
    return FrameSpec(cls.id, cls.msgname, cls.crc_extra, struct.Struct(cls.unpacker.format))


def pack_frame(spec: FrameSpec, seq: int, system_id: int, component_id: int, values: tuple) -> bytes:
    """A complete MAVLink 2 frame of ``values`` (wire order), byte for byte what pymavlink packs."""
    return frame_of_payload(spec, seq, system_id, component_id, spec.payload.pack(*values))


def frame_of_payload(spec: FrameSpec, seq: int, system_id: int, component_id: int, payload: bytes) -> bytes:
    """A complete MAVLink 2 frame of an already packed, full-length payload (``spec.payload``'s layout).

    Like pymavlink (and the C library) the payload's trailing zero bytes are cut, keeping at least one.
    """
    payload = payload.rstrip(b"\0") or b"\0"
    body = (
        _HEADER_V2_AFTER_MAGIC.pack(len(payload), 0, 0, seq, system_id, component_id, spec.msg_id_low, spec.msg_id_high)
        + payload
    )
    return _MAGIC_V2_BYTE + body + _CRC.pack(mcrf4xx(spec.crc_extra_byte, mcrf4xx(body)))


class MessageValue(Protocol):
    """A value class of a vocabulary: its message's layout, its one encoder and its one decoder.

    ``pack_payload()`` gives the full-length payload, packed with ``SPEC.payload`` in wire order
    (units converted, values clipped as the message defines them); ``from_payload(values, system_id,
    component_id)`` builds the value from the unpacked payload and the sender's ids from the frame
    header.
    """

    SPEC: ClassVar[FrameSpec]

    def pack_payload(self) -> bytes: ...

    @staticmethod
    def from_payload(values: tuple, system_id: int, component_id: int) -> MessageValue: ...


@dataclass(frozen=True, slots=True)
class OtherMessage:
    """A message outside the codec's vocabulary, as pymavlink decoded it (a codec built with a
    vocabulary yields only values: its classes and this one)."""

    msg_id: int
    name: str
    system_id: int
    component_id: int
    message: mavlink.MAVLink_message


@dataclass(slots=True)
class CodecStats:
    """Counters a link reports (summary.json, Rerun): what came in and what was thrown away."""

    messages_in: int = 0
    messages_out: int = 0
    bad_crc: int = 0
    bad_bytes: int = 0
    by_type_in: dict[str, int] = field(default_factory=dict)
    by_type_out: dict[str, int] = field(default_factory=dict)


_Decoder = tuple[FrameSpec, Callable[[tuple, int, int], object] | None]


class MavCodec:
    """Encoder/decoder for one MAVLink identity (sysid/compid).

    ``encode_value(value)`` / ``encode(msg)`` return the wire bytes of a value class / a pymavlink
    message; ``decode(data)`` feeds any number of bytes (partial frames are kept for the next call)
    and returns the complete, CRC-valid messages. Garbage and CRC failures are counted in
    :attr:`stats`, never raised: a byte stream from a peer is untrusted.
    """

    def __init__(
        self,
        system_id: int,
        component_id: int,
        *,
        vocabulary: Iterable[type[MessageValue]] = (),
        skip: Iterable[type[MessageValue]] = (),
    ) -> None:
        """``vocabulary``: the value classes :meth:`decode` yields; with one, every other message
        comes as an :class:`OtherMessage` (without, as pymavlink's message). ``skip``: classes whose
        frames are CRC-checked, counted and dropped without decoding."""
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self.stats = CodecStats()
        self._decoders: dict[int, _Decoder] = {cls.SPEC.msg_id: (cls.SPEC, cls.from_payload) for cls in vocabulary}
        self._decoders.update({cls.SPEC.msg_id: (cls.SPEC, None) for cls in skip})
        self._wrap_others = bool(self._decoders)

    @property
    def system_id(self) -> int:
        return self._mav.srcSystem

    @property
    def component_id(self) -> int:
        return self._mav.srcComponent

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        """A pymavlink message's frame (the messages no vocabulary has a value class for)."""
        data = bytes(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        self.stats.messages_out += 1
        name = msg.get_type()
        self.stats.by_type_out[name] = self.stats.by_type_out.get(name, 0) + 1
        return data

    def encode_value(self, value: MessageValue) -> bytes:
        """A value class's frame: its payload packed by hand, the same bytes pymavlink would send,
        with this codec's sequence numbers and counts."""
        mav = self._mav
        spec = value.SPEC
        data = frame_of_payload(spec, mav.seq, mav.srcSystem, mav.srcComponent, value.pack_payload())
        mav.seq = (mav.seq + 1) % 256
        stats = self.stats
        stats.messages_out += 1
        stats.by_type_out[spec.name] = stats.by_type_out.get(spec.name, 0) + 1
        return data

    def _decode_direct(self, data: bytes) -> tuple[list, int]:
        """Frames of the vocabulary at the front of ``data``, unpacked here: (values, bytes used).

        Only while pymavlink holds no partial frame (else byte order would break), only whole,
        unsigned MAVLink 2 frames with a valid CRC and no extensions beyond the known layout; the
        first frame that is anything else, and all after it, go to pymavlink, which keeps its robust
        handling (and counting) of garbage.
        """
        out: list = []
        if self._mav.buf_len():
            return out, 0
        i, end, decoders, view = 0, len(data), self._decoders, memoryview(data)
        # Incompat flags must be 0: signed frames (and flags we do not know) are pymavlink's.
        while end - i >= HEADER_LEN_V2 + 2 and data[i] == MAGIC_V2 and data[i + 2] == 0:
            decoder = decoders.get(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
            n = data[i + 1]
            stop = i + HEADER_LEN_V2 + n
            if decoder is None or stop + 2 > end:
                break
            spec, build = decoder
            layout = spec.payload
            if n > layout.size:
                break
            crc = mcrf4xx(spec.crc_extra_byte, mcrf4xx(view[i + 1 : stop]))
            if crc != data[stop] | data[stop + 1] << 8:
                break
            if build is not None:  # None: a skipped id
                if n == layout.size:
                    values = layout.unpack_from(data, i + HEADER_LEN_V2)
                else:  # MAVLink 2 cut trailing zeros: put them back
                    values = layout.unpack(bytes(view[i + HEADER_LEN_V2 : stop]) + bytes(layout.size - n))
                out.append(build(values, data[i + 5], data[i + 6]))
            self.stats.messages_in += 1
            self.stats.by_type_in[spec.name] = self.stats.by_type_in.get(spec.name, 0) + 1
            i = stop + 2
        return out, i

    def decode(self, data: bytes) -> list:
        """Complete, CRC-valid messages in ``data``, in stream order: the vocabulary's values (also
        for frames pymavlink had to parse: split across reads, signed, MAVLink 1), and the rest as
        :class:`OtherMessage` (a codec without a vocabulary: pymavlink's messages)."""
        out: list = []
        if self._decoders and data:
            out, used = self._decode_direct(data)
            if used == len(data):
                return out
            data = data[used:]
        try:
            msgs = self._mav.parse_buffer(data) or []
        except mavlink.MAVError:
            # robust_parsing turns most problems into BAD_DATA messages; anything left is counted too.
            self.stats.bad_bytes += len(data)
            return out
        for m in msgs:
            name = m.get_type()
            if name == "BAD_DATA":
                reason = getattr(m, "reason", "")
                if "crc" in str(reason).lower():
                    self.stats.bad_crc += 1
                else:
                    self.stats.bad_bytes += len(m.get_msgbuf() or b"")
                continue
            self.stats.messages_in += 1
            self.stats.by_type_in[name] = self.stats.by_type_in.get(name, 0) + 1
            if not self._wrap_others:
                out.append(m)
                continue
            decoder = self._decoders.get(m.get_msgId())
            if decoder is None:
                out.append(OtherMessage(m.get_msgId(), name, m.get_srcSystem(), m.get_srcComponent(), m))
            elif decoder[1] is not None:
                out.append(_decode_parsed(m, decoder[0], decoder[1]))
        return out


def _decode_parsed(m: mavlink.MAVLink_message, spec: FrameSpec, build: Callable[[tuple, int, int], object]) -> object:
    """A vocabulary value of a frame pymavlink parsed (and CRC-checked): its raw payload through the
    same decoder as the direct path, zero-padded to the known layout (MAVLink 2 cut trailing zeros,
    MAVLink 1 has no extensions) or cut to it (extensions newer than our dialect)."""
    buf = m.get_msgbuf()
    start = HEADER_LEN_V2 if buf[0] == MAGIC_V2 else HEADER_LEN_V1
    size = spec.payload.size
    payload = bytes(buf[start : start + min(buf[1], size)])
    values = spec.payload.unpack(payload + bytes(size - len(payload)))
    return build(values, m.get_srcSystem(), m.get_srcComponent())
