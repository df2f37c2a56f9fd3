"""The HIL link end to end: the real plant, the real TCP server and a scripted PX4-like peer."""

from __future__ import annotations

import logging
import socket

import numpy as np
import pytest
from support.hil_peer import HANG_UP, REPLY, SILENT, ScriptedPeer, hover_controls

from atdm_sitl.errors import DeadlineError, PortInUseError
from atdm_sitl.mavlink import hil_protocol as hp
from atdm_sitl.mavlink.hil_server import HilServer
from atdm_sitl.plant.plant import Plant
from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
from atdm_sitl.sim.arm_channels import ArmChannelMap
from atdm_sitl.sim.lockstep import LockstepConfig, LockstepLoop

FREE_RUN = 25  # sensors the peer lets pass unanswered, like PX4 booting


@pytest.fixture
def session(vehicle):
    """Factory of (loop, plant); closes every server it opened."""
    servers: list[HilServer] = []

    def make(fix_uav: bool = False, **config) -> tuple[LockstepLoop, Plant]:
        plant = Plant(vehicle, variant="atdm", physics_dt_s=0.001, fix_uav=fix_uav)
        server = HilServer(0)
        servers.append(server)
        cfg = LockstepConfig(**{"reply_deadline_s": 0.5, "connect_timeout_s": 5.0, **config})
        sensors = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(42))
        loop = LockstepLoop(
            plant, sensors, server, ArmChannelMap(vehicle), config=cfg, log=logging.getLogger("test.lockstep")
        )
        return loop, plant

    yield make
    for s in servers:
        s.close()


def start_peer(loop: LockstepLoop, policy, **kw) -> ScriptedPeer:
    peer = ScriptedPeer(loop.server.port, policy, **kw)
    peer.start()
    return peer


def finish(peer: ScriptedPeer) -> None:
    peer.stop()
    peer.join(timeout=5.0)
    assert not peer.is_alive()
    assert peer.error is None, peer.error


def lockstep_breaches(peer: ScriptedPeer, loop: LockstepLoop) -> list[int]:
    """Sensors sent before the reply to the previous one once lockstep was engaged. (Those already
    on the wire at the free-run -> lockstep handover are legitimate: the simulator had not yet seen
    the first reply; the first lockstep tick is the last one sent without waiting.)"""
    since = loop.counters.lockstep_since_us
    assert since > 0
    return [t for t in peer.early_times_us if t > since]


def free_run_then_reply(index: int, msg) -> str:
    return SILENT if index < FREE_RUN else REPLY


def test_handshake_free_run_then_lockstep(session):
    loop, plant = session()
    peer = start_peer(loop, free_run_then_reply)
    counters = loop.run(1.5)
    finish(peer)
    assert counters.heartbeats == 1
    assert counters.ground_truth_interval_us == 5000
    assert [a.command for a in peer.log.acks] == [511]
    assert peer.log.acks[0].result == 0  # MAV_RESULT_ACCEPTED
    # Free-run: sensors went out while the peer said nothing, then lockstep took over.
    assert counters.free_run_ticks >= FREE_RUN
    assert counters.lockstep_ticks > 300
    assert counters.lockstep_timeouts == 0
    assert lockstep_breaches(peer, loop) == []  # never a new HIL_SENSOR before the reply to the last one
    times = np.array([m.time_usec for m in peer.log.sensors])
    assert times[0] > 0 and np.all(np.diff(times) == 4000)
    # Ground truth honours the 5000 us interval PX4 asked for: 200 Hz of simulation time.
    gt_times = np.array([m.time_usec for m in peer.log.ground_truth])
    span_s = (times[-1] - gt_times[0]) * 1e-6
    assert len(gt_times) == pytest.approx(200 * span_s, abs=3)
    assert np.all(np.diff(gt_times) >= 4000)
    # Each ground truth comes after the HIL_SENSOR of its instant and before the next one, where
    # PX4's clock still reads that instant (lockstep.py's docstring).
    latest = [peer.log.sensors[n - 1].time_usec for n in peer.log.ground_truth_after_sensors]
    assert latest == list(gt_times)


def test_lockstep_waits_for_a_slow_peer(session):
    import time

    loop, plant = session()

    def slow(index: int, msg) -> str:
        if FREE_RUN + 20 <= index < FREE_RUN + 30:
            time.sleep(0.03)  # PX4 busy: 30 ms per reply, well inside the 0.5 s deadline
        return free_run_then_reply(index, msg)

    peer = start_peer(loop, slow)
    counters = loop.run(0.6)
    finish(peer)
    assert counters.lockstep_timeouts == 0
    assert lockstep_breaches(peer, loop) == []
    # Exactly one reply per sensor from the peer's FREE_RUN-th on: every lockstep tick's, and those
    # free-run sensors that were on the wire before the plant saw the first reply (how many depends
    # on the host's scheduling, so only the total is exact).
    assert counters.lockstep_ticks > 0
    assert peer.log.replies == counters.ticks - FREE_RUN


