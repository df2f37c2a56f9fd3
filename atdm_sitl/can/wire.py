"""What a simulated CAN 2.0A bus carries and keeps per controller: frames, nodes, error states,
fault plans, counters — the data model :class:`.medium.CanMedium` steps and :class:`.simbus.SimCanBus`
exposes to python-can.

Error-confinement limits are ISO 11898-1's (TEC/REC thresholds, the 128 x 11 recessive-bit bus-off
recovery).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from atdm_sitl.can.errors import InvalidFrameError

DEFAULT_BITRATE_BIT_S = 1_000_000
ERROR_PASSIVE_LIMIT = 127
BUS_OFF_LIMIT = 255
#: Bus-off recovery: 128 occurrences of 11 consecutive recessive bits.
RECOVERY_SEQUENCES = 128
#: Per-node transmit queue depth (a SocketCAN txqueuelen is 10..1000; a bxCAN has 3 mailboxes plus a
#: driver ring). Our choice: 64 frames; full -> TxBufferFullError, like ENOBUFS.
DEFAULT_TX_QUEUE = 64


class ErrorState:
    ACTIVE = "error_active"
    PASSIVE = "error_passive"
    BUS_OFF = "bus_off"


@dataclass(frozen=True, slots=True)
class FaultPlan:
    """Probabilities per transmission attempt, optionally restricted to some IDs and/or senders."""

    drop_probability: float = 0.0
    corrupt_probability: float = 0.0
    delay_probability: float = 0.0
    delay_ns: int = 0
    ids: frozenset[int] | None = None
    senders: frozenset[str] | None = None

    def applies(self, arbitration_id: int, sender: str) -> bool:
        return (self.ids is None or arbitration_id in self.ids) and (self.senders is None or sender in self.senders)


@dataclass(frozen=True, slots=True)
class BusStats:
    """Cumulative counters of a medium at ``time_ns`` (diff two to get rates over a window)."""

    time_ns: int
    busy_ns: int
    frames: int
    error_frames: int
    dropped: int
    max_queue_latency_ns: int

    def load_since(self, earlier: BusStats) -> float:
        """Fraction of time the wire was busy between ``earlier`` and this snapshot."""
        dt = self.time_ns - earlier.time_ns
        return (self.busy_ns - earlier.busy_ns) / dt if dt > 0 else 0.0


class WireFrame:
    """A data frame as the medium carries it: the simulation core's type, cheaper than a
    :class:`can.Message` (python-can objects are built only at the edges: a host handle's ``recv``,
    the taps that loggers use). Read-only by contract. Its attribute names are
    :class:`can.Message`'s, so a listener (a device node, the socketcand bridge, the ISO-TP gateway)
    reads either alike."""

    __slots__ = ("arbitration_id", "channel", "data", "dlc", "is_remote_frame", "is_rx", "timestamp_ns")
    is_extended_id = False
    is_error_frame = False
    is_fd = False

    def __init__(
        self,
        arbitration_id: int,
        data: bytes,
        dlc: int,
        is_remote_frame: bool,
        timestamp_ns: int,
        channel: str,
        is_rx: bool = True,
    ) -> None:
        self.arbitration_id = arbitration_id
        self.data = data
        self.dlc = dlc
        self.is_remote_frame = is_remote_frame
        self.timestamp_ns = timestamp_ns
        self.channel = channel
        self.is_rx = is_rx

    @property
    def timestamp(self) -> float:
        """Simulation seconds, like :attr:`can.Message.timestamp`."""
        return self.timestamp_ns / 1e9

    def to_message(self) -> can.Message:
        return can.Message(
            timestamp=self.timestamp_ns / 1e9,
            arbitration_id=self.arbitration_id,
            data=self.data,
            dlc=self.dlc,
            is_extended_id=False,
            is_remote_frame=self.is_remote_frame,
            channel=self.channel,
            is_rx=self.is_rx,
            check=False,
        )


@dataclass(slots=True, eq=False)
class PendingTx:
    arbitration_id: int
    data: bytes
    dlc: int
    remote: bool
    bits: int  # on-wire length, stuffing and intermission included (computed once, at submit)
    ready_ns: int
    queued_ns: int
    seq: int


@dataclass(slots=True, eq=False)
class Node:
    """One controller on the medium (a host handle, a device, the socketcand bridge, a babbler)."""

    name: str
    tx_queue_len: int = DEFAULT_TX_QUEUE
    auto_recover: bool = True
    receive_own: bool = False
    listener: Callable[[WireFrame], None] | None = None
    #: Hardware acceptance filter: only these IDs reach ``listener``/``rx`` (None: every frame). The
    #: controller still receives (and counts) every frame; the filter saves the host the interrupt.
    accept_ids: frozenset[int] | None = None
    rx: deque = field(default_factory=deque)
    tx: list = field(default_factory=list)  # heap of (arbitration_id, seq, _Tx) when ready
    delayed: int = 0  # this node's frames still in the medium's not-yet-ready heap
    tec: int = 0
    rec: int = 0
    bus_off_since_ns: int | None = None
    recovery_sequences: int = 0
    suspend_until_ns: int = 0
    attached: bool = True
    tx_ok: int = 0
    tx_errors: int = 0
    rx_ok: int = 0

    @property
    def state(self) -> str:
        if self.bus_off_since_ns is not None:
            return ErrorState.BUS_OFF
        if self.tec > ERROR_PASSIVE_LIMIT or self.rec > ERROR_PASSIVE_LIMIT:
            return ErrorState.PASSIVE
        return ErrorState.ACTIVE


def validate_frame(msg: can.Message) -> None:
    """What a CAN 2.0A controller accepts; raises :class:`InvalidFrameError` otherwise."""
    if msg.is_fd:
        raise InvalidFrameError("CAN FD frame on a classic CAN 2.0A bus")
    if msg.is_error_frame:
        raise InvalidFrameError("error frames are generated by controllers, not sent")
    if msg.is_extended_id:
        raise InvalidFrameError(f"29-bit ID 0x{msg.arbitration_id:08X} on a CAN 2.0A (11-bit) bus")
    if not 0 <= msg.arbitration_id <= 0x7FF:
        raise InvalidFrameError(f"ID 0x{msg.arbitration_id:X} does not fit 11 bits")
    if not 0 <= msg.dlc <= 8:
        raise InvalidFrameError(f"DLC {msg.dlc} > 8 on classic CAN")
    if len(msg.data) > 8:
        raise InvalidFrameError(f"{len(msg.data)} data bytes > 8 on classic CAN")
    if not msg.is_remote_frame and len(msg.data) != msg.dlc:
        raise InvalidFrameError(f"DLC {msg.dlc} does not match {len(msg.data)} data bytes")
