"""The embedded autopilot's flight log, read back with pyulog: the PX4 topics with their PX4 field
names, the values that were logged (exactly), the intervals, every parameter, the STATUSTEXTs and
log records with their levels; then a flight of the real app over the real plant, and a whole
``atdm-sitl run`` session that leaves DIR/flight.ulg."""

from __future__ import annotations

import json
import logging
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog
from support.ap_harness import decode_frame
from support.cli_runs import CLI

from atdm_sitl.autopilot import commander as cm
from atdm_sitl.autopilot import commands as cmds
from atdm_sitl.autopilot import control, estimation
from atdm_sitl.autopilot.app import AutopilotApp
from atdm_sitl.autopilot.battery import BATTERY_PARAMS
from atdm_sitl.autopilot.flight_log import INTERVAL_US, NAV_STATE, RECORD_LOGGER, FlightLog, solution_status_flags
from atdm_sitl.autopilot.interfaces import (
    ControlOutput,
    EstimatorHealth,
    EstimatorOutput,
    GeoOrigin,
    GpsSample,
    SensorFrame,
    Setpoint,
)
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore
from atdm_sitl.autopilot.px4_modes import FlightMode
from atdm_sitl.plant.plant import Plant
from atdm_sitl.sensors.gps import GpsConfig
from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
from atdm_sitl.ulog import LogLevel
from atdm_sitl.ulog import px4_messages as pm

FRAME_US = 4_000
ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
#: The arm's topics: only when the simulator sends its arm telemetry (tests/test_ulog_arm_battery.py).
ARM = {f.name for f in pm.ARM_FORMATS}
#: The topics of a disarmed vehicle on the ground (the attitude and rate setpoints need it armed,
#: home_position a converged estimate, battery_status the app's battery simulator).
ALWAYS = (
    {f.name for f in pm.AUTOPILOT_FORMATS}
    - ARM
    - {
        "vehicle_attitude_setpoint",
        "vehicle_rates_setpoint",
        "home_position",
        "battery_status",
    }
)


def _params() -> ParamStore:
    return ParamStore((*NAVIGATION_PARAMS, *BATTERY_PARAMS, *estimation.PARAMS, *control.PARAMS))


def _frame(i: int) -> SensorFrame:
    """Frame i, with values exact in float32; mag every 2nd frame, baro every 5th, GPS every 25th."""
    t = FRAME_US * (i + 1)
    gps = None
    if i % 25 == 0:
        gps = GpsSample(t - 1_000, 47.3977 + i * 1e-7, 8.5456, 488.5, np.array([0.5, -0.25, 0.125]), 0.75, 1.5, 3, 12)
    return SensorFrame(
        t,
        np.array([0.25, -0.5, -9.75]) + i / 64,
        np.array([0.0625, -0.125, 0.25]) * (i % 8),
        np.array([0.25, 0.0, 0.5]) if i % 2 == 0 else None,
        1013.25 if i % 5 == 0 else None,
        21.5 if i % 5 == 0 else None,
        488.25 if i % 5 == 0 else None,
        gps,
    )


def _estimate(i: int, time_us: int) -> EstimatorOutput:
    origin = ORIGIN if i >= 100 else None
    ok = origin is not None
    health = EstimatorHealth(True, True, True, True, ok, True, ok, ok)
    return EstimatorOutput(
        time_us,
        np.array([0.125 * i, -0.25, -1.5]),
        np.array([0.5, 0.25, -0.125]),
        np.array([0.5, 0.5, 0.5, 0.5]),
        np.array([0.0, 0.125, -0.0625]),
        np.array([0.0, 0.0, 0.25]),
        origin,
        health,
        ok,
        "" if ok else "gps: no fix",
        True,
    )


def _dataset(log, name):
    return log.get_dataset(name).data


def _assert_monotonic(log) -> None:
    for d in log.data_list:
        t = d.data["timestamp"]
        assert (np.diff(t.astype(np.int64)) > 0).all(), d.name


