"""The battery and the arm in the flight logs, read back with pyulog: the battery simulator (PX4's
model on simulation time) and its ``battery_status``, SYS_STATUS/BATTERY_STATUS read by real
MAVSDK, the simulator's arm telemetry over the HIL link as ``arm_joints``/``arm_tendons``/
``arm_drives``/``can_bus`` (flight.ulg of a ``run --can`` session, and arm.ulg, which the session
writes for any other flight stack), each value equal to what was sent."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog
from support.cli_runs import first_value, leased_instance, run_args
from support.hil_peer import REPLY, ScriptedPeer
from test_ulog_flight_log import _estimate, _frame, _params

from atdm_sitl.arm.transmission import ROLES
from atdm_sitl.autopilot import battery as bm
from atdm_sitl.autopilot import commander as cm
from atdm_sitl.autopilot.arm_log import ArmLogFile
from atdm_sitl.autopilot.flight_log import INTERVAL_US, FlightLog
from atdm_sitl.autopilot.ground_link import API_BASE_PORT, GroundLink
from atdm_sitl.autopilot.hil_client import HilClient
from atdm_sitl.autopilot.interfaces import ControlOutput
from atdm_sitl.autopilot.mavlink_streams import FlightTelemetry, battery_status, stream_message
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore
from atdm_sitl.mavlink import hil_protocol as hp
from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.mavlink.hil_messages import DebugFloatArray, HilSensor
from atdm_sitl.plant.cables import CABLE_NAMES
from atdm_sitl.ulog import px4_messages as pm

CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]
FRAME_US = 4_000
F32 = np.float32


def _battery(**overrides) -> tuple[ParamStore, bm.BatterySimulator]:
    params = ParamStore(bm.BATTERY_PARAMS)
    for name, value in overrides.items():
        assert params.set(name, value), name
    return params, bm.BatterySimulator(params)


def _run(sim: bm.BatterySimulator, t0_us: int, seconds: float, armed: bool) -> list[bm.BatteryStatus]:
    """The readings of ``seconds`` of 250 Hz sensor frames from t0_us on (one every 10 ms)."""
    out = []
    for k in range(round(seconds * 1e6 / FRAME_US)):
        status = sim.update(t0_us + k * FRAME_US, armed)
        if status is not None:
            out.append(status)
    return out


def test_the_battery_drains_while_armed_down_to_its_floor_and_is_full_again_when_disarmed():
    """PX4's defaults: 4 cells of 3.6..4.05 V, 60 s from full to empty, never below 50 %."""
    _, sim = _battery()
    idle = _run(sim, FRAME_US, 5.0, armed=False)
    assert len(idle) == pytest.approx(5.0 / 0.01, abs=1)
    assert np.diff([s.time_us for s in idle]).max() <= bm.SAMPLE_INTERVAL_US + FRAME_US  # the next frame
    assert all(s.voltage_v == pytest.approx(4.05 * 4) and s.remaining == pytest.approx(1.0) for s in idle)
    assert all(s.connected and s.cell_count == 4 and s.warning == bm.WARNING_NONE for s in idle)
    assert all(s.current_a == -1.0 and math.isnan(s.time_remaining_s) and s.scale == 1.0 for s in idle)
    t_arm = 5_000_000 + FRAME_US
    flight = _run(sim, t_arm, 40.0, armed=True)
    t0 = flight[0].time_us
    for s in flight:
        charge = max(1.0 - (s.time_us - t0) / 60e6, 0.5)
        assert s.voltage_v == pytest.approx((3.6 + 0.45 * charge) * 4, abs=1e-9)
    at_floor = flight[-1]
    assert at_floor.voltage_v == pytest.approx(15.3) and at_floor.remaining == pytest.approx(0.5, abs=1e-3)
    assert at_floor.scale == pytest.approx(4.05 / 3.825, abs=1e-3)
    mid = next(s for s in flight if s.time_us - t0 >= 15_000_000)
    # The library reads the filtered cell voltage (1 s time constant): about 1 s behind the pack.
    assert mid.remaining == pytest.approx(1.0 - (mid.time_us - t0 - 1e6) / 60e6, abs=2e-3)
    back = _run(sim, t_arm + 40_000_000, 5.0, armed=False)
    assert back[0].voltage_v == pytest.approx(16.2) and back[-1].remaining == pytest.approx(1.0, abs=1e-2)


