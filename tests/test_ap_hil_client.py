"""The autopilot's HIL client and the app loop over real loopback TCP against the simulator's real
HilServer transport: handshake, decoding, one reply per HIL_SENSOR, arming flags, reconnects."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from support.ap_follower import GOOD, ORIGIN

from atdm_sitl.autopilot.app import AutopilotApp
from atdm_sitl.autopilot.commands import CMD_COMPONENT_ARM_DISARM, CMD_DO_SET_ACTUATOR, RESULT_ACCEPTED, CommandRequest
from atdm_sitl.autopilot.hil_client import HilClient
from atdm_sitl.autopilot.interfaces import AUX_FIRST_CHANNEL, MOTOR_COUNT, ControlOutput, EstimatorOutput
from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.mavlink.hil_protocol import CONTROL_CHANNELS, FIELDS_ACCEL, FIELDS_BARO, FIELDS_GYRO, FIELDS_MAG
from atdm_sitl.mavlink.hil_server import HilServer
from atdm_sitl.sim.hil_frames import hil_gps, hil_sensor


def pump(server: HilServer, codec: MavCodec, timeout_s: float = 2.0, want: str | None = None):
    """Messages from the client until one of type ``want`` (or the timeout)."""
    got = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        got += codec.decode(server.receive(0.05))
        if want is None or any(m.get_type() == want for m in got):
            break
    return got


@pytest.fixture()
def server():
    with HilServer(0) as s:
        yield s


def test_handshake_decoding_and_replies(server):
    sim = MavCodec(1, 51)
    client = HilClient(0, port=server.port)
    assert client.connect(time.monotonic() + 2.0)
    assert server.accept(2.0)
    hello = pump(server, sim, want="COMMAND_LONG")
    assert [m.get_type() for m in hello] == ["HEARTBEAT", "COMMAND_LONG"]
    assert hello[1].command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert (hello[1].param1, hello[1].param2) == (115.0, 5000.0)

    all_fields = FIELDS_ACCEL | FIELDS_GYRO | FIELDS_MAG | FIELDS_BARO
    server.send(
        sim.encode(hil_sensor(4000, all_fields))
        + sim.encode(hil_gps(4000))
        + sim.encode(hil_sensor(8000, FIELDS_ACCEL | FIELDS_GYRO | 512)),
        1.0,
    )
    frames = []
    end = time.monotonic() + 2.0
    while len(frames) < 2 and time.monotonic() < end:
        frames += client.receive(0.1)
    first, second = frames
    assert first.time_us == 4000 and first.accel_frd_m_s2 == pytest.approx([0.1, -0.2, -9.8])
    assert first.mag_frd_gauss == pytest.approx([0.21, 0.02, 0.43])
    assert first.baro_pressure_hpa == pytest.approx(955.5) and first.baro_temperature_c == pytest.approx(21.5)
    assert first.gps is not None and first.gps.eph_m == pytest.approx(1.5) and first.gps.epv_m == pytest.approx(2.5)
    assert first.gps.velocity_ned_m_s == pytest.approx([1.0, -0.5, 0.1])
    assert first.gps.lat_deg == pytest.approx(ORIGIN.lat_deg, abs=1e-7)
    # Only 512 of the baro group set: the baro is ignored (PX4 needs the whole group); no mag, no GPS.
    assert second.baro_pressure_hpa is None and second.mag_frd_gauss is None and second.gps is None

    motors = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    aux = np.array([0.5, -0.5, 0, 0, 1.0, 0])
    assert client.reply(4000, ControlOutput(motors, aux), armed=True)
    assert client.reply(8000, ControlOutput(motors, aux), armed=False)
    replies = [m for m in pump(server, sim, want=None, timeout_s=1.0) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    while len(replies) < 2:
        replies += [m for m in pump(server, sim, timeout_s=1.0) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    armed, disarmed = replies
    assert armed.time_usec == 4000 and armed.mode == 129 and armed.flags & 1
    assert list(armed.controls[:6]) == pytest.approx(motors) and list(armed.controls[6:12]) == pytest.approx(aux)
    assert disarmed.time_usec == 8000 and disarmed.mode == 1 and not any(disarmed.controls)

    server.disconnect()
    end = time.monotonic() + 2.0
    while client.connected and time.monotonic() < end:
        client.receive(0.1)
    assert not client.connected
    assert client.connect(time.monotonic() + 2.0) and server.accept(2.0)
    client.close()


def test_connect_retries_until_the_simulator_listens_and_respects_its_deadline():
    probe = HilServer(0)
    port = probe.port
    probe.close()  # nobody listens on `port` now
    client = HilClient(0, port=port, retry_interval_s=0.05)
    t0 = time.monotonic()
    assert not client.connect(t0 + 0.3)
    assert time.monotonic() - t0 < 2.0
    result = {}

    def later():
        time.sleep(0.3)
        result["server"] = HilServer(port)

    t = threading.Thread(target=later)
    t.start()
    assert client.connect(time.monotonic() + 5.0)
    t.join()
    result["server"].close()
    client.close()


class StillEstimator:
    """Lowest-seam stand-in: a converged estimate of a vehicle at rest at the origin."""

    def __init__(self, vehicle, params) -> None:
        self.updates = 0

    def update(self, frame, *, defer_filter: bool = False) -> EstimatorOutput:
        self.updates += 1
        return EstimatorOutput(
            frame.time_us,
            np.zeros(3),
            np.zeros(3),
            np.array([1.0, 0, 0, 0]),
            np.zeros(3),
            np.zeros(3),
            ORIGIN,
            GOOD,
            True,
        )

    def complete(self) -> None:
        pass


class LoggingEstimator(StillEstimator):
    """StillEstimator that logs the app's calls, in order, into the shared ``log``."""

    log: list = []

    def update(self, frame, *, defer_filter: bool = False) -> EstimatorOutput:
        self.log.append(("update", frame.time_us, defer_filter))
        return super().update(frame)

    def complete(self) -> None:
        self.log.append(("complete",))


