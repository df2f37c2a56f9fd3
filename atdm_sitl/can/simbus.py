"""python-can handles on a simulated CAN 2.0A bus.

The wire is a :class:`.medium.CanMedium`, stepped in simulation time (its docstring has the wire
model and the faults). A node attaches through :class:`SimCanBus`, a :class:`can.BusABC` registered
as the python-can interface ``atdm_sim`` (entry point in pyproject.toml), so a host driver written
for hardware runs on it unchanged::

    medium = CanMedium("can0", rng=np.random.default_rng(1))
    host = can.Bus(interface="atdm_sim", channel="can0", medium=medium)
    drive = can.Bus(interface="atdm_sim", channel="can0", medium=medium, node_name="qdd1")
    drive.set_listener(on_frame)   # a device model answers at the instant a frame completes

Blocking receives: a host driver written for hardware calls ``bus.recv(timeout)``. On this bus the
timeout is simulation time. With ``advance=None`` the medium advances itself (event by event) until a
frame arrives or the deadline passes — for device-protocol tests and benches with no physics. With
``advance=fn`` the medium calls ``fn(deadline_ns)`` instead, so the whole simulation (physics and
devices) steps while the host waits — the lockstep the plant glue uses.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable

import can

from atdm_sitl.can.medium import CanMedium, CanNetwork
from atdm_sitl.can.wire import DEFAULT_TX_QUEUE, ErrorState, WireFrame
from atdm_sitl.errors import DeadlineError, UsageError


class SimCanBus(can.BusABC):
    """python-can handle on a :class:`CanMedium` (``can.Bus(interface="atdm_sim", ...)``).

    Keyword arguments: ``medium`` (a :class:`CanMedium`) or ``network`` (a :class:`CanNetwork`,
    the channel picks the medium); ``node_name`` (default: ``host-<n>``); ``receive_own_messages``
    (default False, like SocketCAN); ``tx_queue_len``; ``auto_recover`` (bus-off recovery, default
    True). Timestamps and timeouts are simulation time.
    """

    _names = itertools.count()

    def __init__(
        self,
        channel: str | None = None,
        can_filters=None,
        *,
        medium: CanMedium | None = None,
        network: CanNetwork | None = None,
        node_name: str | None = None,
        receive_own_messages: bool = False,
        tx_queue_len: int = DEFAULT_TX_QUEUE,
        auto_recover: bool = True,
        **kwargs,
    ) -> None:
        if (medium is None) == (network is None):
            raise UsageError("SimCanBus needs exactly one of medium= (a CanMedium) or network= (a CanNetwork)")
        if network is not None:
            if channel is None:
                raise UsageError("SimCanBus(network=...) needs a channel")
            medium = network[channel]
        assert medium is not None
        if channel is not None and channel != medium.channel:
            raise UsageError(f"channel {channel!r} does not match the medium's channel {medium.channel!r}")
        self.medium = medium
        self.node = medium.attach(
            node_name or f"host-{next(self._names)}",
            tx_queue_len=tx_queue_len,
            auto_recover=auto_recover,
            receive_own=receive_own_messages,
        )
        self.channel_info = f"atdm_sim {medium.channel} node {self.node.name}"
        super().__init__(channel=medium.channel, can_filters=can_filters, **kwargs)
        self._is_shutdown = False

    # Simulation time, for drivers that measure deadlines (see drivers.innfos).
    def sim_clock(self) -> float:
        return self.medium.now_ns / 1e9

    def set_acceptance(self, ids: Iterable[int] | None) -> None:
        """Deliver only frames with these IDs (a controller's acceptance filter; None: all)."""
        self.node.accept_ids = None if ids is None else frozenset(ids)

    def set_listener(self, fn: Callable[[WireFrame], None] | None) -> None:
        """Deliver frames (:class:`WireFrame`) to ``fn`` at their completion instant instead of queueing
        them (device side)."""
        self.node.listener = fn

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("bus is shut down")
        self.medium.submit(self.node, msg)

    def send_at(self, msg: can.Message, at_ns: int) -> None:
        """Queue ``msg`` to become ready at ``at_ns`` (a device's response latency)."""
        self.medium.submit(self.node, msg, at_ns)

    def send_frame_at(self, arbitration_id: int, data: bytes, at_ns: int | None = None) -> None:
        """A simulated device's data frame, without a :class:`can.Message` (see :meth:`CanMedium.submit_frame`)."""
        self.medium.submit_frame(self.node, arbitration_id, data, at_ns)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """Like :meth:`can.BusABC.recv`, but ``timeout`` is simulation seconds (None: wait forever,
        which only a self-advancing medium with traffic pending can satisfy; prefer a timeout)."""
        # A positive timeout waits at least 1 ns, so a caller looping on "time left" always progresses.
        deadline = (
            None if timeout is None else self.medium.now_ns + (max(1, math.ceil(timeout * 1e9)) if timeout > 0 else 0)
        )
        while True:
            while self.node.rx:
                msg = self.node.rx.popleft().to_message()  # python-can at the edge
                if self._matches_filters(msg):
                    return msg
            if deadline is None:
                nxt = self.medium.next_event_ns()
                if nxt is None and self.medium.advance is None:
                    raise DeadlineError(f"{self.medium.channel}: recv(timeout=None) with nothing on the bus")
                self.medium.wait_for(self.node, (nxt or self.medium.now_ns) + 1_000_000)
                continue
            if self.medium.now_ns >= deadline:
                return None
            self.medium.wait_for(self.node, deadline)
            if not self.node.rx and self.medium.now_ns >= deadline:
                return None

    def _recv_internal(self, timeout: float | None):  # pragma: no cover - recv() is overridden
        msg = self.recv(timeout)
        return msg, True

    @property  # type: ignore[misc]  # BusABC.state is settable; here it follows the error counters
    def state(self) -> can.BusState:
        s = self.node.state
        return {ErrorState.ACTIVE: can.BusState.ACTIVE, ErrorState.PASSIVE: can.BusState.PASSIVE}.get(
            s, can.BusState.ERROR
        )

    @property
    def error_state(self) -> str:
        return self.node.state

    @property
    def tec(self) -> int:
        return self.node.tec

    @property
    def rec(self) -> int:
        return self.node.rec

    def restart(self) -> None:
        self.medium.restart(self.node)

    def flush_tx_buffer(self) -> None:
        self.node.tx.clear()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        self._is_shutdown = True
        self.medium.detach(self.node)
        super().shutdown()