def test_fields_updated_groups_and_rates(session):
    loop, plant = session()
    peer = start_peer(loop, free_run_then_reply)
    loop.run(2.0)
    finish(peer)
    fields = np.array([m.fields_updated for m in peer.log.sensors])
    assert np.all(fields & hp.FIELDS_ACCEL == hp.FIELDS_ACCEL)
    assert np.all(fields & hp.FIELDS_GYRO == hp.FIELDS_GYRO)
    baro = fields & hp.FIELDS_BARO
    mag = fields & hp.FIELDS_MAG
    assert set(baro.tolist()) == {0, hp.FIELDS_BARO}  # all three baro bits or none
    assert set(mag.tolist()) == {0, hp.FIELDS_MAG}
    n = len(fields)
    assert np.count_nonzero(baro) == pytest.approx(n / 5, abs=1)  # 50 Hz of 250 Hz
    assert np.count_nonzero(mag) == pytest.approx(n * 100 / 250, abs=1)
    with_baro = [m for m in peer.log.sensors if m.fields_updated & hp.FIELDS_BARO]
    # Units: hPa, degC and metres land in the right fields (keyword arguments, not positions).
    assert all(950.0 < m.abs_pressure < 960.0 for m in with_baro)
    assert all(10.0 < m.temperature < 13.0 for m in with_baro)
    assert all(480.0 < m.pressure_alt < 495.0 for m in with_baro)
    assert len(peer.log.gps) == pytest.approx(10 * n / 250, abs=2)


def test_no_sensor_repeats_a_bit_identical_value(session):
    loop, plant = session()
    peer = start_peer(loop, free_run_then_reply)
    loop.run(3.0)
    finish(peer)
    s = peer.log.sensors

    def max_run(rows) -> int:
        best = run = 1
        for a, b in zip(rows, rows[1:]):
            run = run + 1 if a == b else 1
            best = max(best, run)
        return best

    # Values as PX4 decodes them (float32 on the wire).
    assert max_run([(m.xacc, m.yacc, m.zacc) for m in s]) == 1
    assert max_run([(m.xgyro, m.ygyro, m.zgyro) for m in s]) == 1
    assert max_run([(m.xmag, m.ymag, m.zmag) for m in s if m.fields_updated & hp.FIELDS_MAG]) == 1
    assert max_run([(m.abs_pressure, m.temperature) for m in s if m.fields_updated & hp.FIELDS_BARO]) == 1
    assert max_run([(g.lat, g.lon, g.alt, g.vn, g.ve, g.vd, g.eph) for g in peer.log.gps]) < 3


def test_hil_gps_units(session):
    loop, plant = session()
    peer = start_peer(loop, free_run_then_reply, armed=False)  # stays on the ground
    loop.run(1.0)
    finish(peer)
    g = peer.log.gps[-1]
    assert g.fix_type == 3 and g.satellites_visible >= 10
    assert g.lat == pytest.approx(47.397742e7, abs=2e3) and g.lon == pytest.approx(8.545594e7, abs=3e3)
    assert g.alt == pytest.approx(488_520, abs=30_000)  # mm: the IMU sits ~0.52 m above the ground
    assert 100 < g.eph < 3000  # cm: converging from 25 m
    assert abs(g.vn) < 30 and abs(g.vd) < 30  # cm/s at rest


def test_deadline_counts_timeouts_and_continues(session):
    loop, plant = session(reply_deadline_s=0.1)

    def stall(index: int, msg) -> str:
        if FREE_RUN + 20 <= index < FREE_RUN + 30:
            return SILENT  # connected but not answering for 10 sensors
        return free_run_then_reply(index, msg)

    peer = start_peer(loop, stall)
    counters = loop.run(1.0)
    finish(peer)
    assert counters.lockstep_timeouts == 10
    assert counters.peers_lost == 0 and counters.disconnects == 0
    times = np.array([m.time_usec for m in peer.log.sensors])
    assert np.all(np.diff(times) == 4000)


def fly_a_peer_that_falls_silent(loop) -> None:
    """A peer that answers the first 50 sensors after the free run, then nothing: the loop drops it and,
    no other connecting within connect_timeout_s, ends with DeadlineError."""

    def falls_silent(index: int, msg) -> str:
        return REPLY if FREE_RUN <= index < FREE_RUN + 50 else SILENT

    peer = start_peer(loop, falls_silent)
    with pytest.raises(DeadlineError, match="no flight stack connected"):
        loop.run(5.0)
    finish(peer)


def test_silent_peer_is_reported_lost_and_dropped(session):
    loop, plant = session(reply_deadline_s=0.02, peer_lost_after_s=0.2, connect_timeout_s=0.3)
    fly_a_peer_that_falls_silent(loop)
    assert loop.counters.peers_lost == 1
    assert loop.counters.disconnects == 1
    assert loop.counters.lockstep_timeouts >= 3  # 0.2 s of silence at 0.02 s per wait