def test_app_replies_before_the_fusion_step_and_the_commander_which_run_after_it(vehicle, monkeypatch):
    """step() is the reply's path only; after_reply() runs the deferred fusion step and then the
    commander on that frame's estimate; a step() that finds them still pending runs them first."""
    from atdm_sitl.autopilot.interfaces import SensorFrame

    log = LoggingEstimator.log = []
    app = AutopilotApp(vehicle, instance=42, estimator_factory=LoggingEstimator, controller_factory=ConstantController)
    real_step = app.commander.step
    monkeypatch.setattr(app.commander, "step", lambda est: log.append(("commander", est.time_us)) or real_step(est))
    frame = lambda t: SensorFrame(t, np.array([0.0, 0.0, -9.81]), np.zeros(3))

    out, armed = app.step(frame(4000))
    assert not armed and not out.motors.any()  # nothing commanded yet: disarmed, zeros
    assert log == [("update", 4000, True)]
    app.after_reply()
    app.after_reply()  # nothing left: no second commander step
    assert log[1:] == [("complete",), ("commander", 4000)]
    app.step(frame(8000))
    app.step(frame(12000))  # no after_reply() in between: the 8 ms frame's work runs first
    assert log[3:] == [("update", 8000, True), ("complete",), ("commander", 8000), ("update", 12000, True)]


class ConstantController:
    def __init__(self, vehicle, params) -> None:
        self.resets = 0

    def update(self, est, setpoint, dt_s) -> ControlOutput:
        self.update_position(est, setpoint, dt_s)
        return self.update_attitude(est, dt_s)

    def update_position(self, est, setpoint, dt_s) -> None:
        pass

    def update_attitude(self, est, dt_s) -> ControlOutput:
        return ControlOutput(np.full(6, 0.3))

    def reset(self) -> None:
        self.resets += 1


class LoggingController(ConstantController):
    """ConstantController that logs the app's calls, in order, into the shared ``log``."""

    log: list = []

    def update(self, est, setpoint, dt_s) -> ControlOutput:
        self.log.append(("update", est.time_us))
        return ControlOutput(np.full(6, 0.3))

    def update_position(self, est, setpoint, dt_s) -> None:
        self.log.append(("position", est.time_us, round(dt_s * 1e6)))

    def update_attitude(self, est, dt_s) -> ControlOutput:
        if self.log[-1:] != [("update", est.time_us)]:
            self.log.append(("attitude", est.time_us))
        return super().update_attitude(est, dt_s)

    def reset(self) -> None:
        self.log.append(("reset",))


