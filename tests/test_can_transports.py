"""Across real boundaries: python-can's socketcand client in a SUBPROCESS, dynamixel_sdk over a pty,
the Dynamixel gateway over ISO-TP, and CAN logging with replay determinism."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time

import can
import pytest

from atdm_sitl.can import dynamixel_codec as dc
from atdm_sitl.can.devices.xm430 import Xm430
from atdm_sitl.can.drivers.dynamixel import DynamixelDriver
from atdm_sitl.can.errors import AlarmError, CommandRejectedError
from atdm_sitl.can.harness import RigBench
from atdm_sitl.can.isotp_gateway import IsotpPortHandler
from atdm_sitl.can.ttlbus import TtlBus
from atdm_sitl.errors import LimitError

# The rig of the tests below that take ``atdm_rig``: served on 127.0.0.1 and on ptys, stepped in real
# time in its own (simulation) thread (the pytest plugin's default).


CLIENT = textwrap.dedent("""
    import json, sys, can
    from atdm_sitl.can.drivers.innfos import InnfosDriver
    from atdm_sitl.can.innfos_commands import Mode, Alarm
    from atdm_sitl.can.errors import ReplyTimeoutError
    port = int(sys.argv[1])
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="can0")
    out = {}
    try:
        drv = InnfosDriver(bus, timeout_s=0.1, retries=1)   # wall-clock deadlines here
        out["handshake"] = drv.handshake(1)
        out["full_scale"] = drv.current_full_scale(1)
        drv.configure(1, Mode.POSITION)
        s0 = drv.read_cvp(1)
        drv.set_position(1, s0.position_r + 0.5)
        import time; time.sleep(0.3)
        s1 = drv.read_cvp(1)
        out["moved_r"] = s1.position_r - s0.position_r
        out["sim_time_advances"] = s1.time_s > s0.time_s
        drv.set_position(1, s1.position_r + 5.0)           # > 1 R: the drive alarms
        time.sleep(0.05)
        out["alarm"] = int(drv.read_alarms(1))
        out["cleared"] = drv.clear_alarms(1)
        try:
            drv.handshake(0x42)
        except ReplyTimeoutError:
            out["unknown_id_timeout"] = True
        out["late"] = drv.late_replies
    finally:
        bus.shutdown()
    print(json.dumps(out))
""")


def test_socketcand_client_in_another_process(atdm_rig, tmp_path):
    script = tmp_path / "client.py"
    script.write_text(CLIENT)
    r = subprocess.run([sys.executable, str(script), str(atdm_rig.port)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["handshake"] is True and out["full_scale"] == 16.5
    assert 0.4 < out["moved_r"] < 0.6
    assert out["sim_time_advances"]
    assert out["alarm"] == 0x0200 and out["cleared"] is True
    assert out["unknown_id_timeout"] is True


def test_buses_json(atdm_rig, tmp_path):
    p = tmp_path / "buses.json"
    atdm_rig.write_buses_json(p)
    d = json.loads(p.read_text())
    assert d["socketcand"]["host"] == "127.0.0.1" and d["socketcand"]["channels"] == ["can0", "can1"]
    assert d["devices"]["elbow"] == {"kind": "qdd_ne30_36", "bus": "can0", "device_id": 1}
    assert d["ptys"]["ttl0"].startswith("/dev/pts/")


def _heard(sender, receiver, arbitration_id: int, data: bytes) -> None:
    """``sender``'s frame reaches ``receiver`` over the server, as sent."""
    sender.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
    got = receiver.recv(timeout=2.0)
    assert got is not None and got.arbitration_id == arbitration_id and bytes(got.data) == data


def test_socketcand_two_clients_see_each_other_not_themselves(atdm_rig):
    a = can.Bus(**atdm_rig.socketcand_config("can1"))
    b = can.Bus(**atdm_rig.socketcand_config("can1"))
    try:
        time.sleep(0.2)
        _heard(a, b, 0x7AB, b"\x01\x02")
        assert a.recv(timeout=0.2) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_socketcand_serves_a_new_client_after_one_hung_up(atdm_rig):
    """A raw-mode client that closes its socket leaves the server's poll set; the next client (the
    kernel hands it the freed descriptor number first) is served, and so is the one that stayed."""
    stays = can.Bus(**atdm_rig.socketcand_config("can1"))
    leaves = can.Bus(**atdm_rig.socketcand_config("can1"))
    try:
        time.sleep(0.2)
        leaves.shutdown()
        comes = can.Bus(**atdm_rig.socketcand_config("can1"))
        try:
            time.sleep(0.2)
            _heard(comes, stays, 0x7AC, b"\x05")
            _heard(stays, comes, 0x7AD, b"\x06")
        finally:
            comes.shutdown()
    finally:
        stays.shutdown()


