"""Device models on the simulated CAN bus: the glue between a drive's ``handle_request`` and a medium.

A node answers at the instant a frame addressed to it completes on the wire, after the drive's
processing latency; the reply then arbitrates like any other frame. No polling, so a 1 kHz
request/reply cycle keeps its real timing whatever the physics step.
"""

from __future__ import annotations

import can

from atdm_sitl.can.devices.qdd_ne30 import QddNe30
from atdm_sitl.can.medium import CanMedium
from atdm_sitl.can.simbus import SimCanBus
from atdm_sitl.can.wire import WireFrame

#: INNFOS broadcast address (wiki: "0x00 is the broadcast address"): obeyed, never answered.
INNFOS_BROADCAST_ID = 0x00
#: Our choice: 50 us from the end of a request to the reply being ready to arbitrate (an STM32 drive
#: answering from its CAN interrupt; not published).
DEFAULT_RESPONSE_LATENCY_NS = 50_000


class InnfosNode:
    """Puts one :class:`QddNe30` on a medium under its device ID."""

    def __init__(
        self, drive: QddNe30, medium: CanMedium, *, response_latency_ns: int = DEFAULT_RESPONSE_LATENCY_NS
    ) -> None:
        self.drive = drive
        self.response_latency_ns = response_latency_ns
        self.bus = SimCanBus(medium=medium, node_name=f"innfos-{drive.device_id}")
        self.bus.set_listener(self._on_frame)
        self.bus.set_acceptance({drive.device_id, INNFOS_BROADCAST_ID})
        self.replies_lost = 0

    def _on_frame(self, frame: WireFrame) -> None:
        arb = frame.arbitration_id
        if (arb != self.drive.device_id and arb != INNFOS_BROADCAST_ID) or frame.is_remote_frame:
            return
        reply = self.drive.handle_request(frame.data, broadcast=arb == INNFOS_BROADCAST_ID)
        if reply is None:
            return
        try:
            self.bus.send_frame_at(self.drive.device_id, reply, frame.timestamp_ns + self.response_latency_ns)
        except can.CanError:
            self.replies_lost += 1  # bus-off or queue full: the drive's reply is lost, like on hardware

    def close(self) -> None:
        self.bus.shutdown()
