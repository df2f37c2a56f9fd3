"""The arm's buses from the vehicle file's ``[actuators.*]``, and the bus-load report.

Load model per control cycle (docs/can-protocols.md §5): an INNFOS drive at ``rate_hz`` costs a
position write (5 bytes), a CVP request (1 byte) and its reply (8 bytes). The Dynamixel gateway
(ISO-TP over CAN, :mod:`.isotp_gateway`) carries at ``servo_rate_hz`` one SYNC_WRITE of the goal
positions and one SYNC_READ of the present positions with one status per servo, each segmented
into ISO-TP frames (+ flow control). Frames are charged at their worst-case stuffed length
(47 + 8n + floor((34 + 8n - 1)/4) bits), so the figures are upper bounds.

Budget: OUR CHOICE of 70 % of the bit rate (the usual design ceiling that leaves room for error
frames, retransmissions, alarm polls and jitter). Three INNFOS at 1 kHz need ~92 % of one 1 Mbit/s
bus: over budget, and one retransmission per cycle would already overrun the 1 ms period.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from atdm_sitl.can import dynamixel_codec as dc
from atdm_sitl.can.bitstuff import worst_case_bit_count
from atdm_sitl.errors import VehicleConfigError

LOAD_BUDGET = 0.70
DEFAULT_INNFOS_RATE_HZ = 1000.0
DEFAULT_SERVO_RATE_HZ = 100.0
#: ISO-TP IDs of the Dynamixel gateway (our choice: low priority, below every INNFOS address 1..0xFF).
GATEWAY_RX_ID = 0x600  # host -> gateway
GATEWAY_TX_ID = 0x680  # gateway -> host


@dataclass(frozen=True, slots=True)
class BusDevice:
    role: str
    kind: str
    device_id: int


@dataclass(frozen=True, slots=True)
class BusLayout:
    can: dict[str, tuple[BusDevice, ...]]
    ttl: dict[str, tuple[BusDevice, ...]]
    gateway_can: str | None  # which CAN bus carries the Dynamixel gateway
    gateway_ttl: str | None

    @classmethod
    def from_vehicle(cls, vehicle) -> BusLayout:
        can_buses: dict[str, list[BusDevice]] = {}
        ttl: dict[str, list[BusDevice]] = {}
        for a in vehicle.actuators:
            d = BusDevice(a.role, a.kind, a.device_id)
            if a.kind == "qdd_ne30_36":
                if a.bus.startswith("ttl"):
                    raise VehicleConfigError(
                        vehicle.source, f"actuators.{a.role}.bus", "an INNFOS drive needs a CAN bus"
                    )
                if not 1 <= a.device_id <= 0xFF:
                    raise VehicleConfigError(
                        vehicle.source,
                        f"actuators.{a.role}.device_id",
                        "INNFOS addresses are 0x01-0xFF (0 is broadcast)",
                    )
                can_buses.setdefault(a.bus, []).append(d)
            else:
                if not a.bus.startswith("ttl"):
                    raise VehicleConfigError(
                        vehicle.source,
                        f"actuators.{a.role}.bus",
                        "an XM430 sits on a TTL bus (ttlN); the CAN gateway reaches it",
                    )
                if not 0 <= a.device_id <= dc.MAX_ID:
                    raise VehicleConfigError(vehicle.source, f"actuators.{a.role}.device_id", "Dynamixel IDs are 0-252")
                ttl.setdefault(a.bus, []).append(d)
        gw_can = min(can_buses, key=lambda c: (len(can_buses[c]), c)) if can_buses and ttl else None
        gw_ttl = sorted(ttl)[0] if ttl else None
        return cls(
            {k: tuple(v) for k, v in sorted(can_buses.items())},
            {k: tuple(v) for k, v in sorted(ttl.items())},
            gw_can,
            gw_ttl,
        )


def innfos_cycle_bits() -> int:
    return worst_case_bit_count(5) + worst_case_bit_count(1) + worst_case_bit_count(8)


def isotp_frames(payload_len: int) -> list[int]:
    """Data lengths of the CAN frames that carry ``payload_len`` bytes (single or first+consecutive+FC)."""
    if payload_len <= 7:
        return [payload_len + 1]
    frames = [8]  # first frame: 2 PCI bytes + 6 data
    left = payload_len - 6
    frames += [8] * (left // 7) + ([left % 7 + 1] if left % 7 else [])
    frames.append(3)  # flow control from the receiver (blocksize 0: one FC)
    return frames


def gateway_cycle_bits(n_servos: int) -> tuple[int, int]:
    """(frames, worst-case bits) of one servo cycle through the gateway."""
    ids = list(range(1, n_servos + 1))
    sw = dc.sync_write(dc.ADDR["goal_position"], 4, {i: bytes(4) for i in ids}).encode()
    sr = dc.sync_read(dc.ADDR["present_position"], 4, ids).encode()
    st = dc.status(1, 0, bytes(4)).encode()
    lens = isotp_frames(len(sw)) + isotp_frames(len(sr)) + [n for _ in ids for n in isotp_frames(len(st))]
    return len(lens), sum(worst_case_bit_count(n) for n in lens)


@dataclass(frozen=True, slots=True)
class BusLoadRow:
    bus: str
    devices: str
    frames_per_s: float
    bits_per_s: float
    load: float
    budget: float
    fits: bool
    note: str


def load_report(
    layout: BusLayout,
    *,
    bitrate_bit_s: int = 1_000_000,
    innfos_rate_hz: float = DEFAULT_INNFOS_RATE_HZ,
    servo_rate_hz: float = DEFAULT_SERVO_RATE_HZ,
) -> list[BusLoadRow]:
    """One row per CAN bus of the layout, then the counterfactual "all INNFOS on one bus"."""
    rows = []
    n_servos = sum(len(v) for v in layout.ttl.values())
    gw_frames, gw_bits = gateway_cycle_bits(n_servos) if n_servos else (0, 0)

    def row(name: str, n_innfos: int, gateway: bool, devices: str, note: str) -> BusLoadRow:
        frames = 3 * n_innfos * innfos_rate_hz + (gw_frames * servo_rate_hz if gateway else 0)
        bits = n_innfos * innfos_cycle_bits() * innfos_rate_hz + (gw_bits * servo_rate_hz if gateway else 0)
        load = bits / bitrate_bit_s
        return BusLoadRow(name, devices, frames, bits, load, LOAD_BUDGET, load <= LOAD_BUDGET, note)

    for name, devs in layout.can.items():
        gw = name == layout.gateway_can
        label = ", ".join(f"{d.role}(0x{d.device_id:02X})" for d in devs) + (
            f", dynamixel gateway ({n_servos} servos)" if gw else ""
        )
        rows.append(row(name, len(devs), gw, label, "layout"))
    n_all = sum(len(v) for v in layout.can.values())
    if n_all > 1:
        rows.append(row("(one bus)", n_all, False, f"all {n_all} INNFOS drives", "what if: every drive on one bus"))
    return rows


def report_dict(rows: list[BusLoadRow], *, innfos_rate_hz: float, servo_rate_hz: float) -> dict:
    return {
        "innfos_rate_hz": innfos_rate_hz,
        "servo_rate_hz": servo_rate_hz,
        "innfos_cycle_bits_worst": innfos_cycle_bits(),
        "budget": LOAD_BUDGET,
        "buses": [asdict(r) for r in rows],
    }


def max_innfos_per_bus(bitrate_bit_s: int = 1_000_000, rate_hz: float = DEFAULT_INNFOS_RATE_HZ) -> int:
    return math.floor(LOAD_BUDGET * bitrate_bit_s / (innfos_cycle_bits() * rate_hz))