def test_app_runs_the_attitude_loops_before_the_reply_and_the_position_loops_after_it(vehicle, monkeypatch):
    """Armed: the first frame after the arming's reset runs the whole cascade before its reply; from
    the next frame on the reply waits only for update_attitude, and update_position runs after the
    reply with the commander's new setpoint and that frame's dt. Disarmed: neither."""
    from atdm_sitl.autopilot.interfaces import SensorFrame

    log = LoggingController.log = []
    app = AutopilotApp(vehicle, instance=43, estimator_factory=StillEstimator, controller_factory=LoggingController)
    real_step = app.commander.step
    monkeypatch.setattr(app.commander, "step", lambda est: log.append(("commander", est.time_us)) or real_step(est))
    frame = lambda t: SensorFrame(t, np.array([0.0, 0.0, -9.81]), np.zeros(3))
    assert app.params.set("LNDMC_TRIG_TIME", 0.1)
    for t in range(4000, 4000 * 11, 4000):  # disarmed: 40 ms at rest, so the commander may arm
        app.step(frame(t))
        app.after_reply()
    assert all(entry[0] == "commander" for entry in log)
    log.clear()
    assert app.commander.handle_command(CommandRequest(CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)).result == RESULT_ACCEPTED
    for t in (44000, 48000, 56000):  # a dropped frame at 52 ms: the position loop gets its 8 ms
        out, armed = app.step(frame(t))
        assert armed and out.motors[0] == pytest.approx(0.3)
        log.append(("reply", t))
        app.after_reply()
    assert log == [
        ("reset",),
        ("update", 44000),
        ("reply", 44000),
        ("commander", 44000),
        ("attitude", 48000),
        ("reply", 48000),
        ("commander", 48000),
        ("position", 48000, 4000),
        ("attitude", 56000),
        ("reply", 56000),
        ("commander", 56000),
        ("position", 56000, 8000),
    ]