def test_dynamixel_sdk_over_pty(atdm_dynamixel_pty, vehicle):
    drv = DynamixelDriver(atdm_dynamixel_pty.path, working_load_n=vehicle.cable.working_load_n)
    try:
        assert drv.ping(1) == dc.XM430_MODEL_NUMBER and drv.ping(2) == dc.XM430_MODEL_NUMBER
        drv.configure([1, 2])
        # EEPROM lock: Operating Mode with torque on -> access error.
        with pytest.raises(CommandRejectedError, match="not available to target address"):
            drv.write(1, "operating_mode", 3)
        with pytest.raises(LimitError, match="working load"):
            drv.write(1, "goal_current", 1000)
        drv.set_positions({1: 300, 2: -200})
        import time

        time.sleep(0.4)
        st = drv.read_states([1, 2])
        assert abs(st[1].position_ticks - 300) < 20 and abs(st[2].position_ticks + 200) < 20
        # Broadcast ping: every servo answers, in ID order.
        import dynamixel_sdk as sdk

        found, comm = drv.ph.broadcastPing(drv.port)
        assert comm == sdk.COMM_SUCCESS and sorted(found) == [1, 2]
    finally:
        drv.close()


def test_dynamixel_watchdog_and_shutdown_until_reboot(atdm_rig, atdm_dynamixel_pty, atdm_faults):
    drv = DynamixelDriver(atdm_dynamixel_pty.path)
    servo = atdm_rig.devices["gripper"]
    try:
        drv.configure([2])
        drv.write(2, "bus_watchdog", 5)  # 100 ms
        import time

        time.sleep(0.4)
        assert servo.watchdog_tripped
        with pytest.raises(CommandRejectedError):
            drv.write(2, "goal_position", 100)
        drv.write(2, "bus_watchdog", 0)
        drv.write(2, "goal_position", 100)
        # Device state changes go through the simulation thread (no race with the step's thermal update).
        atdm_faults.overheat("gripper", 99.0)  # -> shutdown (0x34)
        time.sleep(0.05)
        with pytest.raises(AlarmError, match="OVERHEATING"):
            drv.write(2, "led", 1)
        assert servo.table.get("torque_enable") == 0
        atdm_faults.cool("gripper", 30.0)
        time.sleep(0.05)
        drv.reboot(2)
        time.sleep(0.05)
        assert drv.read(2, "hardware_error_status") == 0
        drv.write(2, "torque_enable", 1)
    finally:
        drv.close()


# ---------------------------------------------------------------- in-process: TTL bus, gateway
def ttl_pair():
    s1, s2 = Xm430(1), Xm430(2)
    bus = TtlBus("ttl0", [s1, s2], baud_bit_s=57600)
    return bus, bus.open_port(), s1, s2


def exchange(bus, port, pkt: bytes, until_ns=20_000_000):
    port.write(pkt, bus.now_ns)
    bus.step_to(bus.now_ns + until_ns)
    return port.read()


def test_ttl_wire_time_and_return_delay():
    bus, port, s1, _ = ttl_pair()
    ping = dc.ping(1).encode()
    port.write(ping, 0)
    bus.step_to(100_000_000)
    # 10 bytes at 57600 8N1 + 500 us return delay + 14-byte status.
    expect = round(10 * 10 * 1e9 / 57600) + 500_000 + round(14 * 10 * 1e9 / 57600)
    assert bus._line_free_ns == expect
    assert dc.decode(port.read()).params[1:3] == (1020).to_bytes(2, "little")


def test_crc_error_and_garbage_resync():
    bus, port, s1, _ = ttl_pair()
    bad = bytearray(dc.ping(1).encode())
    bad[-1] ^= 0xFF
    out = exchange(bus, port, b"\x00\x13\xff" + bytes(bad) + dc.ping(2).encode())
    pkts = dc.PacketParser().feed(out)
    assert [p.device_id for p in pkts if isinstance(p, dc.Packet)] == [2]
    assert bus.crc_errors == 1


def test_broadcast_write_no_status_and_sync_read_order():
    bus, port, s1, s2 = ttl_pair()
    assert exchange(bus, port, dc.write(dc.BROADCAST_ID, dc.ADDR["led"], b"\x01").encode()) == b""
    assert s1.table.get("led") == 1 and s2.table.get("led") == 1
    out = exchange(bus, port, dc.sync_read(dc.ADDR["id"], 1, [2, 1]).encode())
    pkts = [p for p in dc.PacketParser().feed(out) if isinstance(p, dc.Packet)]
    assert [p.device_id for p in pkts] == [2, 1]


