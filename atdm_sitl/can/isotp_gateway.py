"""The base board's Dynamixel gateway: Protocol 2.0 packets tunnelled over CAN in ISO-TP (ISO 15765-2).

This is a GATEWAY, not a CAN-native servo: the XM430s stay on their TTL bus; a node on the CAN
bus (:class:`DynamixelGateway`, IDs :data:`~atdm_sitl.can.bus_layout.GATEWAY_RX_ID` host->gateway and
:data:`~atdm_sitl.can.bus_layout.GATEWAY_TX_ID` gateway->host) writes every ISO-TP message it
receives onto the TTL line unchanged, and sends every complete status packet that comes back as one
ISO-TP message. So the whole arm can be driven from one CAN connection.

ISO-TP is the ``can-isotp`` package's :class:`isotp.TransportLayerLogic` (no thread: the gateway
calls ``process()`` from the simulation thread whenever a frame arrives), block size 0, STmin 0.

:class:`IsotpPortHandler` is the host side: a drop-in for ``dynamixel_sdk.PortHandler`` over any
python-can bus, so the official ``PacketHandler`` (and :class:`.drivers.dynamixel.DynamixelDriver`)
talks to the servos through the gateway unchanged.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

import can
import isotp

from atdm_sitl.can import dynamixel_codec as dc
from atdm_sitl.can.bus_layout import GATEWAY_RX_ID, GATEWAY_TX_ID
from atdm_sitl.can.medium import CanMedium
from atdm_sitl.can.simbus import SimCanBus
from atdm_sitl.can.ttlbus import TtlBus

ISOTP_PARAMS = {"blocksize": 0, "stmin": 0, "tx_data_length": 8, "max_frame_size": 4095}


def _to_isotp(msg: can.Message) -> isotp.CanMessage:
    return isotp.CanMessage(arbitration_id=msg.arbitration_id, dlc=msg.dlc, data=bytes(msg.data), extended_id=False)


def _to_can(msg: isotp.CanMessage) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=False)


class DynamixelGateway:
    def __init__(
        self, medium: CanMedium, ttl: TtlBus, *, rx_id: int = GATEWAY_RX_ID, tx_id: int = GATEWAY_TX_ID
    ) -> None:
        self.medium = medium
        self.ttl = ttl.open_port()
        self.rx_id = rx_id
        self.bus = SimCanBus(medium=medium, node_name=f"dxl-gateway-{ttl.channel}")
        self.channel = ttl.channel
        self.bus.set_listener(self._on_frame)
        self.bus.set_acceptance({rx_id})
        self._frames: deque[isotp.CanMessage] = deque()
        addr = isotp.Address(isotp.AddressingMode.Normal_11bits, rxid=rx_id, txid=tx_id)
        self.tp = isotp.TransportLayerLogic(
            rxfn=self._rxfn,  # type: ignore[arg-type]  # a no-argument rxfn is non-blocking (isotp inspects it)
            txfn=self._txfn,
            address=addr,
            params=ISOTP_PARAMS,
        )
        self._parser = dc.PacketParser()
        self.tunnelled_in = 0
        self.tunnelled_out = 0
        self._active = False

    def _rxfn(self) -> isotp.CanMessage | None:
        return self._frames.popleft() if self._frames else None

    def _txfn(self, msg: isotp.CanMessage) -> None:
        self.bus.send_frame_at(msg.arbitration_id, bytes(msg.data))

    def _on_frame(self, msg) -> None:
        """A frame on the wire (:class:`atdm_sitl.can.wire.WireFrame`)."""
        if msg.arbitration_id != self.rx_id or msg.is_remote_frame:
            return
        self._frames.append(_to_isotp(msg))
        self._active = True
        self._process()

    def _process(self) -> None:
        self.tp.process()
        while (payload := self.tp.recv()) is not None:
            self.tunnelled_in += 1
            self.ttl.write(bytes(payload), self.medium.now_ns)
        self.tp.process()

    def pump(self, now_ns: int) -> None:
        """Forward status packets that reached the gateway by ``now_ns`` (called once per step)."""
        data = self.ttl.read() if self.ttl.buffer else b""
        if data:
            for item in self._parser.feed(data):
                if isinstance(item, dc.Packet):
                    self.tp.send(item.encode())
                    self.tunnelled_out += 1
        # Idle (nothing sent or received since the state machine was last idle): skip its pass.
        if data or self._active:
            self.tp.process()
            self._active = self.tp.transmitting() or self.tp.is_rx_active()

    def close(self) -> None:
        self.bus.shutdown()


class IsotpPortHandler:
    """``dynamixel_sdk.PortHandler`` look-alike that tunnels through the gateway over a python-can bus.

    Deadlines use the bus's simulation clock when it has one (:class:`SimCanBus`), else wall time.
    """

    #: Per-packet timeout (ms): the SDK's formula minus its USB latency-timer term, plus the gateway's
    #: up-to-one-step forwarding delay and ISO-TP flow control.
    TIMEOUT_MS = 20.0

    def __init__(
        self,
        bus: can.BusABC,
        *,
        rx_id: int = GATEWAY_TX_ID,
        tx_id: int = GATEWAY_RX_ID,
        clock: Callable[[], float] | None = None,
        port_name: str = "isotp",
    ) -> None:
        self.bus = bus
        self.clock = clock or getattr(bus, "sim_clock", None) or time.monotonic
        addr = isotp.Address(isotp.AddressingMode.Normal_11bits, rxid=rx_id, txid=tx_id)
        self._frames: deque[isotp.CanMessage] = deque()
        self.tp = isotp.TransportLayerLogic(
            rxfn=self._rxfn,  # type: ignore[arg-type]  # a no-argument rxfn is non-blocking (isotp inspects it)
            txfn=lambda m: bus.send(_to_can(m)),
            address=addr,
            params=ISOTP_PARAMS,
        )
        self.rx_id = rx_id
        self._buf = bytearray()
        self.is_open = False
        self.is_using = False
        self.baudrate = 1_000_000
        self.port_name = port_name
        self.packet_start_time = 0.0
        self.packet_timeout = 0.0

    def _rxfn(self) -> isotp.CanMessage | None:
        return self._frames.popleft() if self._frames else None

    def _pump(self, wait_s: float) -> None:
        msg = self.bus.recv(timeout=wait_s)
        while msg is not None:
            if msg.arbitration_id == self.rx_id and not msg.is_error_frame:
                self._frames.append(_to_isotp(msg))
            msg = self.bus.recv(timeout=0.0)
        self.tp.process()
        while (payload := self.tp.recv()) is not None:
            self._buf += payload

    # --- the PortHandler API the SDK's PacketHandler uses
    def openPort(self) -> bool:
        self.is_open = True
        return True

    def closePort(self) -> None:
        self.is_open = False

    def clearPort(self) -> None:
        self._pump(0.0)
        self._buf.clear()

    def setBaudRate(self, baudrate: int) -> bool:
        self.baudrate = baudrate
        return True

    def getBaudRate(self) -> int:
        return self.baudrate

    def getPortName(self) -> str:
        return self.port_name

    def getBytesAvailable(self) -> int:
        self._pump(0.0)
        return len(self._buf)

    def readPort(self, length: int) -> bytes:
        if len(self._buf) < length:
            self._pump(0.0005)
        out = bytes(self._buf[:length])
        del self._buf[:length]
        return out

    def writePort(self, packet) -> int:
        data = bytes(packet)
        self.tp.send(data)
        deadline = self.clock() + self.TIMEOUT_MS / 1e3
        self.tp.process()
        while self.tp.transmitting() and self.clock() < deadline:
            self._pump(0.0005)
        return len(data)

    def getCurrentTime(self) -> float:
        return self.clock() * 1000.0

    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.TIMEOUT_MS + packet_length * 10 * 1000.0 / self.baudrate

    def setPacketTimeoutMillis(self, msec: float) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = msec

    def isPacketTimeout(self) -> bool:
        if self.getCurrentTime() - self.packet_start_time > self.packet_timeout:
            self.packet_timeout = 0
            return True
        return False

    def getTimeSinceStart(self) -> float:
        return self.getCurrentTime() - self.packet_start_time
