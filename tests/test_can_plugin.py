"""The pytest plugin's fixtures themselves: the clock, the frame log, every fault, the marker, cleanup."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from atdm_sitl.can import dynamixel_codec as dc
from atdm_sitl.can.drivers.dynamixel import DynamixelDriver
from atdm_sitl.can.drivers.innfos import InnfosDriver
from atdm_sitl.can.errors import AlarmError, ReplyTimeoutError
from atdm_sitl.can.harness import RigBench
from atdm_sitl.can.innfos_commands import Alarm, Mode
from atdm_sitl.can.wire import ErrorState
from atdm_sitl.errors import UsageError

manual = pytest.mark.atdm_rig(clock="manual")


def test_the_plugin_is_registered_under_its_entry_point_name(pytestconfig):
    assert pytestconfig.pluginmanager.has_plugin("atdm_sitl")


@manual
def test_manual_clock_steps_whole_physics_steps(atdm_rig, rig_clock):
    assert not rig_clock.running and rig_clock.now_ns == 0
    rig_clock.advance(0.0105)
    assert rig_clock.now_ns == 11_000_000  # 1 ms steps: the step that crosses 10.5 ms completes
    rig_clock.advance(0.0)
    assert rig_clock.now_ns == 11_000_000
    with pytest.raises(UsageError):
        rig_clock.advance(-1.0)


def test_realtime_clock_runs_and_pauses(atdm_rig, rig_clock):
    assert rig_clock.running
    t0 = rig_clock.now_ns
    rig_clock.advance(0.05)  # waits for the simulation thread
    assert rig_clock.now_ns >= t0 + 50_000_000
    rig_clock.pause()
    frozen = rig_clock.now_ns
    time.sleep(0.05)
    assert rig_clock.now_ns == frozen and not rig_clock.running
    rig_clock.advance(0.002)
    assert rig_clock.now_ns == frozen + 2_000_000
    rig_clock.resume(speed=2.0)
    assert rig_clock.running and rig_clock.speed == 2.0


def test_in_process_handles_only_with_the_clock_paused(atdm_rig, rig_clock):
    with pytest.raises(UsageError, match="pause the clock"):
        atdm_rig.sim_bus("can0")
    rig_clock.pause()
    bus = atdm_rig.sim_bus("can0", node_name="mine")
    with pytest.raises(UsageError, match="mine"):
        rig_clock.resume()
    bus.shutdown()
    rig_clock.resume()


@pytest.mark.atdm_rig(clock="manual", seed=5)
def test_frame_log_has_every_frame_with_simulation_timestamps(atdm_rig, atdm_frames, atdm_faults):
    drv = InnfosDriver(atdm_rig.sim_bus("can0", node_name="host"))
    drv.configure(1)
    n = len(atdm_frames)
    atdm_faults.corrupt(1.0, channel="can0", senders=["elbow"], duration_s=0.0005)
    st = drv.read_cvp(1)  # the reply's first attempts are corrupted, then the plan ends: retransmitted
    errors = atdm_frames.error_frames("can0")
    assert errors and all(m.is_error_frame for m in errors)
    cvp = [m for m in atdm_frames.frames("can0", arbitration_id=1, errors=False)[n:] if m.data[0] == 0x94]
    assert [m.dlc for m in cvp] == [1, 8]  # the request, then the reply that finally got through
    assert cvp[-1].timestamp == pytest.approx(st.time_s)
    assert atdm_rig.rig.network["can0"].faults is None  # the timed plan ended itself
    atdm_frames.clear()
    assert len(atdm_frames) == 0


@manual
def test_frame_log_saves_a_python_can_log(atdm_rig, atdm_frames, tmp_path):
    InnfosDriver(atdm_rig.sim_bus("can1", node_name="host")).handshake(3)
    atdm_frames.save(tmp_path / "bus.asc")
    got = [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(tmp_path / "bus.asc"))]
    assert got == [(m.arbitration_id, bytes(m.data)) for m in atdm_frames.frames()]
    assert got[0] == (3, b"\x00")
    with pytest.raises(UsageError):
        atdm_frames.save(tmp_path / "bus.txt")


def test_bus_off_of_a_socketcand_client_and_its_recovery(atdm_rig, atdm_faults, rig_clock):
    cfg = atdm_rig.socketcand_config("can1")
    with can.Bus(**cfg) as a, can.Bus(**cfg) as b:
        time.sleep(0.2)  # both clients in raw mode
        names = atdm_faults.node_names("can1")["can1"]
        assert sum(n.startswith("socketcand-") for n in names) == 2
        a.send(can.Message(arbitration_id=0x7AB, data=b"\x01", is_extended_id=False))
        assert b.recv(timeout=2.0) is not None
        b_node = names[-1]  # the client that connected last
        atdm_faults.bus_off(b_node, duration_s=0.3)
        node = atdm_rig.rig.network["can1"].node(b_node)
        assert node.state == ErrorState.BUS_OFF
        a.send(can.Message(arbitration_id=0x7AC, data=b"\x02", is_extended_id=False))
        assert b.recv(timeout=0.1) is None  # a bus-off controller hears nothing
        rig_clock.advance(0.4)
        assert node.state == ErrorState.ACTIVE
        a.send(can.Message(arbitration_id=0x7AD, data=b"\x03", is_extended_id=False))
        got = b.recv(timeout=2.0)
        assert got is not None and got.arbitration_id == 0x7AD


@manual
def test_forced_bus_off_recovers_after_128_times_11_recessive_bits(atdm_rig, atdm_faults, rig_clock):
    atdm_faults.bus_off("wrist_yaw")
    node = atdm_rig.rig.network["can1"].node("innfos-3")
    assert node.state == ErrorState.BUS_OFF and node.tec == 256
    rig_clock.advance(0.001)  # 1 ms < 1.408 ms
    assert node.state == ErrorState.BUS_OFF
    rig_clock.advance(0.001)
    assert node.state == ErrorState.ACTIVE and node.tec == 0


@manual
def test_held_alarm_cannot_be_cleared_until_released(atdm_rig, atdm_faults):
    drv = InnfosDriver(atdm_rig.sim_bus("can0", node_name="host"))
    drv.configure(2, Mode.POSITION)
    atdm_faults.alarm("wrist_pitch", Alarm.LOCKED_ROTOR, hold=True)
    with pytest.raises(AlarmError, match="LOCKED_ROTOR"):
        drv.check_alarms(2)
    assert not drv.clear_alarms(2)
    atdm_faults.release_alarm("wrist_pitch")
    assert drv.clear_alarms(2) and drv.read_alarms(2) == Alarm(0)
    atdm_faults.alarm("wrist_pitch", Alarm.GATE_DRIVER)  # not held: 0xFE clears it at once
    assert drv.read_alarms(2) == Alarm.GATE_DRIVER and drv.clear_alarms(2)


@manual
def test_supply_voltage_and_overheat_take_the_models_own_paths(atdm_rig, atdm_faults, rig_clock):
    drv = InnfosDriver(atdm_rig.sim_bus("can1", node_name="host"))
    atdm_faults.supply_voltage("wrist_yaw", 20.0)
    assert drv.read_alarms(3) == Alarm.UNDER_VOLTAGE
    atdm_faults.supply_voltage("wrist_yaw", 42.0)
    assert drv.clear_alarms(3)
    atdm_faults.overheat("wrist_yaw")
    rig_clock.advance(0.001)
    assert drv.read_alarms(3) == Alarm.OVER_TEMPERATURE
    with pytest.raises(UsageError):
        atdm_faults.supply_voltage("gripper", 20.0)


@manual
def test_cut_cable_frees_the_capstan_and_the_drive_reports_it(atdm_rig, atdm_faults, rig_clock):
    drv = InnfosDriver(atdm_rig.sim_bus("can0", node_name="host"))
    load = atdm_rig.rig.load
    load.phi[0] = 0.2  # the elbow's spring pulls the capstan back while the cable holds
    rig_clock.advance(0.01)
    assert load.phi_dot[0] < 0
    atdm_faults.cut_cable("elbow")
    assert load.broken[0] and load._k[0] == 0.0 and load._j[0] < load.inertia_kg_m2[0]
    with pytest.raises(AlarmError, match="SIM_LOAD_LOST"):
        drv.check_alarms(1)
    assert not drv.clear_alarms(1)
    atdm_faults.splice_cable("elbow")
    assert not load.broken[0] and drv.clear_alarms(1)


@manual
def test_unplugged_drive_does_not_answer_until_plugged_back(atdm_rig, atdm_faults):
    drv = InnfosDriver(atdm_rig.sim_bus("can0", node_name="host"), retries=0)
    assert drv.handshake(1)
    atdm_faults.unplug("elbow")
    with pytest.raises(ReplyTimeoutError):
        drv.handshake(1)
    assert drv.handshake(2)  # the other drive on the bus is still there
    atdm_faults.plug("elbow")
    assert drv.handshake(1)
    with pytest.raises(UsageError, match="TTL"):
        atdm_faults.unplug("gripper")


def test_xm430_hardware_alert_and_the_ttl_log(atdm_rig, atdm_dynamixel_pty, atdm_faults, atdm_frames):
    assert atdm_dynamixel_pty.channel == "ttl0" and atdm_dynamixel_pty.ids == (1, 2)
    drv = DynamixelDriver(atdm_dynamixel_pty.path)
    try:
        drv.configure([1])
        atdm_faults.alarm("wrist_roll", dc.HardwareError.ELECTRICAL_SHOCK, hold=True)
        with pytest.raises(AlarmError, match="ELECTRICAL_SHOCK"):
            drv.write(1, "led", 1)
        assert atdm_rig.devices["wrist_roll"].table.get("torque_enable") == 0  # a Shutdown bit
        drv.reboot(1)
        assert drv.read(1, "hardware_error_status") & dc.HardwareError.ELECTRICAL_SHOCK  # held across REBOOT
        atdm_faults.release_alarm("wrist_roll")
        drv.reboot(1)
        assert drv.read(1, "hardware_error_status") == 0
    finally:
        drv.close()
    sent = atdm_frames.ttl_packets("ttl0")
    answered = atdm_frames.ttl_packets("ttl0", from_host=False)
    assert any(p.instruction == dc.Instruction.REBOOT for p in sent)
    assert answered and all(p.is_status for p in answered)


def test_bench_without_pytest_closes_everything(vehicle):
    before = set(threading.enumerate())
    with RigBench(vehicle, seed=1) as bench:
        assert bench.endpoints()["socketcand"]["port"] == bench.port
        bench.clock.advance(0.01)
    assert set(threading.enumerate()) <= before
    assert bench.server is not None and bench.server._sock.fileno() == -1
    assert all(p._closed for p in bench.ptys.values())
    with pytest.raises(UsageError):
        RigBench(vehicle, clock="wall")


def test_fault_plans_are_seeded(vehicle):
    def run():
        with RigBench(vehicle, seed=4, clock="manual", socketcand=False, ptys=False) as bench:
            bench.faults.frames("can0", drop=0.3, corrupt=0.2)
            drv = InnfosDriver(bench.sim_bus("can0", node_name="host"), retries=5)
            drv.configure(1)
            for k in range(20):
                drv.cycle({1: 0.001 * k})
            return [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in bench.frames.frames()]

    first, again = run(), run()
    assert first == again and len(first) > 40
    assert np.isfinite([t for t, *_ in first]).all()


def test_the_guide_shows_the_worked_example_as_the_suite_runs_it():
    root = Path(__file__).resolve().parents[1]
    guide = (root / "docs" / "testing-your-driver.md").read_text(encoding="utf-8")
    start = "<!-- example: tests/test_can_driver_example.py -->\n```python\n"
    assert start in guide
    shown = guide.split(start, 1)[1].split("```\n<!-- end example -->", 1)[0]
    assert shown == (root / "tests" / "test_can_driver_example.py").read_text(encoding="utf-8")


OUTSIDE_TEST = """
import can
import pytest


