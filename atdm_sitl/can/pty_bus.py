"""Each XM430 TTL bus on a pseudo-terminal, so the unmodified ``dynamixel_sdk`` opens it like a U2D2.

``PtyBus(ttl).path`` is the slave side (``/dev/pts/N``): give it to ``dynamixel_sdk.PortHandler``.
The simulation thread calls :meth:`PtyBus.pump` each step: it reads what the host wrote to the
slave (non-blocking, on the master side), puts it on the simulated TTL line at the current
simulation time, and writes the servos' status bytes that have arrived back to the master. The pty
has no baud rate: the wire time is charged by :class:`atdm_sitl.can.ttlbus.TtlBus` at the servo's baud.

Why no transport thread: the pty's I/O is a few non-blocking syscalls on one descriptor (one
``poll(0)`` when idle), while a thread adds two GIL hand-offs to every request/status round
trip (client -> pty thread -> simulation -> pty thread -> client) and woke every 0.5 ms to poll. Each
hand-off is where a client in the same process that polls its port in a loop (the stock
``dynamixel_sdk``, see :class:`atdm_sitl.can.drivers.dynamixel.WaitingPortHandler`) could starve the
waiting thread of the GIL for tens of ms. Now the simulation thread is the only other party.
"""

from __future__ import annotations

import os
import select
import tty

from atdm_sitl.can.ttlbus import TtlBus

#: Status bytes held for a host that does not read (a real USB-serial adapter's buffer is a few KB;
#: beyond this the oldest bytes are dropped and counted, like a UART overrun).
MAX_PENDING_BYTES = 1 << 16
_READ_CHUNK = 4096


class PtyBus:
    def __init__(self, ttl: TtlBus) -> None:
        self.channel = ttl.channel
        self._port = ttl.open_port()
        self._master, self._slave = os.openpty()
        # We keep the slave open ourselves, so reading the master never fails with EIO while no
        # client has it open; raw mode: no echo, no line discipline before the client configures it.
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        os.set_blocking(self._master, False)
        self._poll = select.poll()
        self._poll.register(self._master, select.POLLIN)
        self._pending = bytearray()
        self.overrun_bytes = 0
        self._closed = False

    def pump(self, now_ns: int) -> None:
        """Simulation thread: host bytes onto the line now; status bytes that arrived back to the host."""
        if self._closed:
            return
        if self._poll.poll(0):
            while True:
                try:
                    data = os.read(self._master, _READ_CHUNK)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break  # EIO/EBADF while the terminal is being torn down: nothing to read
                if not data:
                    break
                self._port.write(data, now_ns)
                if len(data) < _READ_CHUNK:
                    break
        if self._port.buffer:
            self._pending += self._port.read()
        if self._pending:
            try:
                n = os.write(self._master, self._pending)
                del self._pending[:n]
            except (BlockingIOError, InterruptedError):
                pass  # the host is not reading: keep the bytes for the next step
            if len(self._pending) > MAX_PENDING_BYTES:
                drop = len(self._pending) - MAX_PENDING_BYTES
                del self._pending[:drop]
                self.overrun_bytes += drop

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._poll.unregister(self._master)
        os.close(self._master)
        os.close(self._slave)
