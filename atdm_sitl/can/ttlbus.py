"""A half-duplex Dynamixel TTL bus in simulation time: bytes at the baud rate, servos answering in turn.

A host attaches with :meth:`TtlBus.open_port` (the pty, the CAN gateway); status packets go back to
the port whose instruction they answer (a gateway forwards only its own replies). ``port.write(data)`` puts host bytes on the line at the bus's time; each byte takes 10 bit times (8N1).
A packet is parsed when its last byte has arrived (with resynchronisation on garbage: a CRC-bad
packet is dropped, as the servo's receiver drops it), handed to every servo, and each status packet
is sent after the servo's Return Delay Time, when the line is free — so a broadcast PING or a
SYNC_READ comes back in order, one status after the other. ``port.read()`` returns the bytes that have
completely arrived at the host by now. Single-threaded, stepped like :class:`.medium.CanMedium`.
"""

from __future__ import annotations

import heapq
import itertools

from atdm_sitl.can import dynamixel_codec as dc
from atdm_sitl.can.devices.xm430 import Xm430


class TtlBus:
    def __init__(self, channel: str, servos: list[Xm430], *, baud_bit_s: int = 1_000_000, start_ns: int = 0) -> None:
        self.channel = channel
        self.servos = list(servos)
        self.baud_bit_s = baud_bit_s
        self.now_ns = start_ns
        self._line_free_ns = start_ns
        # (complete_ns, seq, bytes, port): host -> servos, and servos -> the port that asked.
        self._incoming: list[tuple[int, int, bytes, TtlPort | None]] = []
        self._outgoing: list[tuple[int, int, bytes, TtlPort | None]] = []
        self._parsers: dict[int, dc.PacketParser] = {}
        self._seq = itertools.count()
        self._ports: list[TtlPort] = []
        self._taps: list = []
        self.crc_errors = 0
        self.packets = 0
        self.bytes_on_wire = 0

    def byte_ns(self, n: int = 1) -> int:
        return round(n * 10 * 1e9 / self.baud_bit_s)

    def write(self, data: bytes, at_ns: int | None = None, source: TtlPort | None = None) -> None:
        t = max(self.now_ns if at_ns is None else at_ns, self._line_free_ns)
        done = t + self.byte_ns(len(data))
        self._line_free_ns = done
        self.bytes_on_wire += len(data)
        heapq.heappush(self._incoming, (done, next(self._seq), bytes(data), source))

    def open_port(self) -> TtlPort:
        """A host-side attachment (the pty, the CAN gateway, a test): it hears every status byte."""
        port = TtlPort(self)
        self._ports.append(port)
        return port

    def add_tap(self, fn) -> None:
        """``fn(time_ns, data, from_host)`` for every chunk of bytes when it has crossed the line: a
        host's write (``from_host``) or a servo's status packet (loggers, the test harness)."""
        self._taps.append(fn)

    def next_event_ns(self) -> int | None:
        c = [q[0][0] for q in (self._incoming, self._outgoing) if q]
        return min(c) if c else None

    def step_to(self, t_ns: int) -> None:
        if not self._incoming and not self._outgoing:  # idle line: time just passes
            if t_ns > self.now_ns:
                self.now_ns = t_ns
            return
        while True:
            nxt = self.next_event_ns()
            if nxt is None or nxt > t_ns:
                break
            self.now_ns = max(self.now_ns, nxt)
            if self._incoming and self._incoming[0][0] == nxt:
                _, _, data, source = heapq.heappop(self._incoming)
                for fn in self._taps:
                    fn(nxt, data, True)
                self._receive(data, nxt, source)
            else:
                _, _, data, source = heapq.heappop(self._outgoing)
                for fn in self._taps:
                    fn(nxt, data, False)
                for port in self._ports if source is None else [source]:
                    port.buffer += data
        self.now_ns = max(self.now_ns, t_ns)

    def _receive(self, data: bytes, end_ns: int, source: TtlPort | None) -> None:
        parser = self._parsers.setdefault(id(source), dc.PacketParser())  # one UART state per host
        for item in parser.feed(data):
            if isinstance(item, dc.DynamixelDecodeError):
                self.crc_errors += isinstance(item, dc.CrcError)
                continue
            if item.is_status:
                continue  # another servo's status (not modelled as an input)
            self.packets += 1
            self._dispatch(item, end_ns, source)

    def _order(self, pkt: dc.Packet) -> list[Xm430]:
        """Servos in the order their statuses go out: the list order of SYNC/BULK_READ, ID order for PING."""
        if pkt.instruction == dc.Instruction.SYNC_READ:
            ids = list(pkt.params[4:])
        elif pkt.instruction == dc.Instruction.BULK_READ:
            ids = [pkt.params[i] for i in range(0, len(pkt.params) - 4, 5)]
        else:
            return sorted(self.servos, key=lambda s: s.device_id)
        by_id = {s.device_id: s for s in self.servos}
        return [by_id[i] for i in ids if i in by_id] + [s for s in self.servos if s.device_id not in ids]

    def _dispatch(self, pkt: dc.Packet, end_ns: int, source: TtlPort | None = None) -> None:
        t = end_ns
        for servo in self._order(pkt):
            reply = servo.handle_packet(pkt)
            if reply is None:
                continue
            start = max(t + servo.return_delay_ns, self._line_free_ns)
            done = start + self.byte_ns(len(reply))
            self._line_free_ns = done
            self.bytes_on_wire += len(reply)
            heapq.heappush(self._outgoing, (done, next(self._seq), reply, source))
            t = done

    def step_servos(self, dt_s: float, shaft: dict[int, tuple[float, float]]) -> dict[int, float]:
        """Step every servo; ``shaft`` maps ID -> (angle, rate) at the output. Returns ID -> torque."""
        return {s.device_id: s.step(dt_s, *shaft.get(s.device_id, (0.0, 0.0))) for s in self.servos}


class TtlPort:
    def __init__(self, bus: TtlBus) -> None:
        self.bus = bus
        self.buffer = bytearray()

    def write(self, data: bytes, at_ns: int | None = None) -> None:
        self.bus.write(data, at_ns, source=self)

    def read(self) -> bytes:
        out = bytes(self.buffer)
        self.buffer.clear()
        return out
