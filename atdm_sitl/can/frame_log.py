"""Every frame on every bus of a rig, kept for a test to read: CAN frames and TTL byte chunks.

CAN: a tap on each medium (:meth:`.medium.CanMedium.add_tap`) keeps each frame and error frame as
the :class:`can.Message` that completed on the wire (timestamp in simulation seconds, ``channel``
set); a frame dropped by a fault never reached the wire and is not here. TTL: a tap on each line
(:meth:`.ttlbus.TtlBus.add_tap`) keeps each chunk of bytes that crossed it, a host's write or a
servo's status packet; :meth:`FrameLog.ttl_packets` parses them into Protocol 2.0 packets.

The taps run in the simulation thread; the readers return copies, safe from the test's thread.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import can

from atdm_sitl.can import dynamixel_codec as dc
from atdm_sitl.can.serve import LOG_SUFFIXES
from atdm_sitl.errors import UsageError


@dataclass(frozen=True, slots=True)
class TtlChunk:
    """Bytes that crossed a TTL line, complete at ``time_ns`` (simulation time)."""

    time_ns: int
    channel: str
    data: bytes
    from_host: bool


class FrameLog:
    def __init__(self, rig) -> None:
        self._lock = threading.Lock()
        self._can: list[can.Message] = []
        self._ttl: list[TtlChunk] = []
        for medium in rig.network.media.values():
            medium.add_tap(self._on_can)
        for ch, ttl in rig.ttl.items():
            ttl.add_tap(lambda t_ns, data, from_host, ch=ch: self._on_ttl(TtlChunk(t_ns, ch, data, from_host)))

    def _on_can(self, msg: can.Message) -> None:
        with self._lock:
            self._can.append(msg)

    def _on_ttl(self, chunk: TtlChunk) -> None:
        with self._lock:
            self._ttl.append(chunk)

    def frames(
        self, channel: str | None = None, arbitration_id: int | None = None, *, errors: bool = True
    ) -> list[can.Message]:
        """CAN frames in wire order, optionally of one channel / one ID; ``errors=False`` leaves the
        error frames out (an ID filter leaves them out too: they carry no frame ID)."""
        with self._lock:
            out = list(self._can)
        if channel is not None:
            out = [m for m in out if m.channel == channel]
        if arbitration_id is not None:
            out = [m for m in out if not m.is_error_frame and m.arbitration_id == arbitration_id]
        elif not errors:
            out = [m for m in out if not m.is_error_frame]
        return out

    def error_frames(self, channel: str | None = None) -> list[can.Message]:
        return [m for m in self.frames(channel) if m.is_error_frame]

    def ttl(self, channel: str | None = None) -> list[TtlChunk]:
        with self._lock:
            out = list(self._ttl)
        return out if channel is None else [c for c in out if c.channel == channel]

    def ttl_packets(self, channel: str = "ttl0", *, from_host: bool = True) -> list[dc.Packet]:
        """The Protocol 2.0 packets the hosts wrote (``from_host``) or the servos answered on
        ``channel``, in order; bytes that do not parse (garbage, a bad CRC) are left out."""
        parser = dc.PacketParser()
        out: list[dc.Packet] = []
        for chunk in self.ttl(channel):
            if chunk.from_host == from_host:
                out += [p for p in parser.feed(chunk.data) if isinstance(p, dc.Packet)]
        return out

    def clear(self) -> None:
        with self._lock:
            self._can.clear()
            self._ttl.clear()

    def save(self, path: Path) -> None:
        """The CAN frames so far to a python-can log (.blf, .asc or .log by suffix)."""
        path = Path(path)
        if path.suffix.lower() not in LOG_SUFFIXES:
            raise UsageError(f"CAN log {path}: use one of {', '.join(LOG_SUFFIXES)}")
        writer = can.Logger(str(path))
        try:
            for msg in self.frames():
                writer.on_message_received(msg)
        finally:
            writer.stop()

    def __len__(self) -> int:
        with self._lock:
            return len(self._can)
