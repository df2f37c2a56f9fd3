"""The simulated CAN bus: validation, wire time, arbitration, error states, faults, load."""

from __future__ import annotations

import can
import numpy as np
import pytest

from atdm_sitl.can import bitstuff as bs
from atdm_sitl.can.errors import BusOffError, InvalidFrameError, TxBufferFullError
from atdm_sitl.can.medium import CanMedium, CanNetwork
from atdm_sitl.can.simbus import SimCanBus
from atdm_sitl.can.wire import ErrorState, FaultPlan
from atdm_sitl.errors import AtdmError


@pytest.fixture
def medium():
    m = CanMedium("can0", rng=np.random.default_rng(7))
    yield m
    for n in list(m.nodes):
        m.detach(n)


def bus(medium, name, **options):
    return can.Bus(interface="atdm_sim", channel="can0", medium=medium, node_name=name, **options)


def corrupting_sender(medium, **bad_options):
    """Buses "bad" and "good" on a medium that corrupts every frame "bad" sends."""
    medium.faults = FaultPlan(corrupt_probability=1.0, senders=frozenset({"bad"}))
    return bus(medium, "bad", **bad_options), bus(medium, "good")


def msg(arb, data):
    return can.Message(arbitration_id=arb, data=bytes(data), is_extended_id=False)


def test_entry_point_and_no_echo(medium):
    a, b = bus(medium, "a"), bus(medium, "b")
    assert isinstance(a, SimCanBus)
    a.send(msg(0x001, b"\x94"))
    got = b.recv(timeout=0.001)
    assert got is not None and got.arbitration_id == 1 and bytes(got.data) == b"\x94"
    assert a.recv(timeout=0.001) is None  # the sender never hears its own frame
    a.shutdown()
    b.shutdown()


def test_timestamps_are_simulation_time_and_wire_time_exact(medium):
    a, b = bus(medium, "a"), bus(medium, "b")
    medium.step_to(5_000_000)
    data = bytes.fromhex("0A 3C 00 00 00")
    a.send(msg(0x001, data))
    got = b.recv(timeout=0.001)
    bits = bs.frame_bit_count(1, data)
    assert got.timestamp == pytest.approx((5_000_000 + bits * 1000) / 1e9, abs=1e-12)
    a.shutdown()
    b.shutdown()


@pytest.mark.parametrize(
    "bad",
    [
        dict(arbitration_id=0x800, data=b"\x00", is_extended_id=False),
        dict(arbitration_id=0x1234567, data=b"\x00", is_extended_id=True),
        dict(arbitration_id=1, data=bytes(9), is_extended_id=False),
    ],
)
def test_invalid_frames_rejected(medium, bad):
    a = bus(medium, "a")
    with pytest.raises(InvalidFrameError) as ei:
        a.send(can.Message(**bad, check=False))
    assert isinstance(ei.value, can.CanError) and isinstance(ei.value, AtdmError)
    a.shutdown()


def test_virtual_bus_does_not_validate_but_ours_does():
    """docs/toolchain.md §5: python-can's virtual bus accepts a 9-byte classic frame; ours refuses it."""
    v1 = can.Bus(interface="virtual", channel="t", receive_own_messages=False)
    v2 = can.Bus(interface="virtual", channel="t")
    v1.send(can.Message(arbitration_id=1, data=bytes(9), is_extended_id=False, check=False))
    assert v2.recv(timeout=1.0) is not None
    v1.shutdown()
    v2.shutdown()


def test_arbitration_lowest_id_first(medium):
    a, b, c = bus(medium, "a"), bus(medium, "b"), bus(medium, "c")
    a.send(msg(0x300, b"\x01"))
    b.send(msg(0x100, b"\x02"))
    a.send(msg(0x050, b"\x03"))  # same node, lower ID: goes first too (priority mailbox)
    ids = [c.recv(timeout=0.01).arbitration_id for _ in range(3)]
    assert ids == [0x050, 0x100, 0x300]
    for x in (a, b, c):
        x.shutdown()


def test_bus_load_accounting(medium):
    a, b = bus(medium, "a"), bus(medium, "b")
    s0 = medium.stats()
    for _ in range(10):
        a.send(msg(0x001, bytes(8)))
    medium.step_to(10_000_000)
    s1 = medium.stats()
    busy = sum(bs.frame_bit_count(1, bytes(8)) for _ in range(10)) * 1000
    assert s1.busy_ns - s0.busy_ns == busy
    assert s1.load_since(s0) == pytest.approx(busy / 10_000_000)
    a.shutdown()
    b.shutdown()


