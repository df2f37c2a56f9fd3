"""A pure MAVLink 2 codec: bytes in, typed pymavlink messages out. No sockets, clocks or threads.

PX4 SITL is built with the ``development`` dialect (a superset of ``common``), so that is what we
speak. ``pymavlink.mavutil`` is deliberately not used: it mutates process-global state
(``os.environ['MAVLINK20']`` and its dialect binding), which library code must not do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import development as mavlink

__all__ = ["mavlink", "MavCodec", "CodecStats"]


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

    def __init__(self, system_id: int, component_id: int) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._mav.robust_parsing = True
        self.stats = CodecStats()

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

    def decode(self, data: bytes) -> list[mavlink.MAVLink_message]:
        out: list[mavlink.MAVLink_message] = []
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
