"""A whole recorded session with the CAN rig: ``atdm-sitl run --can --record``'s Session, the embedded
autopilot in its own process, armed over MAVLink like a ground station would. The .rrd passes
``rerun rrd verify`` and, read back, holds every panel's data: drive currents, temperatures and alarm
words, bus load, the flight stack's arm targets, its estimate (from the onboard stream on
14030+N) next to the truth, its setpoints, and the events an observer logs (a fault monitor's)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from atdm_sitl.autopilot.ground_link import API_BASE_PORT
from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.recording import blueprint as bp
from atdm_sitl.recording.recorder import RecordTarget
from atdm_sitl.sim.options import RunOptions
from atdm_sitl.sim.session import Session, SessionObserver

INSTANCE = 38
DURATION_S = 30.0
#: Paced, so the wall-clock onboard stream has time to say something in every run (PX4 does the same).
SPEED = 4.0
FAULT_TEXT = "tendon cable_a broke (fault monitor)"
ELBOW_U = -0.5  # the elbow stows at its upper limit: negative values move it


class ArmingStation(SessionObserver):
    """A ground station on 14540+N, polled on the simulation thread without blocking: once the
    vehicle reports itself ready (SYS_STATUS's pre-arm bit) it sends one arm command."""

    def __init__(self, instance: int) -> None:
        self.sysid = instance + 1
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", API_BASE_PORT + instance))
        self.sock.setblocking(False)
        self.codec = MavCodec(255, 190)
        self.arm_sent_us: int | None = None
        self.acked = False

    def on_tick(self, plant) -> None:
        if plant.time_us % 20_000:
            return
        for _ in range(16):
            try:
                data, peer = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            for m in self.codec.decode(data):
                if m.get_srcSystem() != self.sysid:
                    continue
                name = m.get_type()
                if name == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                    if m.result == mavlink.MAV_RESULT_ACCEPTED and not self.acked:
                        self.acked = True
                        # The elbow's arm channel to ELBOW_U (MAVSDK's set_actuator): a new arm target.
                        nan = float("nan")
                        move = mavlink.MAVLink_command_long_message(
                            self.sysid, 1, mavlink.MAV_CMD_DO_SET_ACTUATOR, 0, ELBOW_U, nan, nan, nan, nan, nan, 0
                        )
                        self.sock.sendto(self.codec.encode(move), peer)
                ready = name == "SYS_STATUS" and m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
                if ready and self.arm_sent_us is None:
                    self.arm_sent_us = plant.time_us
                    arm = mavlink.MAVLink_command_long_message(
                        self.sysid, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                    )
                    self.sock.sendto(self.codec.encode(arm), peer)

    def on_end(self, summary) -> None:
        self.sock.close()


class FaultEvents(SessionObserver):
    """Logs through ``session.recorder.log_event`` the way the fault monitor does."""

    def on_start(self, session) -> None:
        self.recorder = session.recorder

    def on_tick(self, plant) -> None:
        if plant.time_us == 1_000_000:
            self.recorder.log_event(plant.time_us, "CRITICAL", FAULT_TEXT)
        if plant.time_us == 1_500_000:
            self.recorder.log_event(plant.time_us, "WARN", "elbow drive over temperature (fault monitor)")


def series(chunks, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(sim time us, rows of scalars) of one entity, sorted by time."""
    times, rows = [], []
    for c in chunks:
        if c.entity_path != "/" + entity or c.is_static:
            continue
        rb = c.to_record_batch()
        if "Scalars:scalars" not in rb.schema.names:
            continue
        times += (rb.column("sim_time").cast("int64").to_numpy() // 1000).tolist()
        rows += rb.column("Scalars:scalars").to_pylist()
    order = np.argsort(times, kind="stable")
    return np.asarray(times)[order], np.asarray([rows[i] for i in order], dtype=float)


@pytest.fixture(scope="module")
def can_session_recording(tmp_path_factory, vehicle):
    out = tmp_path_factory.mktemp("can_rec")
    rrd = out / "flight.rrd"
    options = RunOptions(
        autopilot="embedded",
        out_dir=out / "run",
        instance=INSTANCE,
        duration_s=DURATION_S,
        speed=SPEED,
        can=True,
        record=RecordTarget(path=rrd),
    )
    station = ArmingStation(INSTANCE)
    with Session(options, vehicle, observers=[station, FaultEvents()]) as session:
        summary = session.run()
    assert summary.ended_by == "duration", summary
    from rerun.chunk import RrdReader

    return rrd, RrdReader(rrd).stream().to_chunks(), station


def test_the_file_passes_rerun_verify(can_session_recording):
    rrd, *_ = can_session_recording
    rerun = Path(sys.executable).with_name("rerun")
    result = subprocess.run(
        [str(rerun), "rrd", "verify", str(rrd)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "RERUN_APP_ONLY": "true"},
    )
    assert result.returncode == 0, result.stderr


def test_motors_and_can_panels_hold_every_drive_and_bus(can_session_recording, vehicle):
    _, chunks, _ = can_session_recording
    roles = ("elbow", "wrist_pitch", "wrist_yaw", "wrist_roll", "gripper")
    for role in roles:
        for path in (bp.ACT_CURRENT, bp.ACT_TEMPERATURE, bp.ACT_ALARMS):
            t, v = series(chunks, f"{path}/{role}")
            assert len(t) >= DURATION_S * 20 * 0.9, (path, role, len(t))  # 20 Hz of sim time
        _, temps = series(chunks, f"{bp.ACT_TEMPERATURE}/{role}")
        assert np.all((temps > 0) & (temps < 120)), role
    for bus in ("can0", "can1"):
        t, load = series(chunks, f"{bp.CAN}/{bus}/load_fraction")
        assert len(t) >= DURATION_S * 20 * 0.9
        assert np.all((load >= 0) & (load <= 1))
    t, errors = series(chunks, f"{bp.CAN}/can0/errors")
    assert np.all(np.diff(errors) >= 0)  # cumulative


def test_arm_targets_are_logged_when_the_flight_stack_changes_them(can_session_recording, vehicle):
    _, chunks, station = can_session_recording
    joints = vehicle.arm.joints
    for joint, stow in zip(joints.names, vehicle.arm.stow_angles_rad):
        t, v = series(chunks, bp.joint_path(joint, "target"))
        assert t[0] <= 10_000 and v[0] == pytest.approx(stow), joint  # zero arm channels = the stowed arm
    elbow_stow, elbow_lower = vehicle.arm.stow_angles_rad[0], joints.lower_rad[0]
    t, v = series(chunks, bp.joint_path(joints.names[0], "target"))
    assert station.acked
    moved = np.flatnonzero(np.isclose(v[:, 0], elbow_stow + ELBOW_U * (elbow_stow - elbow_lower)))
    assert moved.size >= 1 and t[moved[0]] > station.arm_sent_us, (t, v)
    assert len(t) <= 3  # only changes: stow, moved, and back to stow if the vehicle disarmed
    assert np.all(np.any(np.diff(v, axis=0) != 0, axis=1))


def test_estimate_follows_the_truth_in_the_same_frame(can_session_recording):
    _, chunks, station = can_session_recording
    t_truth, truth = series(chunks, bp.UAV_POSITION)
    t_est, est = series(chunks, bp.EST_POSITION)
    assert len(t_est) >= 5
    # NED both: the estimate is about the estimator's origin (home), the truth about the world's;
    # the vehicle sits on the ground, so they agree to the estimator's accuracy, down included.
    truth_at = np.array([np.interp(t_est, t_truth, truth[:, k]) for k in range(3)]).T
    np.testing.assert_allclose(est, truth_at, atol=1.5)
    t_att, att = series(chunks, bp.EST_ATTITUDE)
    t_tatt, tatt = series(chunks, bp.UAV_ATTITUDE)
    assert len(t_att) >= 5
    for k in range(2):  # roll and pitch (deg): the yaw depends on the magnetometer's convergence
        np.testing.assert_allclose(att[:, k], np.interp(t_att, t_tatt, tatt[:, k]), atol=3.0)


def test_setpoints_are_recorded_after_arming(can_session_recording):
    _, chunks, station = can_session_recording
    assert station.arm_sent_us is not None and station.acked, "the vehicle never became ready to arm"
    t_sp, sp = series(chunks, bp.SP_POSITION)
    assert len(t_sp) >= 1
    t_att, att = series(chunks, bp.SP_ATTITUDE)
    assert len(t_att) >= 1, "no ATTITUDE_TARGET after arming"
    assert t_att[0] >= station.arm_sent_us
    assert np.all(np.isfinite(att)) and np.all(np.abs(att[:, :2]) < 45)


def test_fault_events_show_in_the_event_view(can_session_recording):
    from rerun.chunk import RrdReader

    rrd, chunks, _ = can_session_recording
    texts, levels = [], []
    for c in chunks:
        if c.entity_path == "/" + bp.EVENTS and not c.is_static:
            rb = c.to_record_batch()
            texts += [row[0] for row in rb.column("TextLog:text").to_pylist()]
            levels += [row[0] if row else None for row in rb.column("TextLog:level").to_pylist()]
    assert FAULT_TEXT in texts
    assert levels[texts.index(FAULT_TEXT)] == "CRITICAL"
    assert "armed" in texts
    (store,) = RrdReader(rrd).blueprints()
    origins = []
    for c in RrdReader(rrd).stream(store=store).to_chunks():
        rb = c.to_record_batch()
        if "ViewBlueprint:space_origin" in rb.schema.names and "ViewBlueprint:class_identifier" in rb.schema.names:
            kind = rb.column("ViewBlueprint:class_identifier").to_pylist()[-1][0]
            origins.append((kind, rb.column("ViewBlueprint:space_origin").to_pylist()[-1][0]))
    assert ("TextLog", bp.EVENTS) in origins, origins


def test_onboard_listener_reads_a_bounded_batch_of_its_own_vehicle_on_the_flight_stacks_clock(tmp_path, vehicle):
    from rerun.chunk import RrdReader

    from atdm_sitl.autopilot.onboard_stream import onboard_port
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.recording.onboard import MAX_DATAGRAMS_PER_POLL, OnboardListener
    from atdm_sitl.recording.recorder import FlightRecorder

    instance = 53
    plant = Plant(vehicle)
    plant.step(1000)  # 1 s
    now_us = plant.time_us
    rrd = tmp_path / "onboard.rrd"
    ours, foreign = MavCodec(instance + 1, 1), MavCodec(instance + 7, 1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener = OnboardListener(instance)
    try:
        with FlightRecorder(plant, RecordTarget(path=rrd)) as rec:
            dest = ("127.0.0.1", onboard_port(instance))
            tx.sendto(foreign.encode(mavlink.MAVLink_local_position_ned_message(100, 9, 9, 9, 0, 0, 0)), dest)
            for k in range(MAX_DATAGRAMS_PER_POLL + 3):
                msg = mavlink.MAVLink_local_position_ned_message(100 + k, 1.0 + k, -2.0, -0.5, 0, 0, 0)
                tx.sendto(ours.encode(msg), dest)
            # From the future (a free-running peer's clock): logged at the plant's time instead.
            q = [0.9961946980917455, 0.0, 0.08715574274765817, 0.0]
            tx.sendto(ours.encode(mavlink.MAVLink_attitude_target_message(5_000, 7, q, 0, 0, 0, 0.5)), dest)
            deadline = time.monotonic() + 5.0
            polls = []
            while sum(polls) < MAX_DATAGRAMS_PER_POLL + 4 and time.monotonic() < deadline:
                polls.append(listener.poll(rec, now_us))
                time.sleep(0.01)
    finally:
        listener.close()
        tx.close()
    assert max(polls) <= MAX_DATAGRAMS_PER_POLL and sum(polls) == MAX_DATAGRAMS_PER_POLL + 4, polls
    chunks = RrdReader(rrd).stream().to_chunks()
    t, pos = series(chunks, bp.EST_POSITION)
    np.testing.assert_array_equal(t, [(100 + k) * 1000 for k in range(MAX_DATAGRAMS_PER_POLL + 3)])
    np.testing.assert_allclose(pos[:, 0], [1.0 + k for k in range(MAX_DATAGRAMS_PER_POLL + 3)])  # not 9: foreign
    t, att = series(chunks, bp.SP_ATTITUDE)
    assert list(t) == [now_us]
    np.testing.assert_allclose(att[0], [0.0, 10.0, 0.0], atol=1e-4)  # roll, pitch, yaw (deg)
