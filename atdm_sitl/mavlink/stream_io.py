"""Moving bytes on one non-blocking TCP stream of the HIL link: writing all of a burst, and waiting
for the other end's next burst, optionally by polling before sleeping.

Both lockstep ends use this (the simulator's :class:`~atdm_sitl.mavlink.hil_server.HilServer` and the
embedded autopilot's :class:`~atdm_sitl.autopilot.hil_client.HilClient`). Nothing here parses MAVLink.

Why poll at all: lockstep is a strict ping-pong, and the hand-off is where the time goes when the two
ends are on different cores. A core that went idle while its end slept must be woken by the other
core (an inter-processor interrupt, which on a virtual machine costs about as much as a whole tick's
work); an end that polls never lets its core go idle. Polling on separate cores also keeps each end's
code and data in its own core's caches instead of the two evicting each other from one.

Polling costs a core while it lasts, so :class:`BusyWait` polls only for ``budget_s`` and only while
the other end keeps answering within that budget: two waits in a row that outlast it (a paced run,
where the simulator sleeps most of each tick; a stalled peer) make the next wait sleep at once, and
a wait that ends within the budget turns polling back on. One long wait alone is a hiccup (a GPS
fix, a log flush, the host taking the core away): the wait after it still polls, since sleeping
there costs a wake-up for nothing.
"""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Callable

#: Bytes taken from the socket per read: several ticks' worth of HIL frames (~100-300 bytes each).
READ_SIZE = 65536
#: Consecutive waits longer than the poll budget after which BusyWait stops polling.
LONG_WAITS_BEFORE_SLEEPING = 2


def send_all(sock: socket.socket, data: bytes, timeout_s: float) -> int | None:
    """Write all of ``data`` to non-blocking ``sock``, waiting at most ``timeout_s`` for room each time
    the socket is full. The number of bytes written (``len(data)``), or None if the socket failed or
    stayed full: the caller must then drop the connection, since a partly written frame would
    corrupt the stream for the peer's parser."""
    try:
        written = sock.send(data)  # the usual case: a few hundred bytes into an empty socket buffer
    except BlockingIOError:
        written = 0
    except OSError:
        return None
    if written == len(data):
        return written
    view = memoryview(data)
    while written < len(data):
        try:
            written += sock.send(view[written:])
        except BlockingIOError:
            pass
        except OSError:
            return None
        if written < len(data):
            try:
                _, writable, _ = select.select([], [sock], [], max(0.0, timeout_s))
            except (OSError, ValueError):  # closed under us
                return None
            if not writable:
                return None
    return written


class BusyWait:
    """Waits for readable bytes on a non-blocking stream socket: polls for up to ``budget_s`` (while
    the peer keeps answering within it, see the module docstring), then sleeps in ``select``.
    ``budget_s = 0`` never polls. One per socket user; not thread-safe."""

    __slots__ = ("_clock", "_long_waits", "_poll_next", "budget_s")

    def __init__(self, budget_s: float = 0.0, clock: Callable[[], float] = time.perf_counter) -> None:
        if not budget_s >= 0.0:
            raise ValueError(f"busy-wait budget must be >= 0 s, got {budget_s!r}")
        self.budget_s = float(budget_s)
        self._clock = clock
        self._poll_next = self.budget_s > 0.0
        self._long_waits = 0

    @property
    def polling(self) -> bool:
        """Whether the next wait starts by polling."""
        return self._poll_next

    def receive(self, sock: socket.socket, timeout_s: float) -> bytes | None:
        """Bytes that arrived within ``timeout_s`` (b"" if none); None if the peer closed the stream
        or the socket failed. Reads first: in lockstep the bytes are often there already."""
        try:
            return _eof_is_none(sock.recv(READ_SIZE))
        except BlockingIOError:
            return self._wait(sock, max(0.0, timeout_s))
        except OSError:
            return None

    def _wait(self, sock: socket.socket, timeout_s: float) -> bytes | None:
        clock, budget = self._clock, self.budget_s
        start = clock()
        if self._poll_next:
            stop = start + min(budget, timeout_s)
            while True:
                try:
                    data = sock.recv(READ_SIZE)
                    self._long_waits = 0  # within the budget: poll next time too
                    return _eof_is_none(data)
                except BlockingIOError:
                    if clock() >= stop:
                        break
                except OSError:
                    return None
        try:
            ready, _, _ = select.select([sock], [], [], max(0.0, timeout_s - (clock() - start)))
        except (OSError, ValueError):  # closed under us
            return None
        self._long_waits = 0 if clock() - start < budget else self._long_waits + 1
        self._poll_next = budget > 0.0 and self._long_waits < LONG_WAITS_BEFORE_SLEEPING
        if not ready:
            return b""
        try:
            return _eof_is_none(sock.recv(READ_SIZE))
        except BlockingIOError:  # a spurious wake-up
            return b""
        except OSError:
            return None


def _eof_is_none(data: bytes) -> bytes | None:
    """``recv``'s empty read is the peer's end of stream."""
    return data if data else None