def test_topics_values_intervals_parameters_and_messages(tmp_path, vehicle):
    params = _params()
    commander = cm.Commander(params)
    controller = control.Controller(vehicle, params)
    handlers = len(logging.getLogger(RECORD_LOGGER).handlers)
    path = tmp_path / "flight.ulg"
    flight_log = FlightLog(path, params, instance=6)
    assert len(logging.getLogger(RECORD_LOGGER).handlers) == handlers + 1
    tap = flight_log.tap(commander)
    assert tap.armed is False and tap.status().mode is FlightMode.HOLD  # the commander, seen through
    setpoint = Setpoint(0, np.array([1.0, math.nan, -2.5]), np.array([math.nan, 0.5, math.nan]), 0.75)
    aux = np.array([0.5, -0.25, 0.0, 1.0, -1.0, 0.0])
    motors = np.array([0.125, 0.25, 0.375, 0.5, 0.625, 0.75])
    n = 500  # 2 s
    for i in range(n):
        frame = _frame(i)
        est = _estimate(i, frame.time_us)
        if i == 200:
            params.set("MPC_XY_CRUISE", 7.5)
            refused = tap.handle_command(cmds.CommandRequest(cmds.CMD_COMPONENT_ARM_DISARM, 1.0, 0.0))
            assert refused.result == cmds.RESULT_TEMPORARILY_REJECTED and refused.text
            logging.getLogger(f"{RECORD_LOGGER}.test").warning("simulated warning %d", 7)
        flight_log.record(frame, est, ControlOutput(motors, aux), setpoint, commander, controller)
    flight_log.close()
    flight_log.close()  # idempotent
    assert len(logging.getLogger(RECORD_LOGGER).handlers) == handlers

    log = ULog(str(path))
    assert not log.file_corruption
    assert log.msg_info_dict["sys_name"] == "ATDM-SITL"
    names = {d.name for d in log.data_list}
    assert names == ALWAYS, sorted(names ^ ALWAYS)
    for fmt in pm.AUTOPILOT_FORMATS:
        if fmt.name in names:
            got = [f.field_name for f in log.get_dataset(fmt.name).field_data]
            assert got == fmt.field_names(), fmt.name
    _assert_monotonic(log)

    sc = _dataset(log, "sensor_combined")
    assert sc["timestamp"].tolist() == [FRAME_US * (i + 1) for i in range(n)]  # every frame
    for i in (0, 1, 123, n - 1):
        f = _frame(i)
        assert [sc[f"gyro_rad[{k}]"][i] for k in range(3)] == f.gyro_frd_rad_s.tolist()
        assert [sc[f"accelerometer_m_s2[{k}]"][i] for k in range(3)] == f.accel_frd_m_s2.astype(np.float32).tolist()
    assert sc["gyro_integral_dt"][1:].tolist() == [FRAME_US] * (n - 1)

    att = _dataset(log, "vehicle_attitude")
    assert set(np.diff(att["timestamp"].astype(np.int64)).tolist()) <= {48_000, 52_000}  # 50 ms on a 4 ms grid
    assert len(att["timestamp"]) == pytest.approx(n * FRAME_US / INTERVAL_US["vehicle_attitude"], abs=1)
    assert [att[f"q[{k}]"][0] for k in range(4)] == [0.5] * 4

    lpos = _dataset(log, "vehicle_local_position")
    assert len(lpos["timestamp"]) == pytest.approx(n * FRAME_US / INTERVAL_US["vehicle_local_position"], abs=1)
    for j, t in enumerate(lpos["timestamp"].tolist()):
        i = t // FRAME_US - 1
        est = _estimate(i, t)
        assert (lpos["x"][j], lpos["y"][j], lpos["z"][j]) == tuple(est.position_ned_m.tolist())
        assert (lpos["vx"][j], lpos["vz"][j], lpos["az"][j]) == (0.5, -0.125, 0.25)
        assert lpos["heading"][j] == np.float32(est.yaw_rad)
        assert bool(lpos["xy_valid"][j]) == (i >= 100) and lpos["z_valid"][j] == 1
        if i >= 100:
            assert (lpos["ref_lat"][j], lpos["ref_lon"][j]) == (ORIGIN.lat_deg, ORIGIN.lon_deg)
            assert lpos["ref_alt"][j] == np.float32(ORIGIN.alt_msl_m) and lpos["xy_global"][j] == 1
        else:
            assert math.isnan(lpos["ref_lat"][j]) and lpos["ref_timestamp"][j] == 0
    gpos = _dataset(log, "vehicle_global_position")
    assert gpos["timestamp"][0] >= 101 * FRAME_US  # only once the origin is set
    assert gpos["alt"][0] == np.float32(ORIGIN.alt_msl_m + 1.5) and gpos["lat_lon_valid"][0] == 1

    est_status = _dataset(log, "estimator_status")
    flags = est_status["solution_status_flags"].tolist()
    assert (
        flags[0] == solution_status_flags(_estimate(0, 0).health) and flags[-1] == 1 + 2 + 4 + 8 + 16 + 32 + 256 + 512
    )
    sp = _dataset(log, "vehicle_local_position_setpoint")
    assert sp["x"][0] == 1.0 and math.isnan(sp["y"][0]) and sp["vy"][0] == 0.5 and sp["yaw"][0] == 0.75
    am = _dataset(log, "actuator_motors")
    assert [am[f"control[{k}]"][0] for k in range(6)] == motors.tolist()
    assert all(math.isnan(am[f"control[{k}]"][0]) for k in range(6, 12))
    arm = _dataset(log, "atdm_arm_status")
    assert [arm[k][0] for k in ("th1_target", "th2_target", "th3_target", "th4_target", "gripper_target")] == [
        0.5,
        -0.25,
        0.0,
        1.0,
        -1.0,
    ]
    st = _dataset(log, "vehicle_status")
    assert st["arming_state"].tolist() == [1] * len(st["timestamp"])
    assert st["nav_state"][0] == NAV_STATE[FlightMode.HOLD] and st["system_id"][0] == 7 and st["hil_state"][0] == 1
    assert _dataset(log, "vehicle_land_detected")["landed"].tolist() == [1]  # once: it never changed

    air = _dataset(log, "vehicle_air_data")
    assert (air["baro_alt_meter"][0], air["baro_pressure_pa"][0], air["ambient_temperature"][0]) == (
        488.25,
        101325.0,
        21.5,
    )
    assert set(np.diff(air["timestamp"].astype(np.int64)).tolist()) == {200_000}
    mag = _dataset(log, "vehicle_magnetometer")
    assert [mag[f"magnetometer_ga[{k}]"][0] for k in range(3)] == [0.25, 0.0, 0.5]
    gps = _dataset(log, "vehicle_gps_position")
    assert gps["timestamp"].tolist() == [FRAME_US * (i + 1) for i in range(0, n, 25)]  # 10 Hz, each fix
    assert gps["timestamp_sample"][0] == FRAME_US - 1_000 and gps["latitude_deg"][1] == 47.3977 + 25e-7
    assert (gps["vel_n_m_s"][0], gps["eph"][0], gps["fix_type"][0], gps["satellites_used"][0]) == (0.5, 0.75, 3, 12)
    assert gps["vel_m_s"][0] == np.float32(math.hypot(0.5, -0.25))

    assert set(log.initial_parameters) == set(params.names())
    for name in params.names():
        value = log.initial_parameters[name]
        if params.spec(name).kind == "int":
            assert isinstance(value, int) and value == params.spec(name).default, name
        else:
            assert value == np.float32(params.spec(name).default), name
    assert log.get_default_parameters(0) == {}  # every value started at its default
    assert [(name, value) for _, name, value in log.changed_parameters] == [("MPC_XY_CRUISE", 7.5)]
    assert log.changed_parameters[0][0] == pytest.approx(201 * FRAME_US, abs=FRAME_US)

    texts = [(m.log_level_str(), m.timestamp, m.message) for m in log.logged_messages]
    level = LogLevel.from_mav_severity(refused.severity).name  # the STATUSTEXT the ground link would send
    assert (level, 200 * FRAME_US, refused.text) in texts
    assert ("WARNING", 200 * FRAME_US, "simulated warning 7") in texts


