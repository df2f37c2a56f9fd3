"""A socketcand-protocol server on 127.0.0.1 in front of the simulated CAN buses.

An unmodified ``can.Bus(interface="socketcand", host="127.0.0.1", port=P, channel="can0")`` in
another process then drives the simulated devices. The protocol, as python-can's client
(``can/interfaces/socketcand/socketcand.py``) speaks it:

- server ``< hi >``; client ``< open can0 >`` -> ``< ok >``; client ``< rawmode >`` -> ``< ok >``. The
  client reads each reply with ONE ``recv`` and compares it exactly, so nothing may follow a reply
  in the same segment: we send frames only after :data:`RAW_MODE_SETTLE_S` (TCP_NODELAY on).
- client ``< send 001 5 a 3c 0 0 0 >`` (hex ID: 3 digits standard, 8 extended; hex DLC; bytes in hex);
- server ``< frame 001 12.000345 0A3C000000 >`` (timestamp = SIMULATION seconds) and
  ``< error 20000004 12.000345 >`` for error frames; ``< echo >`` is answered ``< echo >``.

Each client is its own node on the medium (like a socketcand raw socket): it never receives its own
frames, it receives every other node's. Threads: one acceptor, one per client; frames cross to the
single-threaded simulation through queues, drained by :meth:`SocketcandServer.pump` in the sim thread.
"""

from __future__ import annotations

import itertools
import queue
import select
import socket
import threading
import time
from dataclasses import dataclass, field

import can

from atdm_sitl.can.simbus import CanNetwork, SimCanBus
from atdm_sitl.errors import PortInUseError

DEFAULT_PORT = 29536
RAW_MODE_SETTLE_S = 0.05
SEND_TIMEOUT_S = 2.0


def format_frame(msg) -> str:
    """A :class:`can.Message` or a :class:`atdm_sitl.can.simbus.WireFrame` as a socketcand line."""
    ts = f"{msg.timestamp:.6f}"
    if msg.is_error_frame:
        return f"< error {msg.arbitration_id & 0x1FFFFFFF:08X} {ts} >"
    arb = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"< frame {arb} {ts} {bytes(msg.data).hex().upper()} >"


def parse_send(body: str) -> can.Message:
    """``send ID DLC b0 b1 ...`` (the text between ``<`` and ``>``) -> message; raises ValueError."""
    parts = body.split()
    if len(parts) < 3 or parts[0] != "send":
        raise ValueError(f"not a send command: {body!r}")
    arb = int(parts[1], 16)
    dlc = int(parts[2], 16)
    data = bytes(int(b, 16) for b in parts[3:])
    if len(data) != dlc:
        raise ValueError(f"DLC {dlc} but {len(data)} bytes")
    return can.Message(arbitration_id=arb, data=data, dlc=dlc, is_extended_id=len(parts[1]) > 3, check=False)


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    addr: tuple
    cid: int
    channel: str | None = None
    raw_since: float | None = None
    out: queue.SimpleQueue = field(default_factory=queue.SimpleQueue)
    bus: SimCanBus | None = None  # created and used in the simulation thread only
    closed: bool = False


class SocketcandServer:
    def __init__(self, network: CanNetwork, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> None:
        self.network = network
        try:
            self._sock = socket.create_server((host, port))
        except OSError as exc:
            raise PortInUseError(f"socketcand: cannot listen on {host}:{port}: {exc.strerror or exc}") from exc
        self.host, self.port = self._sock.getsockname()[:2]
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._clients: list[_Client] = []
        self._ids = itertools.count(1)
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.rejected = 0
        for medium in network.media.values():
            medium.add_tap(self._on_wire, errors_only=True)
        t = threading.Thread(target=self._accept, name="socketcand-accept", daemon=True)
        t.start()
        self._threads.append(t)

    # ------------------------------------------------------------------ transport threads
    def _accept(self) -> None:
        self._sock.settimeout(0.1)
        while not self._stop.is_set():
            try:
                s, addr = self._sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            s.settimeout(SEND_TIMEOUT_S)
            c = _Client(s, addr, next(self._ids))
            t = threading.Thread(target=self._serve, args=(c,), name=f"socketcand-{c.cid}", daemon=True)
            t.start()
            self._threads.append(t)

    def _serve(self, c: _Client) -> None:
        buf = ""
        try:
            c.sock.sendall(b"< hi >")
            while not self._stop.is_set():
                r, _, _ = select.select([c.sock], [], [], 0.002)
                if r:
                    chunk = c.sock.recv(4096)
                    if not chunk:
                        break
                    buf += chunk.decode("ascii", "replace")
                    while "<" in buf and ">" in buf[buf.index("<"):]:
                        start = buf.index("<")
                        end = buf.index(">", start)
                        self._command(c, buf[start + 1:end].strip())
                        buf = buf[end + 1:]
                    if len(buf) > 4096:
                        buf = ""  # garbage without a closing '>'
                if c.raw_since is not None and time.monotonic() - c.raw_since >= RAW_MODE_SETTLE_S:
                    lines = []
                    while True:
                        try:
                            lines.append(format_frame(c.out.get_nowait()))
                        except queue.Empty:
                            break
                    if lines:
                        c.sock.sendall("".join(lines).encode("ascii"))  # whole frames, or the link is dead
        except OSError:
            pass
        finally:
            c.closed = True
            self._events.put(("close", c, None))
            try:
                c.sock.close()
            except OSError:
                pass

    def _command(self, c: _Client, body: str) -> None:
        word = body.split(" ", 1)[0]
        if word == "open":
            ch = body.split()[1] if len(body.split()) > 1 else ""
            if ch not in self.network.media:
                c.sock.sendall(b"< error could not open bus >")
                return
            c.channel = ch
            self._events.put(("open", c, None))
            c.sock.sendall(b"< ok >")
        elif word == "rawmode":
            if c.channel is None:
                c.sock.sendall(b"< error no bus open >")
                return
            c.sock.sendall(b"< ok >")
            c.raw_since = time.monotonic()
        elif word == "send":
            try:
                self._events.put(("frame", c, parse_send(body)))
            except ValueError:
                self.rejected += 1
        elif word == "echo":
            c.sock.sendall(b"< echo >")
        else:
            c.sock.sendall(b"< error unknown command >")

    # ------------------------------------------------------------------ simulation thread
    def pump(self, now_ns: int) -> None:
        """Apply what the clients sent since the last step (call from the simulation thread)."""
        while True:
            try:
                kind, c, msg = self._events.get_nowait()
            except queue.Empty:
                return
            if kind == "open" and c.bus is None:
                c.bus = SimCanBus(medium=self.network[c.channel], node_name=f"socketcand-{c.cid}")
                c.bus.set_listener(c.out.put)
                self._clients.append(c)
            elif kind == "frame" and c.bus is not None:
                try:
                    c.bus.send(msg)
                except can.CanError:
                    self.rejected += 1  # invalid frame, bus-off, queue full: dropped like a failed write()
            elif kind == "close" and c.bus is not None:
                c.bus.shutdown()
                c.bus = None
                self._clients.remove(c)

    def _on_wire(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            for c in self._clients:
                if c.channel == msg.channel:
                    c.out.put(msg)

    def endpoint(self) -> dict:
        return {"interface": "socketcand", "host": self.host, "port": self.port,
                "channels": sorted(self.network.media)}

    def close(self) -> None:
        self._stop.set()
        try:
            self._sock.close()
        except OSError:
            pass
        for t in self._threads:
            t.join(timeout=2.0)
        for c in list(self._clients):
            if c.bus is not None:
                c.bus.shutdown()
        self._clients.clear()
