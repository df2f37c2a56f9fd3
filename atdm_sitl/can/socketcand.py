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
frames, it receives every other node's. Threads: one acceptor, and one per client until its raw mode
is negotiated (that may happen before the simulation steps); from then on the client's socket is
served, non-blocking, by :meth:`SocketcandServer.pump` in the simulation thread (see the class).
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

from atdm_sitl.can.medium import CanNetwork
from atdm_sitl.can.simbus import SimCanBus
from atdm_sitl.errors import PortInUseError

DEFAULT_PORT = 29536
RAW_MODE_SETTLE_S = 0.05
SEND_TIMEOUT_S = 2.0


def format_frame(msg) -> str:
    """A :class:`can.Message` or a :class:`atdm_sitl.can.wire.WireFrame` as a socketcand line."""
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


#: Output held for a client that does not read, before it is dropped as a dead link (bytes).
MAX_PENDING_OUTPUT = 1 << 20


@dataclass(eq=False)
class _Client:
    sock: socket.socket
    addr: tuple
    cid: int
    channel: str | None = None
    raw_since: float | None = None
    buf: str = ""  # received text not yet parsed (handed from the negotiating thread to the sim thread)
    out: list = field(default_factory=list)  # frames for the client (simulation thread only)
    pending: bytes = b""  # formatted bytes not yet accepted by the socket
    bus: SimCanBus | None = None  # created and used in the simulation thread only
    closed: bool = False


def _commands(buf: str) -> tuple[list[str], str]:
    """Split complete ``< ... >`` commands off ``buf``; returns (bodies, rest)."""
    bodies = []
    while "<" in buf and ">" in buf[buf.index("<") :]:
        start = buf.index("<")
        end = buf.index(">", start)
        bodies.append(buf[start + 1 : end].strip())
        buf = buf[end + 1 :]
    if len(buf) > 4096:
        buf = ""  # garbage without a closing '>'
    return bodies, buf