def test_a_new_simulator_clock_keeps_every_topic_increasing(tmp_path, vehicle):
    params = _params()
    commander = cm.Commander(params)
    path = tmp_path / "restart.ulg"
    flight_log = FlightLog(path, params)
    out = ControlOutput(np.zeros(6))
    for _run in range(2):  # the second run starts the clock again at 4 ms
        for i in range(150):
            frame = _frame(i)
            flight_log.record(frame, _estimate(i, frame.time_us), out, None, commander, None)
    flight_log.close()
    log = ULog(str(path))
    _assert_monotonic(log)
    t = _dataset(log, "sensor_combined")["timestamp"].astype(np.int64)
    assert len(t) == 300 and t[150] - t[149] == FRAME_US  # resumes one frame period later
    assert "vehicle_local_position_setpoint" not in {d.name for d in log.data_list}  # no setpoint given


def _sample_run(app, plant, sensors, steps_per_tick: int, seconds: float) -> None:
    for _ in range(int(round(seconds / (FRAME_US * 1e-6)))):
        frame = decode_frame(sensors.sample(plant.truth()))
        out, armed = app.step(frame)
        app.after_reply()  # the order of AutopilotApp.run: the reply, then the rest
        plant.set_rotor_commands(out.motors if armed else np.zeros(6))
        plant.step(steps_per_tick)


