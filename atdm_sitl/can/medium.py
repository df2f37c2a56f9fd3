"""The wire of a simulated CAN 2.0A bus, stepped in simulation time.

:class:`CanMedium` is single-threaded and owned by the simulation: the simulation calls
:meth:`CanMedium.step_to` with the simulation time, and every event up to it — arbitration,
transmission, delivery, error frames, retransmissions, bus-off recovery — happens at its exact
instant in integer nanoseconds. Nothing here reads a wall clock. Nodes attach through
:class:`.simbus.SimCanBus` (hosts) or :meth:`CanMedium.attach` (device models, bridges).

Wire model (ISO 11898-1, see :mod:`.bitstuff`):

- Each frame occupies the bus for its exact stuffed bit count (intermission included) at the
  bitrate (1 Mbit/s: 1 bit = 1000 ns). A frame is delivered at the end of its EOF to every other
  attached node — never to its sender (INNFOS requests and replies share one ID) unless the
  handle asked for ``receive_own_messages``.
- When the bus goes idle every pending frame whose node is ready competes: the lowest ID wins
  (equal IDs: the earlier queued frame; real controllers would collide in the data field).
- Error counters per node: a transmit error adds 8 to TEC, a success subtracts 1; a receive error
  adds 1 to REC, a good reception subtracts 1. TEC or REC > 127: error passive (the node then waits
  8 "suspend transmission" bits after each frame it sent); TEC > 255: bus-off — the node neither
  sends nor receives until it has seen 128 x 11 recessive bits (auto recovery, the default) or is
  restarted with :meth:`.simbus.SimCanBus.restart`.
- A corrupted frame is never delivered: receivers flag a CRC error after the ACK delimiter, an
  error frame follows, and the transmitter retries automatically (unless it went bus-off).

Faults (:class:`.wire.FaultPlan`, drawn from the seeded ``rng`` in event order, so a run is reproducible):
``drop`` (lost in the sender's driver, never on the wire), ``corrupt`` (error frame +
retransmission), ``delay`` (held back in the sender before arbitration) and a babbling node
(:meth:`CanMedium.add_babbler`) that floods the bus with a high-priority ID.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable, Iterable

import can
import numpy as np

from atdm_sitl.can.bitstuff import (
    ERROR_FRAME_BITS,
    SUSPEND_TRANSMISSION_BITS,
    bits_before_ack_delimiter,
    frame_bit_count,
)
from atdm_sitl.can.errors import BusOffError, InvalidFrameError, TxBufferFullError
from atdm_sitl.can.wire import (
    BUS_OFF_LIMIT,
    DEFAULT_BITRATE_BIT_S,
    ERROR_PASSIVE_LIMIT,
    RECOVERY_SEQUENCES,
    BusStats,
    FaultPlan,
    Node,
    PendingTx,
    WireFrame,
    validate_frame,
)
from atdm_sitl.errors import DeadlineError, UsageError


class CanMedium:
    """The wire of one CAN bus, in simulation time (integer ns). See the module docstring."""

    def __init__(
        self,
        channel: str,
        *,
        rng: np.random.Generator | None = None,
        bitrate_bit_s: int = DEFAULT_BITRATE_BIT_S,
        faults: FaultPlan | None = None,
        advance: Callable[[int], None] | None = None,
        start_ns: int = 0,
    ) -> None:
        if faults is not None and rng is None:
            raise UsageError("a FaultPlan needs a seeded rng (numpy Generator)")
        self.channel = channel
        self.bitrate_bit_s = bitrate_bit_s
        self.bit_ns = 1e9 / bitrate_bit_s
        self.rng = rng
        self.faults = faults
        self.advance = advance
        self.now_ns = start_ns
        self.nodes: list[Node] = []
        self._seq = itertools.count()
        self._pending_delayed: list[tuple[int, int, Node, PendingTx]] = []  # (ready_ns, seq, node, tx)
        self._idle_since_ns = start_ns  # bus free from this instant
        self._busy_ns = 0
        self._frames = 0
        self._error_frames = 0
        self._dropped = 0
        self._max_latency_ns = 0
        self._babblers: list[tuple[Node, int, int, int]] = []  # (node, id, start, stop)
        self._taps: list[Callable[[can.Message], None]] = []
        self._error_taps: list[Callable[[can.Message], None]] = []
        self._n_bus_off = 0  # nodes in bus-off (idle-gap accounting and recovery only matter then)
        self._inflight: tuple[Node, PendingTx, int, int, bool] | None = None
        self._gap_bits = 0  # idle bits counted in the current gap (bus-off recovery)
        self._gap_accounted_ns = start_ns

    # ------------------------------------------------------------------ nodes
    def attach(self, name: str, **kwargs) -> Node:
        if any(n.name == name and n.attached for n in self.nodes):
            raise UsageError(f"{self.channel}: a node named {name!r} is already attached")
        node = Node(name, **kwargs)
        self.nodes.append(node)
        return node

    def detach(self, node: Node) -> None:
        node.attached = False
        node.tx.clear()
        if node in self.nodes:
            if node.bus_off_since_ns is not None:
                self._n_bus_off -= 1
            self.nodes.remove(node)

    def reattach(self, node: Node) -> None:
        """Put a detached node back on the wire (a cable plugged in again), its counters reset."""
        if node.attached:
            return
        if any(n.name == node.name for n in self.nodes):
            raise UsageError(f"{self.channel}: a node named {node.name!r} is already attached")
        node.attached = True
        node.tec = node.rec = 0
        node.bus_off_since_ns = None
        node.recovery_sequences = 0
        self.nodes.append(node)

    def add_tap(self, fn: Callable[[can.Message], None], *, errors_only: bool = False) -> None:
        """Called with every frame and error frame on the wire as a :class:`can.Message` (loggers, the
        monitor), or with error frames only (``errors_only``: no Message is built for ordinary frames)."""
        (self._error_taps if errors_only else self._taps).append(fn)

    def add_babbler(self, arbitration_id: int, start_ns: int, stop_ns: int, name: str = "babbler") -> Node:
        """A node that transmits ``arbitration_id`` back-to-back from ``start_ns`` to ``stop_ns``."""
        node = self.attach(name, tx_queue_len=1)
        self._babblers.append((node, arbitration_id, start_ns, stop_ns))
        return node

    # ------------------------------------------------------------------ transmit
    def bits_to_ns(self, bits: int) -> int:
        return round(bits * self.bit_ns)

    def frame_time_ns(self, msg: can.Message) -> int:
        return self.bits_to_ns(
            frame_bit_count(
                msg.arbitration_id, bytes(msg.data), msg.is_remote_frame, msg.dlc if msg.is_remote_frame else None
            )
        )

    def submit(self, node: Node, msg: can.Message, at_ns: int | None = None) -> None:
        """Queue ``msg`` for transmission by ``node`` at ``at_ns`` (default: now). The host edge:
        the frame is validated like a CAN 2.0A controller would."""
        validate_frame(msg)
        self._enqueue(node, msg.arbitration_id, bytes(msg.data), msg.dlc, msg.is_remote_frame, at_ns)

    def submit_frame(self, node: Node, arbitration_id: int, data: bytes, at_ns: int | None = None) -> None:
        """Queue a data frame from a simulated device (no :class:`can.Message`; same checks)."""
        if not 0 <= arbitration_id <= 0x7FF:
            raise InvalidFrameError(f"ID 0x{arbitration_id:X} does not fit 11 bits")
        if len(data) > 8:
            raise InvalidFrameError(f"{len(data)} data bytes > 8 on classic CAN")
        self._enqueue(node, arbitration_id, data, len(data), False, at_ns)

    def _enqueue(self, node: Node, arb: int, data: bytes, dlc: int, remote: bool, at_ns: int | None) -> None:
        if node.bus_off_since_ns is not None:
            raise BusOffError(f"{self.channel}/{node.name}: bus-off (TEC {node.tec}); no transmission until recovery")
        if len(node.tx) + node.delayed >= node.tx_queue_len:
            raise TxBufferFullError(f"{self.channel}/{node.name}: transmit queue full ({node.tx_queue_len} frames)")
        now = self.now_ns
        t = now if at_ns is None or at_ns < now else at_ns
        bits = frame_bit_count(arb, data, remote, dlc if remote else None)
        seq = next(self._seq)
        tx = PendingTx(arb, data, dlc, remote, bits, t, t, seq)
        f = self.faults
        if f is not None and f.applies(arb, node.name):
            assert self.rng is not None
            if f.drop_probability and self.rng.random() < f.drop_probability:
                self._dropped += 1
                return
            if f.delay_probability and self.rng.random() < f.delay_probability:
                tx.ready_ns += f.delay_ns
        if tx.ready_ns <= now and node.attached:
            heapq.heappush(node.tx, (arb, seq, tx))  # ready now: straight to arbitration
        else:
            node.delayed += 1
            heapq.heappush(self._pending_delayed, (tx.ready_ns, seq, node, tx))

    # ------------------------------------------------------------------ time
    def stats(self) -> BusStats:
        return BusStats(
            self.now_ns, self._busy_ns, self._frames, self._error_frames, self._dropped, self._max_latency_ns
        )

    def _release_until(self, t_ns: int) -> None:
        """Move frames whose ready time has come into their node's arbitration heap."""
        while self._pending_delayed and self._pending_delayed[0][0] <= t_ns:
            _, seq, node, tx = heapq.heappop(self._pending_delayed)
            node.delayed -= 1
            if node.attached:
                heapq.heappush(node.tx, (tx.arbitration_id, seq, tx))

    def _babble(self, t_ns: int) -> None:
        for node, arb_id, start, stop in self._babblers:
            if start <= t_ns < stop and not node.tx and node.bus_off_since_ns is None:
                data = bytes(8)
                tx = PendingTx(arb_id, data, 8, False, frame_bit_count(arb_id, data), t_ns, t_ns, next(self._seq))
                heapq.heappush(node.tx, (arb_id, tx.seq, tx))

    def _next_start_ns(self) -> int | None:
        """Earliest instant a transmission could start, or None."""
        floor = self.now_ns if self.now_ns > self._idle_since_ns else self._idle_since_ns
        best = None
        for n in self.nodes:  # one pass, no temporaries: this runs at every wire event
            if n.tx and n.bus_off_since_ns is None:
                t = n.suspend_until_ns if n.suspend_until_ns > floor else floor
                if best is None or t < best:
                    best = t
        if self._pending_delayed:
            t = max(floor, self._pending_delayed[0][0])
            if best is None or t < best:
                best = t
        for node, _, start, stop in self._babblers:
            if max(start, floor) < stop and node.bus_off_since_ns is None:
                t = max(start, floor)
                if best is None or t < best:
                    best = t
        return best

    def next_event_ns(self) -> int | None:
        """When something next happens on the wire (frame end, frame start, bus-off recovery)."""
        if self._inflight is not None:
            return self._inflight[3]
        s = self._next_start_ns()
        if not self._n_bus_off:
            return s
        cands = [] if s is None else [s]
        for n in self.nodes:
            if n.bus_off_since_ns is not None and n.auto_recover:
                cands.append(self._recovery_due_ns(n))
        return min(cands) if cands else None

    def _recovery_due_ns(self, n: Node) -> int:
        missing = max(RECOVERY_SEQUENCES - n.recovery_sequences, 0)
        # Full sequences of the current idle gap are already in recovery_sequences; its partial
        # sequence (gap_bits % 11) counts toward the next one.
        return self._gap_accounted_ns + self.bits_to_ns(max(11 * missing - self._gap_bits % 11, 0))

    def step_to(self, t_ns: int) -> None:
        """Simulate the wire up to ``t_ns``; events completing exactly at ``t_ns`` happen now."""
        if t_ns < self.now_ns:
            raise ValueError(f"{self.channel}: time runs forward (now {self.now_ns} ns, asked {t_ns} ns)")
        if self._idle():
            # Nothing queued, in flight or recovering: time just passes. (The idle-gap accounting only
            # matters to bus-off nodes, and a node goes bus-off only at a frame's end, which restarts it.)
            self.now_ns = t_ns
            return
        stalled_at = None
        while True:
            if self._inflight is not None:
                if self._inflight[3] > t_ns:
                    break
                self._complete()
                continue
            nxt = self.next_event_ns()
            if nxt is None or nxt > t_ns or nxt == stalled_at:
                break
            if self._n_bus_off:
                self._account_idle(nxt)
            self.now_ns = nxt
            if self._n_bus_off:
                self._recover_due()
            if self._pending_delayed:
                self._release_until(nxt)
            if self._babblers:
                self._babble(nxt)
            if not self._start_transmission():
                stalled_at = nxt  # only a recovery or a release happened: look again, once
        if self._inflight is None and self._n_bus_off:
            self._account_idle(t_ns)
        self.now_ns = t_ns
        if self._n_bus_off:
            self._recover_due()
        self._release_until(t_ns)

    def _idle(self) -> bool:
        if self._inflight is not None or self._pending_delayed or self._babblers:
            return False
        for n in self.nodes:
            if n.tx or n.bus_off_since_ns is not None:
                return False
        return True

    def _account_idle(self, until_ns: int) -> None:
        """Bus-off nodes count 11-bit recessive sequences while the bus is idle."""
        start = max(self._idle_since_ns, self._gap_accounted_ns)
        if until_ns <= start:
            return
        bits = int((until_ns - start) / self.bit_ns + 1e-9)
        before = self._gap_bits // 11
        self._gap_bits += bits
        self._gap_accounted_ns = start + self.bits_to_ns(bits)
        seqs = self._gap_bits // 11 - before
        if seqs:
            for n in self.nodes:
                if n.bus_off_since_ns is not None:
                    n.recovery_sequences += seqs

    def _recover_due(self) -> None:
        for n in self.nodes:
            if n.bus_off_since_ns is not None and n.auto_recover and n.recovery_sequences >= RECOVERY_SEQUENCES:
                self._restart(n)

    def _restart(self, n: Node) -> None:
        if n.bus_off_since_ns is not None:
            self._n_bus_off -= 1
        n.bus_off_since_ns = None
        n.tec = n.rec = 0
        n.recovery_sequences = 0

    def restart(self, node: Node) -> None:
        """Manual restart of a bus-off controller (like ``ip link set can0 type can restart``)."""
        if node.bus_off_since_ns is not None:
            self._restart(node)

    def force_bus_off(self, node: Node) -> None:
        """Fault injection: ``node`` goes bus-off now, as after its 32nd failed transmission (TEC 256).

        It then recovers like any bus-off node: after 128 x 11 recessive bits when it auto-recovers,
        else on :meth:`restart`. Its recovery counts idle bits from now, not from the last frame."""
        if node.bus_off_since_ns is not None or not node.attached:
            return
        if self._n_bus_off and self._inflight is None:
            self._account_idle(self.now_ns)  # the other bus-off nodes keep the idle bits seen so far
        self._gap_accounted_ns = max(self._gap_accounted_ns, self.now_ns)
        node.tec = BUS_OFF_LIMIT + 1
        node.bus_off_since_ns = self.now_ns
        node.recovery_sequences = 0
        self._n_bus_off += 1

    def node(self, name: str) -> Node:
        """The attached node called ``name`` (a device node is ``innfos-<id>``, a socketcand client
        ``socketcand-<n>``, the Dynamixel gateway ``dxl-gateway-<ttl channel>``)."""
        for n in self.nodes:
            if n.name == name:
                return n
        names = ", ".join(n.name for n in self.nodes)
        raise UsageError(f"{self.channel}: no node named {name!r} (nodes: {names})")

    def _start_transmission(self) -> bool:
        start = self.now_ns
        # Arbitration: lowest ID wins; equal IDs -> the earlier queued frame (each node offers its
        # heap's head, i.e. its own (ID, seq) minimum).
        winner = None
        for n in self.nodes:
            if n.tx and n.bus_off_since_ns is None and n.suspend_until_ns <= start:
                if winner is None or n.tx[0] < winner.tx[0]:
                    winner = n
        if winner is None:
            return False
        tx = winner.tx[0][2]
        self._max_latency_ns = max(self._max_latency_ns, start - tx.queued_ns)
        f = self.faults
        corrupt = False
        if f is not None and f.corrupt_probability and f.applies(tx.arbitration_id, winner.name):
            assert self.rng is not None
            corrupt = bool(self.rng.random() < f.corrupt_probability)
        if corrupt:
            bits = bits_before_ack_delimiter(tx.arbitration_id, tx.data, tx.remote) + ERROR_FRAME_BITS
            end = start + self.bits_to_ns(bits)
        else:
            end = start + self.bits_to_ns(tx.bits)
        self._gap_bits = 0
        self._inflight = (winner, tx, start, end, corrupt)
        return True

    def _complete(self) -> None:
        assert self._inflight is not None
        winner, tx, start, end, corrupt = self._inflight
        self._inflight = None
        self.now_ns = end
        self._busy_ns += end - start
        if self._n_bus_off:
            receivers = [n for n in self.nodes if n is not winner and n.bus_off_since_ns is None]
        else:
            receivers = [n for n in self.nodes if n is not winner]
        if corrupt:
            # The frame stays queued: automatic retransmission (unless the sender is now bus-off).
            self._error_frames += 1
            winner.tec += 8
            winner.tx_errors += 1
            for r in receivers:
                r.rec = min(r.rec + 1, 255)
            if winner.tec > BUS_OFF_LIMIT:
                winner.bus_off_since_ns = end
                self._n_bus_off += 1
                winner.recovery_sequences = 0
            self._finish_frame(winner, end)
            if self._taps or self._error_taps:
                err = can.Message(
                    timestamp=end / 1e9,
                    arbitration_id=0x20000004,
                    is_error_frame=True,
                    is_extended_id=True,
                    data=bytes(8),
                    channel=self.channel,
                )
                for fn in self._taps:
                    fn(err)
                for fn in self._error_taps:
                    fn(err)
            return
        if winner.tx and winner.tx[0][2] is tx:
            heapq.heappop(winner.tx)
        self._frames += 1
        if winner.tec:
            winner.tec -= 1
        winner.tx_ok += 1
        self._finish_frame(winner, end)
        frame = WireFrame(tx.arbitration_id, tx.data, tx.dlc, tx.remote, end, self.channel)
        if self._taps:
            msg = frame.to_message()
            for fn in self._taps:
                fn(msg)
        arb = tx.arbitration_id
        for r in receivers:
            if r.rec:
                r.rec -= 1
            r.rx_ok += 1
            if r.accept_ids is not None and arb not in r.accept_ids:
                continue
            if r.listener is not None:
                r.listener(frame)
            else:
                r.rx.append(frame)
        if winner.receive_own:
            own = WireFrame(tx.arbitration_id, tx.data, tx.dlc, tx.remote, end, self.channel, is_rx=False)
            if winner.listener is not None:
                winner.listener(own)
            else:
                winner.rx.append(own)

    def _finish_frame(self, sender: Node, end_ns: int) -> None:
        self._idle_since_ns = end_ns
        self._gap_accounted_ns = end_ns
        self._gap_bits = 0
        # Every bus-off node sees the frame's 11 trailing recessive bits (ACK delim + EOF + IFS).
        if self._n_bus_off:
            for n in self.nodes:
                if n.bus_off_since_ns is not None and n is not sender:
                    n.recovery_sequences += 1
        if sender.tec > ERROR_PASSIVE_LIMIT or sender.rec > ERROR_PASSIVE_LIMIT:
            sender.suspend_until_ns = end_ns + self.bits_to_ns(SUSPEND_TRANSMISSION_BITS)

    # ------------------------------------------------------------------ waiting
    def wait_for(self, node: Node, deadline_ns: int) -> None:
        """Advance time until ``node`` has a frame to read or ``deadline_ns`` (see "Blocking receives" in :mod:`.simbus`)."""
        guard = 0
        while not node.rx and self.now_ns < deadline_ns:
            before = self.now_ns
            if self.advance is not None:
                self.advance(deadline_ns)
            else:
                nxt = self.next_event_ns()
                self.step_to(deadline_ns if nxt is None or nxt > deadline_ns else max(nxt, self.now_ns))
            if self.now_ns == before:
                guard += 1
                if guard > 1000:
                    raise DeadlineError(f"{self.channel}: the simulation does not advance (stuck at {before} ns)")


class CanNetwork:
    """The media of one vehicle by channel name (``can0``, ``can1``), so a handle can name its bus."""

    def __init__(self, media: Iterable[CanMedium]) -> None:
        self.media = {m.channel: m for m in media}

    def __getitem__(self, channel: str) -> CanMedium:
        try:
            return self.media[channel]
        except KeyError:
            raise UsageError(f"no CAN channel {channel!r} (channels: {', '.join(sorted(self.media))})") from None

    def step_to(self, t_ns: int) -> None:
        for m in self.media.values():
            m.step_to(t_ns)
