"""A pure MAVLink 2 codec: bytes in, typed pymavlink messages out. No sockets, clocks or threads.

PX4 SITL is built with the ``development`` dialect (a superset of ``common``), so that is what we
speak. ``pymavlink.mavutil`` is deliberately not used: it mutates process-global state
(``os.environ['MAVLINK20']`` and its dialect binding), which library code must not do.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import development as mavlink

try:
    from fastcrc.crc16 import mcrf4xx  # compiled (the [fast] extra)
except ImportError:
    from atdm_sitl.mavlink.crc import mcrf4xx

__all__ = [
    "CodecStats",
    "FastDecoder",
    "FrameSpec",
    "MavCodec",
    "frame_of_payload",
    "frame_spec",
    "mavlink",
    "pack_frame",
]

#: MAVLink 2 framing (mavlink.io/en/guide/serialization.html): magic 0xFD, payload length,
#: incompat flags, compat flags, seq, sysid, compid, 24-bit message id, payload, CRC-16/MCRF4XX
#: over everything after the magic plus the message's CRC_EXTRA byte.
MAGIC_V2 = 0xFD
HEADER_LEN_V2 = 10
_HEADER_V2 = struct.Struct("<BBBBBBBHB")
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
    #: ``crc_extra`` as the one byte the CRC runs over last (built once, not per frame).
    crc_extra_byte: bytes = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "crc_extra_byte", self.crc_extra.to_bytes(1, "little"))


def frame_spec(cls: type) -> FrameSpec:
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
        _HEADER_V2.pack(
            MAGIC_V2, len(payload), 0, 0, seq, system_id, component_id, spec.msg_id & 0xFFFF, spec.msg_id >> 16
        )
        + payload
    )
    crc = mcrf4xx(spec.crc_extra_byte, mcrf4xx(memoryview(body)[1:]))
    return body + _CRC.pack(crc)


@dataclass(frozen=True, slots=True)
class FastDecoder:
    """Decode one message id without pymavlink: ``build`` turns the unpacked payload tuple (wire
    order) into the caller's typed value; ``build`` None drops the frames (``MavCodec``'s ``skip``).
    Frames it cannot take (signed, longer than the payload struct, i.e. with extensions it does not
    know) go to pymavlink."""

    spec: FrameSpec
    build: Callable[[tuple], object] | None


@dataclass(slots=True)
class CodecStats:
    """Counters a link reports (summary.json, Rerun): what came in and what was thrown away."""

    messages_in: int = 0
    messages_out: int = 0
    bad_crc: int = 0
    bad_bytes: int = 0
    by_type_in: dict[str, int] = field(default_factory=dict)
    by_type_out: dict[str, int] = field(default_factory=dict)


class MavCodec:
    """Encoder/decoder for one MAVLink identity (sysid/compid).

    ``encode(msg)`` returns the wire bytes; ``decode(data)`` feeds any number of bytes (partial
    frames are kept for the next call) and returns the complete, CRC-valid messages. Garbage and
    CRC failures are counted in :attr:`stats`, never raised: a byte stream from a peer is untrusted.
    """

    def __init__(
        self, system_id: int, component_id: int, *, fast: tuple[FastDecoder, ...] = (), skip: tuple[FrameSpec, ...] = ()
    ) -> None:
        """``fast``: ids decoded by hand (see :class:`FastDecoder`). ``skip``: ids whose frames are
        CRC-checked, counted and dropped without decoding (on the fast path, i.e. whole unsigned
        MAVLink 2 frames while no partial frame is pending; otherwise pymavlink returns them)."""
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self.stats = CodecStats()
        self._fast = {d.spec.msg_id: d for d in fast}
        self._fast.update({spec.msg_id: FastDecoder(spec, None) for spec in skip})

    @property
    def system_id(self) -> int:
        return self._mav.srcSystem

    @property
    def component_id(self) -> int:
        return self._mav.srcComponent

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        data = bytes(msg.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        self.stats.messages_out += 1
        name = msg.get_type()
        self.stats.by_type_out[name] = self.stats.by_type_out.get(name, 0) + 1
        return data

    def encode_values(self, spec: FrameSpec, values: tuple) -> bytes:
        """Like :meth:`encode` for a message given as its payload tuple in wire order (no pymavlink
        object: ~3 us instead of ~12 us for HIL_SENSOR). Same bytes, same sequence numbers and counts."""
        mav = self._mav
        data = pack_frame(spec, mav.seq, mav.srcSystem, mav.srcComponent, values)
        mav.seq = (mav.seq + 1) % 256
        stats = self.stats
        stats.messages_out += 1
        stats.by_type_out[spec.name] = stats.by_type_out.get(spec.name, 0) + 1
        return data

    def _decode_fast(self, data: bytes) -> tuple[list, int]:
        """Frames at the front of ``data`` that a :class:`FastDecoder` takes: (values, bytes used).

        Only while pymavlink holds no partial frame (else byte order would break), only whole,
        unsigned MAVLink 2 frames with a valid CRC; the first frame that is anything else, and all
        after it, go to pymavlink, which keeps its robust handling (and counting) of garbage.
        """
        out: list = []
        if self._mav.buf_len():
            return out, 0
        i, end, fast, view = 0, len(data), self._fast, memoryview(data)
        # Incompat flags must be 0: signed frames (and flags we do not know) are pymavlink's.
        while end - i >= HEADER_LEN_V2 + 2 and data[i] == MAGIC_V2 and data[i + 2] == 0:
            decoder = fast.get(data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
            n = data[i + 1]
            stop = i + HEADER_LEN_V2 + n
            if decoder is None or stop + 2 > end or n > decoder.spec.payload.size:
                break
            spec = decoder.spec
            crc = mcrf4xx(spec.crc_extra_byte, mcrf4xx(view[i + 1 : stop]))
            if crc != data[stop] | data[stop + 1] << 8:
                break
            if decoder.build is not None:  # None: a skipped id
                layout = spec.payload
                if n == layout.size:
                    values = layout.unpack_from(data, i + HEADER_LEN_V2)
                else:  # MAVLink 2 cut trailing zeros: put them back
                    values = layout.unpack(bytes(view[i + HEADER_LEN_V2 : stop]) + bytes(layout.size - n))
                out.append(decoder.build(values))
            self.stats.messages_in += 1
            self.stats.by_type_in[spec.name] = self.stats.by_type_in.get(spec.name, 0) + 1
            i = stop + 2
        return out, i

    def decode(self, data: bytes) -> list:
        """Complete, CRC-valid messages in ``data``: pymavlink messages, or for the ids given as
        ``fast`` decoders their typed values, in stream order."""
        out: list = []
        if self._fast and data:
            out, used = self._decode_fast(data)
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
            out.append(m)
        return out
