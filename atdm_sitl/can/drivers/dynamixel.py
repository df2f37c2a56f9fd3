"""``DynamixelDriver``: host driver for the XM430s, built on the official ``dynamixel_sdk``.

Give it a port path (a real U2D2, or the simulator's pty from ``buses.json``) or any object with the
``PortHandler`` API (:class:`atdm_sitl.can.isotp_gateway.IsotpPortHandler` through the CAN gateway).
Every SDK result is checked: a communication failure raises :class:`ReplyTimeoutError`, a status
error :class:`CommandRejectedError`, a hardware alert :class:`AlarmError`. Goal currents (and the
Current Limit) whose strand tension would exceed the cable working load raise ``LimitError``.
"""

from __future__ import annotations

import math
import select
import time
from dataclasses import dataclass

import dynamixel_sdk as sdk

from atdm_sitl.can import dynamixel_codec as dc
from atdm_sitl.can.dynamixel_codec import ADDR
from atdm_sitl.can.errors import AlarmError, CommandRejectedError, ReplyTimeoutError
from atdm_sitl.errors import LimitError

PRESENT_BLOCK = (ADDR["present_current"], 10)  # current(2) velocity(4) position(4), contiguous


#: Longest single wait for status bytes inside :meth:`WaitingPortHandler.readPort` (s). The SDK
#: re-checks its own packet timeout between reads, so this only bounds one wait.
MAX_READ_WAIT_S = 0.01
#: After a retransmission succeeds, how long the driver waits for the timed-out attempt's status
#: before it discards it (s): Protocol 2.0 status packets carry no sequence number, so a late one
#: would be taken for the next command's reply (a servo that answered 30-90 ms late on a loaded
#: host, beyond the SDK's ~34 ms status timeout, was seen here). Paid only after a retry.
LATE_STATUS_GRACE_S = 0.1


class WaitingPortHandler(sdk.PortHandler):
    """The SDK's ``PortHandler`` whose ``readPort`` waits for bytes instead of spinning.

    The stock ``readPort`` is pyserial with ``timeout=0`` and the ``PacketHandler`` calls it in a
    tight loop until its packet timeout. Each call releases and re-takes the GIL around a zero-timeout
    ``select``; CPython's GIL then never forces a switch (bpo-7946: the switch counter keeps moving, so
    a waiting thread never sets the drop request) and every other thread of the process — the
    simulation's, when the driver runs inside the simulator — gets the GIL only when it happens to win
    a race, which on this machine took 30-90 ms, beyond the SDK's 34 ms status timeout. Here an empty
    read blocks in ``select`` (GIL released) until a byte arrives or the SDK's packet timeout is due,
    then reads; the bytes returned and the SDK's timeout logic are unchanged. On hardware it simply
    stops the busy loop.
    """

    def readPort(self, length):
        data = self.ser.read(length)
        if data or length <= 0:
            return data
        left_s = (self.packet_timeout - self.getTimeSinceStart()) / 1e3
        if left_s > 0:
            select.select([self.ser.fileno()], [], [], min(left_s, MAX_READ_WAIT_S))
            data = self.ser.read(length)
        return data


@dataclass(frozen=True, slots=True)
class ServoState:
    device_id: int
    position_ticks: int
    velocity_rad_s: float
    current_a: float
    torque_n_m: float