def test_the_app_logs_a_take_off_over_the_real_plant(tmp_path, vehicle):
    """AutopilotApp with --ulog, flying the MuJoCo plant through the real sensor models in one
    process: arming and take-off show in vehicle_status, the attitude and rate setpoints appear
    while armed, and the ground link's "Armed" STATUSTEXT is in the log."""
    path = tmp_path / "app.ulg"
    app = AutopilotApp(vehicle, 62, ulog_path=path)
    try:
        assert app.params.set("EKF2_REQ_GPS_H", 2.0)
        plant = Plant(vehicle, "atdm")
        gps = GpsConfig(eph_initial_m=0.8, epv_initial_m=1.2)
        sensors = SensorSuite(SensorsConfig(gps=gps), vehicle.environment, np.random.default_rng(4))
        steps = round(sensors.tick_us * 1e-6 / plant.physics_dt_s)
        plant.step(steps)
        _sample_run(app, plant, sensors, steps, 7.0)
        arm = app.commander.handle_command(cmds.CommandRequest(cmds.CMD_COMPONENT_ARM_DISARM, 1.0, 0.0))
        assert arm.result == cmds.RESULT_ACCEPTED, arm.text
        assert app.commander.handle_command(cmds.CommandRequest(cmds.CMD_NAV_TAKEOFF)).result == cmds.RESULT_ACCEPTED
        app.link.tick(time.monotonic())  # the ground link sends (and so logs) the "Armed" STATUSTEXT
        _sample_run(app, plant, sensors, steps, 2.0)
    finally:
        app.link.close()
        app.flight_log.close()
    log = ULog(str(path))
    assert not log.file_corruption
    names = {d.name for d in log.data_list}
    assert names == {f.name for f in pm.AUTOPILOT_FORMATS} - ARM, sorted(names)
    _assert_monotonic(log)
    st = _dataset(log, "vehicle_status")
    armed_at = int(st["timestamp"][list(st["arming_state"]).index(2)])
    assert 7.0e6 <= armed_at <= 7.02e6 and st["armed_time"][-1] == armed_at
    assert NAV_STATE[FlightMode.TAKEOFF] in st["nav_state"].tolist()
    att_sp = _dataset(log, "vehicle_attitude_setpoint")
    assert att_sp["timestamp"][0] >= armed_at and (att_sp["thrust_body[2]"][-10:] < -0.2).all()
    assert len(_dataset(log, "vehicle_rates_setpoint")["timestamp"]) == pytest.approx(2.0 / 0.02, abs=2)
    lpos = _dataset(log, "vehicle_local_position")
    assert lpos["z"][-1] < lpos["z"][0] - 0.5  # climbing
    assert lpos["xy_valid"][-1] == 1 and lpos["ref_lat"][-1] == pytest.approx(
        vehicle.environment.home_lat_deg, abs=1e-4
    )
    motors = _dataset(log, "actuator_motors")
    assert motors["control[0]"][-1] > 0.3
    texts = [(m.log_level_str(), m.message) for m in log.logged_messages]
    assert ("INFO", "Armed") in texts, texts