def test_warnings_come_in_order_as_the_battery_empties_and_sim_bat_enable_0_turns_it_off():
    params, sim = _battery(SIM_BAT_MIN_PCT=0.0, SIM_BAT_DRAIN=10.0)
    readings = _run(sim, FRAME_US, 14.0, armed=True)
    warnings = [s.warning for s in readings]
    firsts = [warnings.index(w) for w in (bm.WARNING_LOW, bm.WARNING_CRITICAL, bm.WARNING_EMERGENCY)]
    assert firsts == sorted(firsts) and warnings == sorted(warnings)
    low = readings[firsts[0]]
    assert low.remaining < 0.15 <= readings[firsts[0] - 1].remaining
    assert readings[-1].voltage_v == pytest.approx(3.6 * 4) and readings[-1].remaining == pytest.approx(0, abs=0.01)
    assert params.set("SIM_BAT_ENABLE", 0)
    assert _run(sim, 20_000_000, 1.0, armed=True) == [] and sim.status is None


def test_battery_status_in_the_flight_log_holds_each_reading_written(tmp_path):
    """battery_status at PX4's logger interval (200 ms), every field as the simulator read it."""
    path = tmp_path / "battery.ulg"
    params = _params()
    assert params.set("SIM_BAT_DRAIN", 5.0)
    sim = bm.BatterySimulator(params)
    commander = cm.Commander(params)
    flight_log = FlightLog(path, params)
    out = ControlOutput(np.zeros(6))
    written: list[tuple[int, bm.BatteryStatus]] = []
    due = 0
    for i in range(2500):  # 10 s, armed from 2 s on (the battery is given the flag)
        frame = _frame(i)
        sim.update(frame.time_us, i >= 500)
        b = sim.status
        if b is not None and (not written or b is not written[-1][1]) and frame.time_us >= due:
            written.append((frame.time_us, b))
            due = frame.time_us + INTERVAL_US["battery_status"]
        flight_log.record(frame, _estimate(i, frame.time_us), out, None, commander, None, b)
    flight_log.close()
    log = ULog(str(path))
    data = log.get_dataset("battery_status").data
    assert list(data["timestamp"]) == [t for t, _ in written] and len(written) == pytest.approx(50, abs=1)
    readings = [b for _, b in written]
    for field in ("voltage_v", "current_a", "discharged_mah", "remaining", "scale"):
        np.testing.assert_array_equal(data[field], [F32(getattr(b, field)) for b in readings], err_msg=field)
    np.testing.assert_array_equal(data["temperature"], [F32(b.temperature_c) for b in readings])
    np.testing.assert_array_equal(data["time_remaining_s"], [F32(b.time_remaining_s) for b in readings])
    assert set(data["cell_count"]) == {4} and set(data["connected"]) == {1} and set(data["id"]) == {1}
    assert data["voltage_v"][0] == F32(16.2) and data["voltage_v"][-1] == F32(15.3)
    assert list(data["warning"]) == [b.warning for b in readings] and set(data["faults"]) == {0}


def test_sys_status_and_battery_status_carry_the_reading_as_px4_sends_them():
    _, sim = _battery()
    full = _run(sim, FRAME_US, 3.0, armed=False)[-1]
    status = cm.Commander(ParamStore(NAVIGATION_PARAMS)).status()
    sys_status = stream_message(mavlink.MAVLINK_MSG_ID_SYS_STATUS, status, FlightTelemetry(battery=full))
    assert (sys_status.voltage_battery, sys_status.current_battery, sys_status.battery_remaining) == (16200, -1, 100)
    battery_bit = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    assert sys_status.onboard_control_sensors_present & battery_bit
    assert sys_status.onboard_control_sensors_health & battery_bit
    unknown = stream_message(mavlink.MAVLINK_MSG_ID_SYS_STATUS, status, FlightTelemetry())
    assert (unknown.voltage_battery, unknown.battery_remaining) == (0xFFFF, -1)
    assert not unknown.onboard_control_sensors_present & battery_bit
    msg = battery_status(full)
    assert msg.voltages == [16200] + [0xFFFF] * 9 and msg.battery_remaining == 100
    assert (msg.id, msg.temperature, msg.current_battery, msg.time_remaining) == (0, 0x7FFF, -1, 0)
    assert msg.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_OK and battery_status(None) is None
    high = bm.BatteryStatus(0, 70.0, 0.5, 1.0, bm.WARNING_LOW, 16, True)
    high_msg = battery_status(high)
    assert high_msg.voltages[:3] == [0xFFFE, 70000 - 0xFFFE, 0xFFFF]
    assert high_msg.charge_state == mavlink.MAV_BATTERY_CHARGE_STATE_LOW