def test_stuffed_goal_position_round_trip():
    bus, port, s1, _ = ttl_pair()
    exchange(bus, port, dc.write(1, dc.ADDR["torque_enable"], b"\x01").encode())
    value = int.from_bytes(b"\xfd\xff\xff\x00", "little")  # the little-endian bytes contain FF FF FD? no:
    pkt = dc.write(1, dc.ADDR["goal_position"], (0x00FDFFFF).to_bytes(4, "little"))
    raw = pkt.encode()
    assert b"\xff\xff\xfd\xfd" in raw
    out = exchange(bus, port, raw)
    assert dc.decode(out).error == dc.StatusError.DATA_RANGE  # 16.6 M ticks is out of range: but parsed
    del value


def test_reg_write_action_factory_reset():
    bus, port, s1, _ = ttl_pair()
    exchange(bus, port, dc.reg_write(1, dc.ADDR["led"], b"\x01").encode())
    assert s1.table.get("led") == 0
    exchange(bus, port, dc.action().encode())
    assert s1.table.get("led") == 1
    exchange(bus, port, dc.write(1, dc.ADDR["return_delay_time"], b"\x0a").encode())
    exchange(bus, port, dc.factory_reset(1, 0x02).encode())
    assert s1.table.get("return_delay_time") == 250 and s1.device_id == 1


@pytest.mark.atdm_rig(clock="manual")
def test_gateway_over_isotp_with_the_sdk(atdm_rig):
    """The official PacketHandler through IsotpPortHandler -> CAN -> gateway -> TTL -> XM430, in
    lockstep: the handle's waits step the rig (wire, TTL, gateway, servos)."""
    host = atdm_rig.sim_bus(atdm_rig.rig.layout.gateway_can, node_name="host")
    gw = atdm_rig.rig.gateway
    drv = DynamixelDriver(IsotpPortHandler(host))
    assert drv.ping(1) == 1020
    drv.write(1, "torque_enable", 1)
    with pytest.raises(CommandRejectedError):
        drv.write(1, "operating_mode", 1)  # EEPROM lock, through the gateway
    assert drv.read(1, "present_temperature") == 25
    assert gw.tunnelled_in >= 4 and gw.tunnelled_out >= 4


# ---------------------------------------------------------------- logging and replay
@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_log_and_replay_determinism(vehicle, tmp_path, suffix):
    from atdm_sitl.can.drivers.innfos import InnfosDriver

    def run(path):
        with RigBench(vehicle, seed=11, clock="manual", socketcand=False, ptys=False) as bench:
            bench.faults.frames("can0", corrupt=0.05, drop=0.02)
            drv = InnfosDriver(bench.sim_bus("can0", node_name="host"), retries=3)
            drv.configure(1)
            drv.configure(2)
            for k in range(100):
                try:
                    drv.cycle({1: 0.001 * k, 2: -0.001 * k})
                except can.CanError:
                    pass
                except Exception as exc:  # ReplyTimeoutError under the injected faults is allowed
                    assert "no reply" in str(exc)
            bench.frames.save(path)
        return [
            (round(msg.timestamp, 6), msg.arbitration_id, bytes(msg.data), msg.is_error_frame)
            for msg in can.LogReader(str(path))
        ]

    a = run(tmp_path / f"a{suffix}")
    b = run(tmp_path / f"b{suffix}")
    assert len(a) > 300 and a == b
    assert any(e for *_, e in a)  # the error frames are in the log


def test_dynamixel_driver_drops_the_late_status_of_a_retried_command():
    """Protocol 2.0 status packets carry no sequence number. A servo that answers the first copy of
    a write after the SDK's status timeout gets the write twice; the driver takes the first status
    and must not let the second one answer its next command. A scripted servo on a real pty: the
    first write's status comes 60 ms late, the retry's 5 ms later with an error code, the next
    write's at once."""
    import os
    import threading
    import time
    import tty

    from atdm_sitl.can import dynamixel_codec as dc

    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    writes, stop = [], threading.Event()

    def servo() -> None:
        parser = dc.PacketParser()
        os.set_blocking(master, False)
        while not stop.is_set():
            try:
                data = os.read(master, 4096)
            except BlockingIOError:
                time.sleep(0.001)
                continue
            for pkt in parser.feed(data):
                if not isinstance(pkt, dc.Packet) or pkt.instruction != dc.Instruction.WRITE:
                    continue
                writes.append(pkt)
                delay_s, error = {1: (0.06, 0), 2: (0.005, dc.StatusError.DATA_LIMIT)}.get(len(writes), (0.0, 0))
                time.sleep(delay_s)
                os.write(master, dc.status(pkt.device_id, error).encode())

    thread = threading.Thread(target=servo, daemon=True)
    thread.start()
    drv = DynamixelDriver(path)
    try:
        drv.write(2, "led", 1)  # answered late: retransmitted once, the first status taken
        assert drv.retransmissions == 1 and len(writes) == 2
        drv.write(2, "led", 0)  # its own status, not the retry's late DATA_LIMIT
        assert len(writes) == 3
    finally:
        drv.close()
        stop.set()
        thread.join(2.0)
        os.close(master)
        os.close(slave)