class SocketcandServer:
    """Threads only where no simulation step may be running yet: accepting and the ``hi`` /
    ``open`` / ``rawmode`` negotiation. From raw mode on, the client's socket is non-blocking and
    served by :meth:`pump` in the simulation thread (frames both ways, ``echo``).

    Why: the simulation thread is CPU-bound Python that releases the GIL only briefly (around
    ``mj_step``); a transport thread waiting for the GIL then rarely wins it (bpo-7946, the same
    starvation as :class:`atdm_sitl.can.drivers.dynamixel.WaitingPortHandler` works around), so a
    frame crossing a thread could wait hundreds of ms whenever the simulation ran behind real time."""

    def __init__(self, network: CanNetwork, host: str = "127.0.0.1", port: int = DEFAULT_PORT) -> None:
        self.network = network
        try:
            self._sock = socket.create_server((host, port))
        except OSError as exc:
            raise PortInUseError(f"socketcand: cannot listen on {host}:{port}: {exc.strerror or exc}") from exc
        self.host, self.port = self._sock.getsockname()[:2]
        # Set here, not in the acceptor: a server closed before that thread first runs would leave
        # it a closed socket to configure.
        self._sock.settimeout(0.1)
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._clients: list[_Client] = []  # with a bus (simulation thread)
        self._raw: list[_Client] = []  # in raw mode, served by pump (simulation thread)
        # The raw clients' sockets, registered once: each step asks the kernel with one poll(0) of a
        # standing set instead of building select()'s lists anew.
        self._poll = select.poll()
        self._by_fd: dict[int, _Client] = {}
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
        """Negotiation thread: ``< hi >``, then commands until raw mode; then hand over and exit."""
        buf = ""
        try:
            c.sock.sendall(b"< hi >")
            while not self._stop.is_set() and c.raw_since is None:
                r, _, _ = select.select([c.sock], [], [], 0.05)
                if not r:
                    continue
                chunk = c.sock.recv(4096)
                if not chunk:
                    raise ConnectionResetError("client closed during negotiation")
                bodies, buf = _commands(buf + chunk.decode("ascii", "replace"))
                for i, body in enumerate(bodies):
                    self._command(c, body, negotiating=True)
                    if c.raw_since is not None:  # anything after rawmode is the sim thread's
                        buf = "".join(f"< {b} >" for b in bodies[i + 1 :]) + buf
                        break
            if c.raw_since is None:
                raise ConnectionAbortedError("server stopping")
            c.buf = buf
            c.sock.setblocking(False)
            self._events.put(("raw", c, None))
        except OSError:
            c.closed = True
            self._events.put(("close", c, None))
            try:
                c.sock.close()
            except OSError:
                pass

    def _send_text(self, c: _Client, text: bytes, negotiating: bool) -> None:
        if negotiating:
            c.sock.sendall(text)  # blocking socket, SEND_TIMEOUT_S deadline
        else:
            c.pending += text

    def _command(self, c: _Client, body: str, negotiating: bool = False) -> None:
        word = body.split(" ", 1)[0]
        if word == "open":
            ch = body.split()[1] if len(body.split()) > 1 else ""
            if ch not in self.network.media:
                self._send_text(c, b"< error could not open bus >", negotiating)
                return
            c.channel = ch
            self._events.put(("open", c, None))
            self._send_text(c, b"< ok >", negotiating)
        elif word == "rawmode":
            if c.channel is None:
                self._send_text(c, b"< error no bus open >", negotiating)
                return
            self._send_text(c, b"< ok >", negotiating)
            c.raw_since = time.monotonic()
        elif word == "send":
            try:
                msg = parse_send(body)
            except ValueError:
                self.rejected += 1
                return
            if negotiating:
                self._events.put(("frame", c, msg))
            else:
                self._transmit(c, msg)
        elif word == "echo":
            self._send_text(c, b"< echo >", negotiating)
        else:
            self._send_text(c, b"< error unknown command >", negotiating)

    def _transmit(self, c: _Client, msg: can.Message) -> None:
        if c.bus is None:
            return
        try:
            c.bus.send(msg)
        except can.CanError:
            self.rejected += 1  # invalid frame, bus-off, queue full: dropped like a failed write()

    # ------------------------------------------------------------------ simulation thread
    def pump(self, now_ns: int) -> None:
        """Simulation thread: new clients, their commands since the last step, frames out."""
        if not self._events.empty():
            self._take_events()
        if not self._raw:
            return
        try:
            ready = self._poll.poll(0)
        except OSError:
            ready = [(fd, select.POLLIN) for fd in self._by_fd]  # let recv tell which failed
        for fd, _ in ready:
            c = self._by_fd.get(fd)
            if c is None:
                continue
            try:
                chunk = c.sock.recv(65536)
                if not chunk:
                    raise ConnectionResetError("client closed")
                bodies, c.buf = _commands(c.buf + chunk.decode("ascii", "replace"))
                for body in bodies:
                    self._command(c, body)
            except BlockingIOError:
                pass
            except OSError:
                self._drop(c)
        for c in self._raw[:]:  # a copy: a failed send drops the client from _raw
            if c.out or c.pending:
                self._flush(c)

    def _flush(self, c: _Client) -> None:
        """Frames the client's bus node received, out to its socket (after the raw-mode settle)."""
        try:
            if c.out and time.monotonic() - c.raw_since >= RAW_MODE_SETTLE_S:  # type: ignore[operator]  # _raw holds raw-mode clients only
                c.pending += "".join(format_frame(m) for m in c.out).encode("ascii")
                c.out.clear()
            if c.pending:
                n = c.sock.send(c.pending)
                c.pending = c.pending[n:]
                if len(c.pending) > MAX_PENDING_OUTPUT:
                    raise ConnectionAbortedError("client does not read")
        except BlockingIOError:
            pass
        except OSError:
            self._drop(c)

    def _take_events(self) -> None:
        while True:
            try:
                kind, c, msg = self._events.get_nowait()
            except queue.Empty:
                return
            if kind == "open" and c.bus is None:
                c.bus = SimCanBus(medium=self.network[c.channel], node_name=f"socketcand-{c.cid}")
                c.bus.set_listener(c.out.append)
                self._clients.append(c)
            elif kind == "frame":
                self._transmit(c, msg)
            elif kind == "raw" and not c.closed:
                self._raw.append(c)
                self._by_fd[c.sock.fileno()] = c
                self._poll.register(c.sock, select.POLLIN)
                bodies, c.buf = _commands(c.buf)
                for body in bodies:
                    self._command(c, body)
            elif kind == "close":
                self._drop(c)

    def _drop(self, c: _Client) -> None:
        c.closed = True
        if c in self._raw:
            self._raw.remove(c)
            fd = next((fd for fd, other in self._by_fd.items() if other is c), None)
            if fd is not None:
                del self._by_fd[fd]
                self._poll.unregister(fd)
        if c.bus is not None:
            c.bus.shutdown()
            c.bus = None
        if c in self._clients:
            self._clients.remove(c)
        try:
            c.sock.close()
        except OSError:
            pass

    def _on_wire(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            for c in self._clients:
                if c.channel == msg.channel:
                    c.out.append(msg)

    def endpoint(self) -> dict:
        return {"interface": "socketcand", "host": self.host, "port": self.port, "channels": sorted(self.network.media)}

    def close(self) -> None:
        """Stop accepting, join the threads (2 s deadline each), close every client."""
        self._stop.set()
        try:
            self._sock.close()
        except OSError:
            pass
        for t in self._threads:
            t.join(timeout=2.0)
        self._take_events()
        for c in list(self._clients) + list(self._raw):
            self._drop(c)
        self._clients.clear()