@pytest.mark.atdm_rig(clock="manual", seed=2)
def test_heartbeat(atdm_rig, atdm_frames):
    bus = atdm_rig.sim_bus("can0")
    bus.send(can.Message(arbitration_id=1, data=b"\\x00", is_extended_id=False))
    reply = bus.recv(timeout=0.01)
    assert reply is not None and bytes(reply.data) == b"\\x00\\x01"
    assert len(atdm_frames) == 2


@pytest.mark.atdm_rig(clock="sundial")
def test_unknown_option(atdm_rig):
    pass
"""


def test_a_project_of_its_own_gets_the_fixtures_and_the_marker(tmp_path):
    """A user's test directory, no conftest.py: the fixtures come from the installed plugin (its entry
    point; by ``-p`` where the installed metadata predates it) and ``--strict-markers`` knows the marker."""
    from importlib.metadata import entry_points

    (tmp_path / "test_outside.py").write_text(OUTSIDE_TEST, encoding="utf-8")
    installed = any(ep.name == "atdm_sitl" for ep in entry_points(group="pytest11"))
    args = [] if installed else ["-p", "atdm_sitl.can.pytest_plugin"]
    r = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "--strict-markers", "-p", "no:cacheprovider", *args, str(tmp_path)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert "1 passed, 1 error" in r.stdout, r.stdout + r.stderr
    assert "clock must be 'realtime' or 'manual' (got 'sundial')" in r.stdout