def test_mavsdk_reports_the_simulated_battery():
    """Real MAVSDK's telemetry.battery(): the pack voltage and the state of charge, as they change."""
    mavsdk = pytest.importorskip("mavsdk.asyncio")
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    params, sim = _battery()
    full = _run(sim, FRAME_US, 3.0, armed=False)[-1]
    drained = _run(sim, 3_004_000, 40.0, armed=True)[-1]
    holder = {"battery": full}
    instance = 162
    link = GroundLink(
        instance, cm.Commander(params), params, telemetry=lambda: FlightTelemetry(battery=holder["battery"])
    )

    async def scenario():
        config = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        async with mavsdk.Mavsdk(config) as mav:
            await mav.add_any_connection(f"udpin://127.0.0.1:{API_BASE_PORT + instance}")
            system = await mav.first_autopilot(timeout_s=10.0)
            assert system is not None
            telemetry = TelemetryAsync(system)
            await telemetry.set_rate_battery(5.0)
            first = await first_value(telemetry.subscribe_battery(), timeout_s=15.0)
            assert first.voltage_v == pytest.approx(16.2, abs=1e-3) and first.remaining_percent == pytest.approx(100)
            assert first.id == 0 and math.isnan(first.current_battery_a)
            holder["battery"] = drained
            low = await first_value(telemetry.subscribe_battery(), lambda b: b.voltage_v < 16.0, timeout_s=15.0)
            assert low.voltage_v == pytest.approx(15.3, abs=1e-3) and low.remaining_percent == pytest.approx(50)

    link.start()
    try:
        asyncio.run(asyncio.wait_for(scenario(), 60.0))
    finally:
        link.close()


# ---- the arm ---------------------------------------------------------------------------------------


def _arm_arrays(k: int, channels: int) -> list[DebugFloatArray]:
    """Arrays k of a made-up arm, exact in float32, as the simulator would send them."""
    t = 20_000 * (k + 1)
    arm = [0.125 * k, -0.25, 0.5, -0.0625, 0.75, 0.1, -0.2, 0.3, -0.4, 0.5, 0.0, 0.25, -0.5, 1.0]
    arm += [10.0 + i + k for i in range(len(CABLE_NAMES))] + [float(k % 4)]
    drives = []
    for i in range(hp.DRIVES_COUNT):
        drives += [0.5 * i + k / 8, 25.0 + i, float((k + i) % 3)]
    buses = []
    for c in range(channels):
        buses += [0.125 * (c + 1), float(k + c)]
    return [
        DebugFloatArray(t, hp.ARM_ARRAY_ID, hp.ARM_ARRAY_NAME, arm),
        DebugFloatArray(t, hp.DRIVES_ARRAY_ID, hp.DRIVES_ARRAY_NAME, drives + buses),
        DebugFloatArray(t, 9, "OTHER", [1.0, 2.0]),  # not ours: left out
    ]


def _assert_arm_topics(log: ULog, sent: list[DebugFloatArray], channels: int, offset_us: int = 0) -> None:
    """Every arm topic of ``log`` holds exactly the values of the arrays ``sent``."""
    arms = [a for a in sent if a.name == hp.ARM_ARRAY_NAME]
    drives = [a for a in sent if a.name == hp.DRIVES_ARRAY_NAME]
    joints = log.get_dataset("arm_joints").data
    assert list(joints["timestamp"]) == [a.time_us + offset_us for a in arms]
    for j, name in enumerate(pm.ARM_JOINTS.field_names()[1:]):
        np.testing.assert_array_equal(joints[name], [F32(a.data[j]) for a in arms], err_msg=name)
    tendons = log.get_dataset("arm_tendons").data
    for i in range(len(CABLE_NAMES)):
        np.testing.assert_array_equal(tendons[f"tension_n[{i}]"], [F32(a.data[hp.ARM_TENSIONS][i]) for a in arms])
    assert list(tendons["broken_mask"]) == [int(a.data[hp.ARM_BROKEN]) for a in arms]
    if not drives:
        assert "arm_drives" not in {d.name for d in log.data_list}
        return
    dd = log.get_dataset("arm_drives").data
    assert list(dd["timestamp"]) == [a.time_us + offset_us for a in drives]
    for i, role in enumerate(ROLES):
        np.testing.assert_array_equal(dd[f"{role}_current_a"], [F32(a.data[3 * i]) for a in drives])
        np.testing.assert_array_equal(dd[f"{role}_temperature_c"], [F32(a.data[3 * i + 1]) for a in drives])
        assert list(dd[f"{role}_alarm_word"]) == [int(a.data[3 * i + 2]) for a in drives]
    buses = sorted((d for d in log.data_list if d.name == "can_bus"), key=lambda d: d.multi_id)
    assert [d.multi_id for d in buses] == list(range(channels))
    for c, bus in enumerate(buses):
        first = hp.DRIVES_CAN_FIRST + 2 * c
        np.testing.assert_array_equal(bus.data["load_fraction"], [F32(a.data[first]) for a in drives])
        assert list(bus.data["error_frames"]) == [int(a.data[first + 1]) for a in drives]