def test_strict_lockstep_waits_past_the_reply_deadline_never_advancing_without_the_reply(session):
    import time

    loop, plant = session(reply_deadline_s=0.02, peer_lost_after_s=2.0, strict=True)

    def late(index: int, msg) -> str:
        if FREE_RUN + 20 <= index < FREE_RUN + 25:
            time.sleep(0.1)  # five times the reply deadline: strict lockstep waits for it
        return free_run_then_reply(index, msg)

    peer = start_peer(loop, late)
    counters = loop.run(0.5)
    finish(peer)
    assert counters.lockstep_timeouts == 0 and counters.peers_lost == 0
    assert lockstep_breaches(peer, loop) == []
    assert peer.log.replies == counters.ticks - FREE_RUN


def test_strict_lockstep_drops_a_peer_that_stops_answering(session):
    loop, plant = session(reply_deadline_s=0.02, peer_lost_after_s=0.3, connect_timeout_s=0.3, strict=True)
    fly_a_peer_that_falls_silent(loop)
    # One wait of peer_lost_after_s, then the peer dropped: not one advance with the last controls per
    # missed reply deadline.
    assert loop.counters.lockstep_timeouts == 1 and loop.counters.peers_lost == 1


def test_disconnect_spins_down_and_a_new_peer_flies_on_the_same_clock(session, vehicle):
    loop, plant = session()
    first = start_peer(loop, lambda i, m: HANG_UP if i == FREE_RUN + 300 else free_run_then_reply(i, m))
    # The second stack connects while the first still flies (it waits in the kernel's backlog, like
    # a restarted PX4 retrying connect()) and is served once the first one hangs up.
    second = start_peer(loop, free_run_then_reply, connect_timeout_s=10.0, start_delay_s=0.3)
    counters = loop.run(2.5)
    finish(first)
    finish(second)
    assert counters.connections == 2 and counters.reconnects == 1 and counters.disconnects == 1
    assert counters.lockstep_timeouts == 0
    t_first = [m.time_usec for m in first.log.sensors]
    t_second = [m.time_usec for m in second.log.sensors]
    # PX4's clock: the restarted stack starts where the plant is, strictly after the first stack.
    assert t_second[0] > t_first[-1]
    assert np.all(np.diff(t_second) == 4000)
    assert len(t_second) > FREE_RUN + 100  # it went through free-run into lockstep again
    assert lockstep_breaches(second, loop) == []


def test_disconnect_spins_rotors_down(session):
    loop, plant = session(connect_timeout_s=0.3)
    peer = start_peer(loop, lambda i, m: HANG_UP if i == FREE_RUN + 200 else free_run_then_reply(i, m))
    with pytest.raises(DeadlineError):
        loop.run(5.0)
    finish(peer)
    # The plant paused right after the disconnect: the rotors still turn at about hover speed ...
    assert np.all(plant.rotor_state().omega_rad_s > 500.0)
    # ... but their command is zero, so the motor lag spins them down as soon as time runs again.
    plant.step(300)
    assert np.all(plant.rotor_state().omega_rad_s < 10.0)


def test_disarmed_peer_keeps_rotors_still(session):
    loop, plant = session()
    peer = start_peer(loop, free_run_then_reply, armed=False)
    loop.run(0.8)
    finish(peer)
    assert loop.lockstep
    assert np.all(plant.rotor_state().omega_rad_s == 0.0)


def test_armed_hover_command_spins_rotors_up(session):
    loop, plant = session()
    peer = start_peer(loop, free_run_then_reply, controls=lambda i, m: hover_controls(0.5))
    loop.run(0.8)
    finish(peer)
    np.testing.assert_allclose(plant.rotor_state().omega_rad_s, 0.5 * 1100.0, rtol=0.01)


def test_garbage_bytes_are_counted_and_harmless(session):
    loop, plant = session()
    peer = start_peer(loop, free_run_then_reply, garbage_every=7)
    counters = loop.run(1.0)
    finish(peer)
    assert peer.garbage_bytes_sent > 1000
    assert counters.bad_bytes > 0
    assert counters.lockstep_timeouts == 0
    assert counters.actuator_controls == peer.log.replies


def test_port_in_use_is_a_usage_error():
    with HilServer(0) as first, pytest.raises(PortInUseError, match="already in use"):
        HilServer(first.port)


def test_server_survives_a_peer_that_connects_and_leaves(session):
    loop, plant = session()
    s = socket.create_connection(("127.0.0.1", loop.server.port), timeout=1.0)
    s.sendall(b"\xfd\x09garbage-and-gone")
    s.close()
    peer = start_peer(loop, free_run_then_reply)
    counters = loop.run(0.5)
    finish(peer)
    assert counters.connections == 2 and counters.reconnects == 1
    assert counters.lockstep_ticks > 0


def test_arm_channels_drive_the_plant_arm(session, vehicle):
    # The UAV is welded in the air: landed, a straighter elbow puts the gripper on the ground.
    loop, plant = session(fix_uav=True)
    target = np.array([0.3, 0.2, -0.2, 0.5])
    arm_u = ArmChannelMap(vehicle).channels_for(target, 0.8)
    peer = start_peer(loop, free_run_then_reply, controls=lambda i, m: hover_controls(0.0, arm_u))
    loop.run(3.0)
    finish(peer)
    state = plant.arm_state()
    np.testing.assert_allclose(state.angles_rad, target, atol=0.05)
    assert state.gripper_opening == pytest.approx(0.8, abs=0.05)