def test_app_replies_once_per_sensor_with_its_time_and_restarts_on_clock_reset(server, vehicle):
    app = AutopilotApp(vehicle, instance=40, estimator_factory=StillEstimator, controller_factory=ConstantController)
    # The commander arms only after LNDMC_TRIG_TIME / 3 at rest; at its minimum (0.1 s) the 40 ms of
    # sensor frames it has surely seen before the arm command below are enough (it steps on a frame
    # after the reply to it, so the last frame's step may still be running when the command comes).
    assert app.params.set("LNDMC_TRIG_TIME", 0.1)
    app.hil = HilClient(40, port=server.port)
    stop = threading.Event()
    runner = threading.Thread(target=app.run, args=(stop,), daemon=True)
    runner.start()
    sim = MavCodec(41, 51)
    try:
        assert server.accept(5.0)
        pump(server, sim, want="COMMAND_LONG")
        times = list(range(4000, 4000 * 41, 4000))
        replies = []
        for i, t in enumerate(times):
            if i == 12:
                assert (
                    app.commander.handle_command(CommandRequest(CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)).result
                    == RESULT_ACCEPTED
                )
                app.commander.handle_command(
                    CommandRequest(CMD_DO_SET_ACTUATOR, 0.25, math.nan, math.nan, math.nan, math.nan, math.nan, 0.0)
                )
            server.send(sim.encode(hil_sensor(t, FIELDS_ACCEL | FIELDS_GYRO)), 1.0)
            got = [
                m for m in pump(server, sim, want="HIL_ACTUATOR_CONTROLS") if m.get_type() == "HIL_ACTUATOR_CONTROLS"
            ]
            assert len(got) == 1  # exactly one reply per sensor frame (lockstep)
            replies.append(got[0])
        assert [r.time_usec for r in replies] == times
        # Arming acts at once: the reply to the first frame after the command is armed.
        assert all(r.mode == 1 for r in replies[:12]) and all(r.mode == 129 for r in replies[12:])
        assert replies[-1].controls[0] == pytest.approx(0.3) and replies[-1].controls[6] == pytest.approx(0.25)
        # A new plant starts its clock again: the flight core restarts (disarmed, fresh estimator).
        server.send(sim.encode(hil_sensor(4000, FIELDS_ACCEL | FIELDS_GYRO)), 1.0)
        got = [m for m in pump(server, sim, want="HIL_ACTUATOR_CONTROLS") if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        assert got[0].time_usec == 4000 and got[0].mode == 1
        assert app.stats().clock_restarts == 1 and not app.commander.armed
    finally:
        stop.set()
        runner.join(timeout=5)
    assert not runner.is_alive()


def test_ground_truth_skipped_split_frames_and_batched_replies(server):
    """HIL_STATE_QUATERNION is dropped by id (counted, never a frame); a burst split mid-frame
    across two reads (pymavlink's path for the rest) still gives each HIL_SENSOR its GPS; a second
    IMU (id 1) is not the clock; replies queued for one read go out together."""
    from atdm_sitl.plant.state import VehicleTruth
    from atdm_sitl.sensors.geodetic import Geodetic
    from atdm_sitl.sim.hil_convert import hil_state_quaternion

    sim = MavCodec(1, 51)
    client = HilClient(0, port=server.port)
    assert client.connect(time.monotonic() + 2.0) and server.accept(2.0)
    pump(server, sim, want="COMMAND_LONG")
    truth = VehicleTruth(
        time_us=4000,
        position_ned_m=np.zeros(3),
        velocity_ned_m_s=np.zeros(3),
        acceleration_ned_m_s2=np.zeros(3),
        quat_ned_frd=np.array([1.0, 0, 0, 0]),
        angular_velocity_frd_rad_s=np.zeros(3),
        specific_force_frd_m_s2=np.zeros(3),
        on_ground=True,
    )
    gt = sim.encode_value(hil_state_quaternion(truth, Geodetic(47.4, 8.5, 488.0)))
    imu1 = hil_sensor(4000, FIELDS_ACCEL | FIELDS_GYRO)
    imu1.id = 1
    fields = FIELDS_ACCEL | FIELDS_GYRO
    head = gt + sim.encode(hil_sensor(4000, fields)) + sim.encode(hil_gps(4000)) + sim.encode(imu1) + gt
    burst = head + sim.encode(hil_sensor(8000, fields)) + sim.encode(hil_gps(8000))
    cut = len(head) + 20  # inside the second HIL_SENSOR: the second read starts with a partial frame
    frames = []
    for part in (burst[:cut], burst[cut:]):
        server.send(part, 1.0)
        end = time.monotonic() + 2.0
        got = []
        while not got and time.monotonic() < end:
            got = client.receive(0.1)
        frames += got
        for f in got:
            assert client.queue_reply(f.time_us, None, armed=False)
        assert client.flush()
    assert [f.time_us for f in frames] == [4000, 8000]
    assert frames[0].gps is not None and frames[0].gps.time_us == 4000
    assert frames[1].gps is not None and frames[1].gps.time_us == 8000  # via pymavlink's path
    assert client._codec.stats.by_type_in["HIL_STATE_QUATERNION"] == 2
    assert client.replies_out == 2
    replies = []
    end = time.monotonic() + 2.0
    while len(replies) < 2 and time.monotonic() < end:
        replies += [m for m in pump(server, sim, timeout_s=0.2) if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert [r.time_usec for r in replies] == [4000, 8000]
    client.close()


def _reference_actuator_controls(time_us: int, control: ControlOutput | None, armed: bool):
    """HIL_ACTUATOR_CONTROLS as the pymavlink message the client once built: min/max/isfinite."""
    controls = [0.0] * CONTROL_CHANNELS
    if armed and control is not None:
        for i, v in enumerate(np.asarray(control.motors, dtype=float).tolist()[:MOTOR_COUNT]):
            controls[i] = min(1.0, max(0.0, v)) if math.isfinite(v) else 0.0
        for i, v in enumerate(np.asarray(control.aux, dtype=float).tolist()[: CONTROL_CHANNELS - AUX_FIRST_CHANNEL]):
            controls[AUX_FIRST_CHANNEL + i] = min(1.0, max(-1.0, v)) if math.isfinite(v) else 0.0
    return mavlink.MAVLink_hil_actuator_controls_message(
        time_usec=int(time_us), controls=controls, mode=1 | (128 if armed else 0), flags=1
    )


def test_reply_values_clip_as_the_pymavlink_message_does():
    """The per-tick HIL_ACTUATOR_CONTROLS (actuator_controls, comparisons only) equals the reference
    message's (min/max/isfinite) for motors and aux with NaN, +-inf, out-of-range values and -0.0
    (its sign too: it is a different float32 on the wire), short and long vectors, arrays and
    sequences, armed and disarmed; and its frame is the reference's, byte for byte."""
    from atdm_sitl.autopilot import hil_client as hc

    specials = [0.0, -0.0, 0.5, 1.0, 1.5, -0.5, -1.0, -1.5, 2.0, -2.0, 1e-300, math.nan, math.inf, -math.inf]
    rng = np.random.default_rng(5)
    ours, ref = MavCodec(1, 1), MavCodec(1, 1)
    for _ in range(2000):
        motors = rng.choice(specials, size=rng.integers(0, 8))
        aux = rng.choice(specials, size=rng.integers(0, 12))
        for control in (ControlOutput(motors, aux), ControlOutput(list(motors), tuple(aux)), None):
            for armed in (True, False):
                value = hc.actuator_controls(42, control, armed)
                msg = _reference_actuator_controls(42, control, armed)
                assert (value.time_us, value.flags, value.mode) == (msg.time_usec, msg.flags, msg.mode)
                assert value.armed == armed and value.lockstep
                got, want = list(value.controls), list(msg.controls)
                assert len(got) == len(want) == CONTROL_CHANNELS
                assert all(g == w and math.copysign(1.0, g) == math.copysign(1.0, w) for g, w in zip(got, want)), (
                    motors,
                    aux,
                    armed,
                    got,
                    want,
                )
                assert ours.encode_value(value) == ref.encode(msg)