@pytest.mark.parametrize("channels", [1, 2])
def test_arm_log_file_holds_every_array(tmp_path, channels):
    path = tmp_path / "arm.ulg"
    log_file = ArmLogFile(path)
    sent = []
    for k in range(60):
        arrays = _arm_arrays(k, channels)
        log_file.write(arrays)
        sent += arrays
    log_file.close()
    log_file.close()  # idempotent
    log = ULog(str(path))
    assert not log.file_corruption
    _assert_arm_topics(log, sent, channels)


def test_the_flight_log_writes_the_arm_telemetry_it_is_given(tmp_path):
    """Through FlightLog.record, as the app hands over what the HIL client received."""
    path = tmp_path / "flight.ulg"
    params = _params()
    flight_log = FlightLog(path, params)
    commander = cm.Commander(params)
    out = ControlOutput(np.zeros(6))
    sent = []
    for i in range(500):
        frame = _frame(i)
        arrays = _arm_arrays(i // 5, 1) if i % 5 == 4 else []
        sent += arrays
        flight_log.record(frame, _estimate(i, frame.time_us), out, None, commander, None, None, arrays)
    flight_log.close()
    log = ULog(str(path))
    _assert_arm_topics(log, sent, 1)


# ---- sessions ----------------------------------------------------------------------------------------


def test_a_session_with_another_flight_stack_writes_arm_ulg(vehicle, tmp_path):
    """An external flight stack (a scripted PX4-like peer, which ignores the arm telemetry as PX4
    does) with the CAN rig: the session writes arm.ulg itself, names it in summary.json, and each
    value there is what the peer received on the wire (pymavlink's reading), at 50 Hz."""
    from atdm_sitl.mavlink.hil_protocol import port_for_instance
    from atdm_sitl.sim.session import Session
    from tests.support.cli_runs import external_run

    instance = 164
    out = tmp_path / "run"
    options = external_run(out, instance, 2.0, lockstep_cpu="none", can=True)
    peer = ScriptedPeer(port_for_instance(instance), lambda i, m: REPLY, connect_timeout_s=30.0)
    peer.start()
    try:
        with Session(options, vehicle) as session:
            summary = session.run()
    finally:
        peer.stop()
        peer.join(10.0)
    assert peer.error is None, peer.error
    assert summary.ended_by == "duration" and summary.arm_log == "arm.ulg"
    assert json.loads((out / "summary.json").read_text())["arm_log"] == "arm.ulg"
    received = [DebugFloatArray(m.time_usec, m.array_id, m.name, list(m.data)) for m in peer.log.arm]
    assert len(received) >= 2 * 90  # 2 s at 50 Hz, both arrays
    log = ULog(str(out / "arm.ulg"))
    assert not log.file_corruption
    joints = log.get_dataset("arm_joints").data
    assert (np.diff(joints["timestamp"].astype(np.int64)) == hp.ARM_TELEMETRY_INTERVAL_US).all()
    rows = len(joints["timestamp"]) + len(log.get_dataset("arm_drives").data["timestamp"])
    assert summary.messages_out["DEBUG_FLOAT_ARRAY"] == rows >= len(received)  # the log has every one sent
    seen = [a.time_us for a in received]
    trimmed = ULog(str(out / "arm.ulg"))
    for d in trimmed.data_list:  # the rows of what the peer read before it stopped
        keep = np.isin(d.data["timestamp"], seen)
        d.data = {k: v[keep] for k, v in d.data.items()}
    channels = len([d for d in log.data_list if d.name == "can_bus"])
    assert channels >= 1
    _assert_arm_topics(trimmed, received, channels)
    dd = log.get_dataset("arm_drives").data
    assert (dd["elbow_temperature_c"] > 0).all() and all(
        (d.data["load_fraction"] >= 0).all() and (d.data["load_fraction"] < 1).all()
        for d in log.data_list
        if d.name == "can_bus"
    )
    assert peer.log.arm[0].name == hp.ARM_ARRAY_NAME and max(joints["th1_rad"]) < 3.2


def test_a_run_can_session_leaves_the_arm_and_the_battery_in_flight_ulg(tmp_path):
    """``atdm-sitl run --can`` with the embedded autopilot: flight.ulg holds battery_status and the
    four arm topics (ulog_info lists them), no arm.ulg is written, and the values are the real rig's."""
    out = tmp_path / "run"
    with leased_instance() as instance:
        proc = subprocess.run(
            CLI + run_args("embedded", instance, 4, out, "--can"), capture_output=True, text=True, timeout=300
        )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["flight_log"] == "flight.ulg" and summary["arm_log"] is None
    assert not (out / "arm.ulg").exists()
    log = ULog(str(out / "flight.ulg"))
    assert not log.file_corruption
    names = {d.name for d in log.data_list}
    assert {"battery_status", "arm_joints", "arm_tendons", "arm_drives", "can_bus"} <= names, sorted(names)
    bat = log.get_dataset("battery_status").data
    assert (bat["voltage_v"] == F32(16.2)).all() and (bat["remaining"] == F32(1.0)).all()  # on the ground
    assert (np.diff(bat["timestamp"].astype(np.int64)) >= INTERVAL_US["battery_status"]).all()
    joints = log.get_dataset("arm_joints").data
    assert len(joints["timestamp"]) >= 0.9 * (joints["timestamp"][-1] - joints["timestamp"][0]) / 20_000
    assert (np.diff(joints["timestamp"].astype(np.int64)) == hp.ARM_TELEMETRY_INTERVAL_US).all()
    for i in range(1, 5):
        assert np.isfinite(joints[f"th{i}_rad"]).all() and np.isfinite(joints[f"th{i}_target_rad"]).all()
    assert np.isfinite(log.get_dataset("arm_tendons").data["tension_n[0]"]).all()
    assert (log.get_dataset("arm_drives").data["wrist_roll_temperature_c"] > 0).all()
    loads = log.get_dataset("can_bus").data["load_fraction"]
    assert ((loads >= 0) & (loads < 1)).all()
    info = subprocess.run(
        [str(Path(sys.executable).with_name("ulog_info")), str(out / "flight.ulg")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert info.returncode == 0 and "arm_joints (0," in info.stdout and "battery_status (0," in info.stdout, (
        info.stdout + info.stderr
    )


@pytest.mark.parametrize("keep", [True, False])
def test_the_hil_client_keeps_the_arm_telemetry_only_for_a_log(keep):
    """The autopilot's end of the link: the arrays that came with a read are handed over once by
    drain_arm; an app without a flight log drops them unread (CRC-checked and counted)."""
    with socket.create_server(("127.0.0.1", 0)) as server:
        client = HilClient(165, port=server.getsockname()[1], arm_telemetry=keep)
        try:
            assert client.connect(deadline_s=float("inf"))
            peer, _ = server.accept()
            with peer:
                sim = MavCodec(1, 200)
                arrays = _arm_arrays(3, 1)[:2]
                sensor = HilSensor(20_000, np.array([0.0, 0.0, -9.8]), np.zeros(3))
                peer.sendall(sim.encode_value(sensor) + b"".join(sim.encode_value(a) for a in arrays))
                frames = []
                for _ in range(50):
                    frames += client.receive(0.1)
                    if frames and (client.arm_arrays or not keep):
                        break
                assert [f.time_us for f in frames] == [20_000]
                got = client.drain_arm()
                assert client.drain_arm() == []
                if keep:
                    assert [(a.time_us, a.array_id, a.name) for a in got] == [
                        (a.time_us, a.array_id, a.name) for a in arrays
                    ]
                    np.testing.assert_array_equal(got[0].data[: len(arrays[0].data)], [F32(v) for v in arrays[0].data])
                else:
                    assert got == []
        finally:
            client.close()