class DynamixelDriver:
    def __init__(
        self,
        port,
        *,
        baud_bit_s: int = 1_000_000,
        capstan_radius_m: float = 0.011,
        working_load_n: float | None = None,
        torque_constant_n_m_a: float = 4.1 / 2.3,
        retries: int = 2,
    ) -> None:
        self.retries = retries
        self.retransmissions = 0
        self.port = WaitingPortHandler(port) if isinstance(port, str) else port
        self.ph = sdk.PacketHandler(2.0)
        self.kt = torque_constant_n_m_a
        self.capstan_radius_m = capstan_radius_m
        self.working_load_n = working_load_n
        if not self.port.openPort():
            raise ReplyTimeoutError(f"cannot open {getattr(self.port, 'port_name', port)}")
        self.port.setBaudRate(baud_bit_s)

    def close(self) -> None:
        self.port.closePort()

    # ------------------------------------------------------------------ checks
    def _check(self, what: str, dxl_id: int, comm: int, err: int) -> None:
        if comm != sdk.COMM_SUCCESS:
            raise ReplyTimeoutError(f"XM430 {dxl_id} {what}: {self.ph.getTxRxResult(comm)}")
        if err & 0x7F:
            raise CommandRejectedError(f"XM430 {dxl_id} {what}: {self.ph.getRxPacketError(err)}")
        if err & dc.ALERT_BIT:
            hw = self.read(dxl_id, "hardware_error_status")
            raise AlarmError(f"XM430 {dxl_id} {what}: hardware alert {dc.HardwareError(hw)!r}", dc.HardwareError(hw))

    @property
    def max_current_units(self) -> int | None:
        if self.working_load_n is None:
            return None
        return math.floor(self.working_load_n * self.capstan_radius_m / self.kt / dc.CURRENT_UNIT_A)

    def _txrx(self, fn, *args):
        """Call an SDK TxRx function; retry a lost or corrupt status (every access here is idempotent).
        A status that is only late still comes: after a retry it is awaited and dropped, so that it
        cannot answer the next command (:data:`LATE_STATUS_GRACE_S`)."""
        for attempt in range(self.retries + 1):
            result = fn(self.port, *args)
            comm = result[-2]
            if comm not in (sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_CORRUPT):
                if attempt:
                    self._drop_late_status()
                return result
            self.retransmissions += 1
        self._drop_late_status()
        return result

    def _drop_late_status(self) -> None:
        time.sleep(LATE_STATUS_GRACE_S)
        self.port.clearPort()

    # ------------------------------------------------------------------ register access
    def ping(self, dxl_id: int) -> int:
        model, comm, err = self._txrx(self.ph.ping, dxl_id)
        self._check("ping", dxl_id, comm, err & 0x7F)
        return model

    def read(self, dxl_id: int, name: str) -> int:
        it = dc.XM430_CONTROL_TABLE[ADDR[name]]
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}[it.size]
        value, comm, err = self._txrx(fn, dxl_id, it.address)
        if comm != sdk.COMM_SUCCESS or err & 0x7F:
            self._check(f"read {name}", dxl_id, comm, err & 0x7F)
        if it.signed and value >= 1 << (8 * it.size - 1):
            value -= 1 << (8 * it.size)
        return value

    def write(self, dxl_id: int, name: str, value: int) -> None:
        it = dc.XM430_CONTROL_TABLE[ADDR[name]]
        if (
            name in ("goal_current", "current_limit")
            and self.max_current_units is not None
            and abs(value) > self.max_current_units
        ):
            raise LimitError(
                f"XM430 {dxl_id}: {name} {abs(value) * dc.CURRENT_UNIT_A:.3f} A would pull "
                f"{abs(value) * dc.CURRENT_UNIT_A * self.kt / self.capstan_radius_m:.0f} N per strand, "
                f"above the cable working load {self.working_load_n:.0f} N; refused, not clipped"
            )
        raw = value & ((1 << (8 * it.size)) - 1)
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}[it.size]
        comm, err = self._txrx(fn, dxl_id, it.address, raw)
        self._check(f"write {name}={value}", dxl_id, comm, err)

    def reboot(self, dxl_id: int) -> None:
        comm, err = self._txrx(self.ph.reboot, dxl_id)  # rebooting twice is harmless: retried like a read
        self._check("reboot", dxl_id, comm, err & 0x7F)

    # ------------------------------------------------------------------ arm use
    def configure(self, ids: list[int], mode: int = dc.MODE_EXTENDED_POSITION) -> None:
        """Torque off, mode, cable-safe Current Limit (EEPROM), torque on."""
        for i in ids:
            self.ping(i)
            self.write(i, "torque_enable", 0)
            self.write(i, "operating_mode", mode)
            if self.max_current_units is not None:
                self.write(i, "current_limit", min(self.max_current_units, 1193))
            self.write(i, "torque_enable", 1)

    def set_positions(self, ticks: dict[int, int]) -> None:
        """One SYNC_WRITE of Goal Position (no status, like on hardware)."""
        gw = sdk.GroupSyncWrite(self.port, self.ph, ADDR["goal_position"], 4)
        for i, t in ticks.items():
            gw.addParam(i, list((int(t) & 0xFFFFFFFF).to_bytes(4, "little")))
        comm = gw.txPacket()
        if comm != sdk.COMM_SUCCESS:
            raise ReplyTimeoutError(f"sync write: {self.ph.getTxRxResult(comm)}")

    def read_states(self, ids: list[int]) -> dict[int, ServoState]:
        """One SYNC_READ of present current, velocity and position."""
        gr = sdk.GroupSyncRead(self.port, self.ph, *PRESENT_BLOCK)
        for i in ids:
            gr.addParam(i)
        for _ in range(self.retries + 1):
            comm = gr.txRxPacket()
            if comm == sdk.COMM_SUCCESS:
                break
            self.retransmissions += 1
        if comm != sdk.COMM_SUCCESS:
            raise ReplyTimeoutError(f"sync read {ids}: {self.ph.getTxRxResult(comm)}")
        out = {}
        for i in ids:

            def get(addr: int, n: int) -> int:
                v = gr.getData(i, addr, n)
                return v - (1 << (8 * n)) if v >= 1 << (8 * n - 1) else v

            cur = get(ADDR["present_current"], 2) * dc.CURRENT_UNIT_A
            vel = get(ADDR["present_velocity"], 4) * dc.VELOCITY_UNIT_RPM * 2 * math.pi / 60
            out[i] = ServoState(i, get(ADDR["present_position"], 4), vel, cur, cur * self.kt)
        return out