def test_a_session_writes_flight_ulg(tmp_path):
    """``atdm-sitl run`` (the embedded autopilot as its own process) leaves DIR/flight.ulg, which
    pyulog and its ulog_info tool read: the topics of a vehicle on the ground, every parameter, and
    timestamps that increase in every topic."""
    out = tmp_path / "run"
    proc = subprocess.run(
        CLI + ["run", "--speed", "max", "--instance", "63", "--duration", "5", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr
    path = out / "flight.ulg"
    assert json.loads((out / "summary.json").read_text())["flight_log"] == "flight.ulg"
    # Instance 63's API port 14603 is instance 53's ground-station port: said on stderr and in run.log.
    warning = "instance 63: the embedded autopilot's MAVLink API port 14603 is instance 53's ground-station port"
    assert warning in proc.stderr and warning in (out / "run.log").read_text()
    log = ULog(str(path))
    assert not log.file_corruption
    names = {d.name for d in log.data_list}
    assert ALWAYS - {"vehicle_global_position"} <= names, sorted(ALWAYS - names)
    # The simulator's arm telemetry (no CAN rig here: no drives, no buses) and the battery.
    assert {"battery_status", "arm_joints", "arm_tendons"} <= names and not {"arm_drives", "can_bus"} & names
    _assert_monotonic(log)
    sc = _dataset(log, "sensor_combined")["timestamp"]
    assert sc[-1] >= 4.9e6 and len(sc) >= 0.95 * sc[-1] / FRAME_US  # every frame of the session
    assert set(log.initial_parameters) == set(_params().names())
    assert any(m.message.startswith("connected to the simulator") for m in log.logged_messages)
    info = subprocess.run(
        [str(Path(sys.executable).with_name("ulog_info")), str(path)], capture_output=True, text=True, timeout=60
    )
    assert info.returncode == 0 and "vehicle_local_position (0, 91)" in info.stdout, info.stdout + info.stderr


def test_a_file_that_can_no_longer_be_written_ends_the_log_not_the_flight(tmp_path):
    """The file-size limit (RLIMIT_FSIZE, in a child process) makes a write fail in flight, as a
    full disk would: record() goes on without raising, and what was written still reads."""
    path = tmp_path / "limited.ulg"
    script = f"""
import resource, signal, sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
import numpy as np
from test_ulog_flight_log import _estimate, _frame, _params
from atdm_sitl.autopilot import commander as cm
from atdm_sitl.autopilot import commands as cmds
from atdm_sitl.autopilot.flight_log import FlightLog
from atdm_sitl.autopilot.interfaces import ControlOutput
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails (EFBIG) instead
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
params = _params()
commander = cm.Commander(params)
flight_log = FlightLog({str(path)!r}, params)
out = ControlOutput(np.zeros(6))
for i in range(6000):  # 24 s: well past 200 kB
    frame = _frame(i)
    flight_log.record(frame, _estimate(i, frame.time_us), out, None, commander, None)
flight_log.close()
print("flew on")
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "flew on" in proc.stdout, proc.stderr
    assert "flight log stopped" in proc.stderr
    log = ULog(str(path))
    t = _dataset(log, "sensor_combined")["timestamp"]
    assert 1_000 < len(t) < 6_000 and (np.diff(t.astype(np.int64)) == FRAME_US).all()
