"""Each XM430 TTL bus on a pseudo-terminal, so the unmodified ``dynamixel_sdk`` opens it like a U2D2.

``PtyBus(ttl).path`` is the slave side (``/dev/pts/N``): give it to ``dynamixel_sdk.PortHandler``.
A transport thread moves bytes between the pty master and two queues; the simulation thread calls
:meth:`PtyBus.pump` each step, which writes the host's bytes onto the simulated TTL line at the
current simulation time and queues the servos' status bytes back. The pty has no baud rate: the
wire time is charged by :class:`atdm_sitl.can.ttlbus.TtlBus` at the servo's baud.
"""

from __future__ import annotations

import os
import queue
import select
import threading
import tty

from atdm_sitl.can.ttlbus import TtlBus


class PtyBus:
    def __init__(self, ttl: TtlBus) -> None:
        self.channel = ttl.channel
        self._port = ttl.open_port()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline before the client configures it
        self.path = os.ttyname(self._slave)
        os.set_blocking(self._master, False)
        self._in: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._out: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"pty-{ttl.channel}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        pending = b""
        while not self._stop.is_set():
            try:
                r, w, _ = select.select([self._master], [self._master] if pending else [], [], 0.0005)
            except (OSError, ValueError):
                return
            if r:
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    data = b""
                except OSError:
                    data = b""  # EIO while no client has the slave open
                if data:
                    self._in.put(data)
            while True:
                try:
                    pending += self._out.get_nowait()
                except queue.Empty:
                    break
            if pending and w:
                try:
                    n = os.write(self._master, pending)
                    pending = pending[n:]
                except BlockingIOError:
                    pass

    def pump(self, now_ns: int) -> None:
        """Simulation thread: host bytes onto the line now; status bytes that arrived back to the host."""
        while True:
            try:
                self._port.write(self._in.get_nowait(), now_ns)
            except queue.Empty:
                break
        data = self._port.read()
        if data:
            self._out.put(data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        os.close(self._master)
        os.close(self._slave)
