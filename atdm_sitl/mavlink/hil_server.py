"""The simulator end of PX4's HIL link: a thin TCP listener for one flight stack at a time.

PX4 (``simulator_mavlink``) is the TCP client and retries ``connect()`` to 127.0.0.1:4560+instance
(:func:`atdm_sitl.mavlink.hil_protocol.port_for_instance`) until accepted, so the simulator listens.
This class only moves bytes: it never parses MAVLink (:class:`atdm_sitl.mavlink.codec.MavCodec`
does) and never decides when to wait (the lockstep loop does). Every call that can block takes a
timeout.

A frame is never half-written and then abandoned while the link stays up: :meth:`send` writes all
bytes or, if the socket cannot take them within the timeout, drops the *connection* (a partially
written frame would corrupt the stream for the peer's parser). The listening socket survives peer
disconnects, so a restarted flight stack can connect again.
"""

from __future__ import annotations

import errno
import select
import socket
from dataclasses import dataclass

from atdm_sitl.errors import LinkError, PortInUseError
from atdm_sitl.mavlink.stream_io import BusyWait, send_all


@dataclass(slots=True)
class TransportStats:
    accepts: int = 0
    disconnects: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    send_failures: int = 0


class HilServer:
    """Listens on ``host:port`` (loopback by default); ``port=0`` picks a free port (tests).
    ``busy_wait_s``: how long :meth:`receive` polls before it sleeps (:mod:`.stream_io`)."""

    def __init__(self, port: int, host: str = "127.0.0.1", *, busy_wait_s: float = 0.0) -> None:
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        # SO_REUSEADDR only lets us rebind over TIME_WAIT after a restart; an active listener on the
        # port still makes bind() fail with EADDRINUSE, which is what we want to report.
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind((host, port))
        except OSError as exc:
            self._listener.close()
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                raise PortInUseError(
                    f"TCP port {port} on {host} is already in use (another simulator or PX4 link?); "
                    f"stop it or choose another --instance"
                ) from exc
            raise LinkError(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from exc
        self._listener.listen(1)
        self.host = host
        self.port = self._listener.getsockname()[1]
        self._conn: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        self.stats = TransportStats()
        self._wait = BusyWait(busy_wait_s)

    # -- connection -------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._conn is not None

    def accept(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a flight stack to connect. True if one is connected now."""
        if self._conn is not None:
            return True
        ready, _, _ = select.select([self._listener], [], [], max(0.0, timeout_s))
        if not ready:
            return False
        conn, addr = self._listener.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        self._conn, self.peer = conn, addr
        self.stats.accepts += 1
        return True

    def disconnect(self) -> None:
        """Drop the current peer (if any) and go back to listening."""
        if self._conn is not None:
            try:
                self._conn.close()
            finally:
                self._conn, self.peer = None, None
                self.stats.disconnects += 1

    def close(self) -> None:
        self.disconnect()
        self._listener.close()

    def __enter__(self) -> HilServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- bytes ------------------------------------------------------------------------------------

    def send(self, data: bytes, timeout_s: float) -> bool:
        """Write all of ``data`` within ``timeout_s``, or drop the connection. True if written."""
        conn = self._conn
        if conn is None:
            return False
        written = send_all(conn, data, timeout_s)
        if written is None:
            # The peer stopped reading or the socket failed. Abandoning the rest of a frame would
            # corrupt the stream, so the connection goes instead.
            self.stats.send_failures += 1
            self.disconnect()
            return False
        self.stats.bytes_out += written
        return True

    def receive(self, timeout_s: float) -> bytes:
        """Bytes that arrived within ``timeout_s`` (b"" if none). A closed peer disconnects."""
        conn = self._conn
        if conn is None:
            return b""
        data = self._wait.receive(conn, timeout_s)
        if data is None:
            self.disconnect()
            return b""
        self.stats.bytes_in += len(data)
        return data