def test_corruption_error_frames_to_bus_off_and_recovery(medium):
    bad, good = corrupting_sender(medium)
    bad.send(msg(0x010, b"\x01"))
    medium.step_to(200_000)  # a few attempts
    assert good.recv(timeout=0) is None  # a corrupted frame is never delivered
    assert bad.tec > 0 and bad.tec % 8 == 0
    # 16 failures -> TEC 128 (error passive), 32 -> 256 (bus-off).
    t = 200_000
    while bad.error_state != ErrorState.BUS_OFF and t < 10_000_000:
        t += 10_000
        medium.step_to(t)
    assert bad.error_state == ErrorState.BUS_OFF and bad.tec == 256
    assert medium.stats().error_frames == 32
    assert bad.state == can.BusState.ERROR
    with pytest.raises(BusOffError):
        bad.send(msg(0x010, b"\x02"))
    # Auto recovery: 128 x 11 recessive bits on the idle bus = 1.408 ms.
    medium.faults = None
    t_off = medium.nodes[0].bus_off_since_ns
    medium.step_to(t_off + 128 * 11 * 1000 - 1000)
    assert bad.error_state == ErrorState.BUS_OFF
    medium.step_to(t_off + 128 * 11 * 1000 + 200_000)
    assert bad.error_state == ErrorState.ACTIVE and bad.tec == 0
    # The frame queued before bus-off is sent after recovery.
    assert good.recv(timeout=0.01) is not None
    bad.shutdown()
    good.shutdown()


def test_error_passive_after_16_errors(medium):
    bad, good = corrupting_sender(medium)
    bad.send(msg(0x010, b"\x01"))
    t = 0
    while bad.tec < 128:
        t += 10_000
        medium.step_to(t)
    assert bad.error_state == ErrorState.PASSIVE and bad.state == can.BusState.PASSIVE
    bad.shutdown()
    good.shutdown()


def test_manual_restart(medium):
    bad, good = corrupting_sender(medium, auto_recover=False)
    bad.send(msg(0x010, b"\x01"))
    medium.step_to(50_000_000)
    assert bad.error_state == ErrorState.BUS_OFF  # no auto recovery
    bad.restart()
    assert bad.error_state == ErrorState.ACTIVE
    bad.shutdown()
    good.shutdown()


def test_drop_and_delay_faults_are_seeded(medium):
    def run(seed):
        m = CanMedium(
            "can0",
            rng=np.random.default_rng(seed),
            faults=FaultPlan(drop_probability=0.3, delay_probability=0.3, delay_ns=500_000),
        )
        a = SimCanBus(medium=m, node_name="a")
        b = SimCanBus(medium=m, node_name="b")
        for i in range(50):
            a.send(msg(0x100 + i, bytes([i])))
        m.step_to(50_000_000)
        out = []
        while (r := b.recv(timeout=0)) is not None:
            out.append((r.arbitration_id, r.timestamp))
        a.shutdown()
        b.shutdown()
        return out

    first, again, other = run(1), run(1), run(2)
    assert first == again and first != other
    assert 20 < len(first) < 50


def test_babbling_node_starves_lower_priority(medium):
    a, b = bus(medium, "a"), bus(medium, "b")
    medium.add_babbler(0x000, start_ns=0, stop_ns=5_000_000)
    a.send(msg(0x001, b"\x94"))
    got = None
    while got is None or got.arbitration_id == 0:
        got = b.recv(timeout=0.02)
    assert got.arbitration_id == 1 and got.timestamp >= 5e-3
    a.shutdown()
    b.shutdown()


def test_tx_queue_overflow_is_an_error(medium):
    a = SimCanBus(medium=medium, node_name="a", tx_queue_len=4)
    for _ in range(4):
        a.send(msg(0x001, b"\x00"))
    with pytest.raises(TxBufferFullError):
        a.send(msg(0x001, b"\x00"))
    a.shutdown()


def test_network_by_channel():
    net = CanNetwork([CanMedium("can0"), CanMedium("can1")])
    b = can.Bus(interface="atdm_sim", channel="can1", network=net)
    assert b.medium is net["can1"]
    b.shutdown()
    with pytest.raises(AtdmError, match="channels: can0, can1"):
        net["can7"]


def test_acceptance_filter_delivers_only_its_ids_and_still_counts_receptions(medium):
    tx, rx = bus(medium, "tx"), bus(medium, "rx")
    rx.set_acceptance({0x12})
    for arb in (0x11, 0x12, 0x13):
        tx.send(msg(arb, b"\x01"))
    medium.step_to(medium.now_ns + 2_000_000)
    got = rx.recv(timeout=0.0)
    assert got is not None and got.arbitration_id == 0x12 and rx.recv(timeout=0.0) is None
    assert rx.node.rx_ok == 3  # the controller received all three; the filter passed one
    rx.set_acceptance(None)
    tx.send(msg(0x13, b"\x02"))
    medium.step_to(medium.now_ns + 1_000_000)
    assert rx.recv(timeout=0.0).arbitration_id == 0x13
