"""The ground link at the MAVLink level over real UDP sockets (what MAVSDK does not exercise):
identity, both destinations, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE, capabilities, unknown commands,
retried commands, parameter list."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from support.ap_follower import Follower

from atdm_sitl.autopilot.commander import Commander
from atdm_sitl.autopilot.commands import CommandRequest
from atdm_sitl.autopilot.ground_link import API_BASE_PORT, GCS_BASE_PORT, GroundLink
from atdm_sitl.autopilot.mavlink_streams import CAPABILITIES
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore
from atdm_sitl.mavlink.codec import MavCodec, mavlink


class Gcs:
    """A bare MAVLink ground station on a real UDP port."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.codec = MavCodec(255, 190)
        self.peer = None

    def recv(self, timeout_s: float):
        self.sock.settimeout(timeout_s)
        try:
            data, self.peer = self.sock.recvfrom(65535)
        except TimeoutError:
            return []
        return self.codec.decode(data)

    def wait_for(self, name: str, timeout_s: float = 3.0, predicate=lambda m: True):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for m in self.recv(max(0.01, end - time.monotonic())):
                if m.get_type() == name and predicate(m):
                    return m
        return None

    def send(self, msg) -> None:
        self.sock.sendto(self.codec.encode(msg), self.peer)

    def command(self, sysid: int, command: int, *params: float):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(sysid, 1, command, 0, *p))
        return self.wait_for("COMMAND_ACK", predicate=lambda m: m.command == command)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture()
def link():
    instance = 31
    params = ParamStore(NAVIGATION_PARAMS)
    commander = Commander(params)
    vehicle = Follower()
    commander.step(vehicle.estimate())
    api, gcs = Gcs(API_BASE_PORT + instance), Gcs(GCS_BASE_PORT + instance)
    gl = GroundLink(instance, commander, params).start()
    yield gl, api, gcs, params
    gl.close()
    api.close()
    gcs.close()


def test_identity_and_both_destinations(link):
    gl, api, gcs, _ = link
    for station in (api, gcs):
        hb = station.wait_for("HEARTBEAT")
        assert hb is not None
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (32, 1)
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and hb.custom_mode == 0x03040000
        assert station.peer[0] == "127.0.0.1" and station.peer == gl.address


def test_commands_capabilities_intervals_and_params(link):
    gl, api, _, params = link
    api.wait_for("HEARTBEAT")
    ack = api.command(32, mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED and (ack.get_srcSystem(), ack.get_srcComponent()) == (32, 1)
    assert (ack.target_system, ack.target_component) == (255, 190)
    version = api.wait_for("AUTOPILOT_VERSION")
    assert version.capabilities == CAPABILITIES
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    api.command(32, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0)
    assert api.wait_for("AUTOPILOT_VERSION") is not None
    assert api.command(32, 31000).result == mavlink.MAV_RESULT_UNSUPPORTED  # unknown command
    # Retried arm refusals are identical (idempotent) and come with a STATUSTEXT.
    for _ in range(2):
        assert api.command(32, 400, 1.0).result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert "Arming denied" in api.wait_for("STATUSTEXT").text
    # Commands for another system are not ours to answer.
    api.send(mavlink.MAVLink_command_long_message(99, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert api.wait_for("COMMAND_ACK", timeout_s=0.5) is None

    # SET_MESSAGE_INTERVAL: off, then back to a fast rate.
    att_q = mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    sys_status = mavlink.MAVLINK_MSG_ID_SYS_STATUS
    assert api.command(32, 511, float(sys_status), -1.0).result == mavlink.MAV_RESULT_ACCEPTED
    api.recv(0.2)
    assert api.wait_for("SYS_STATUS", timeout_s=1.5) is None
    assert api.command(32, 511, float(sys_status), 100_000.0).result == mavlink.MAV_RESULT_ACCEPTED
    assert api.wait_for("SYS_STATUS", timeout_s=1.0) is not None
    api.send(mavlink.MAVLink_command_long_message(32, 1, 510, 0, float(sys_status), 0, 0, 0, 0, 0, 0))
    interval = api.wait_for("MESSAGE_INTERVAL", predicate=lambda m: m.message_id == sys_status)
    assert interval.interval_us == 100_000
    assert api.command(32, 511, float(att_q), 0.0).result == mavlink.MAV_RESULT_ACCEPTED  # default

    # The whole parameter list, each with its index and the count.
    api.send(mavlink.MAVLink_param_request_list_message(32, 1))
    seen = {}
    end = time.monotonic() + 3.0
    while len(seen) < params.count and time.monotonic() < end:
        for m in api.recv(0.2):
            if m.get_type() == "PARAM_VALUE":
                assert m.param_count == params.count
                seen[m.param_index] = m.param_id
    assert sorted(seen) == list(range(params.count)) and set(seen.values()) == set(params.names())
    # A set outside the range is refused: the current value comes back, plus a STATUSTEXT.
    api.send(mavlink.MAVLink_param_set_message(32, 1, b"MIS_TAKEOFF_ALT", -5.0, mavlink.MAV_PARAM_TYPE_REAL32))
    value = api.wait_for("PARAM_VALUE", predicate=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert value.param_value == pytest.approx(2.5) and params.get("MIS_TAKEOFF_ALT") == 2.5


def test_sys_status_health_follows_the_estimate_and_goes_stale_without_sensors():
    instance = 32
    params = ParamStore(NAVIGATION_PARAMS)
    commander = Commander(params)
    vehicle = Follower()
    vehicle.converged = True
    api = Gcs(API_BASE_PORT + instance)
    with GroundLink(instance, commander, params):
        healthy = (
            mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS
            | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        )
        end = time.monotonic() + 3.0
        status = None
        while time.monotonic() < end:  # a live flight core: steps keep the sim clock moving
            commander.step(vehicle.estimate())
            vehicle.t_us += 20_000
            status = api.wait_for("SYS_STATUS", timeout_s=0.05)
            if status is not None and status.onboard_control_sensors_health & healthy == healthy:
                break
        assert status is not None and status.onboard_control_sensors_health & healthy == healthy
        # The flight core stops (no more sensor frames): health drops after the timeout.
        stale = api.wait_for("SYS_STATUS", timeout_s=4.0, predicate=lambda m: m.onboard_control_sensors_health == 0)
        assert stale is not None and stale.onboard_control_sensors_present & healthy == healthy
    api.close()


def test_malformed_commands_are_answered_and_the_link_survives(link):
    gl, api, _, _ = link
    api.wait_for("HEARTBEAT")
    nan = float("nan")
    for command in (511, 510, 512):
        assert api.command(32, command, nan, 1000.0).result == mavlink.MAV_RESULT_DENIED
    assert api.command(32, mavlink.MAV_CMD_DO_SET_MODE, nan, nan, nan).result == mavlink.MAV_RESULT_UNSUPPORTED
    assert api.wait_for("HEARTBEAT") is not None and gl.stats.errors == 0


def test_heartbeat_every_simulated_second_when_faster_than_real_time():
    """A simulation at 20x real time: 5 s of simulation in 0.25 s of (the link's) wall clock. The
    wall-clock 1 Hz alone would send one HEARTBEAT; PX4 in lockstep sends one per simulated second
    (its clock is the simulator's), which MAVSDK needs to see arming before COM_DISARM_PRFLT (10 s
    of simulation) runs out. A mode change goes out at once."""
    instance = 32
    params = ParamStore(NAVIGATION_PARAMS)
    commander = Commander(params)
    vehicle = Follower()
    api = Gcs(API_BASE_PORT + instance)
    wall = [100.0]
    gl = GroundLink(instance, commander, params, clock=lambda: wall[0])  # ticked by hand, no thread
    try:
        beats = []
        for _ in range(5_000_000 // DT_US_STEP):
            vehicle.t_us += DT_US_STEP
            commander.step(vehicle.estimate())
            wall[0] += DT_US_STEP * 1e-6 / 20.0
            gl.tick(wall[0])
        while msgs := api.recv(0.2):
            beats += [m for m in msgs if m.get_type() == "HEARTBEAT"]
        assert 5 <= len(beats) <= 7, len(beats)  # the first, then one per simulated second
        n = len(beats)
        ack = commander.handle_command(CommandRequest(176, 1.0, 3.0, 0.0))  # DO_SET_MODE Posctl (from Hold)
        vehicle.t_us += DT_US_STEP
        commander.step(vehicle.estimate())
        gl.tick(wall[0] + 0.001)
        while msgs := api.recv(0.2):
            beats += [m for m in msgs if m.get_type() == "HEARTBEAT"]
        assert ack.result == 0 and len(beats) == n + 1 and beats[-1].custom_mode != beats[0].custom_mode
    finally:
        gl.close()
        api.close()


#: The test's frame period (us of simulation time).
DT_US_STEP = 4000


def test_onboard_stream_sends_estimate_and_setpoints_to_the_payload_port():
    """Like PX4 SITL's payload link (px4-rc.mavlink: ``-m onboard -o 14030+N``): LOCAL_POSITION_NED,
    ATTITUDE_QUATERNION, POSITION_TARGET_LOCAL_NED and ATTITUDE_TARGET reach UDP 14030+N, from the
    vehicle's system id, carrying the commander's estimate and setpoint and the controller's attitude
    setpoint, on the flight stack's (simulation) clock."""
    from support.ap_follower import DT_US

    from atdm_sitl.autopilot.commands import CMD_COMPONENT_ARM_DISARM
    from atdm_sitl.autopilot.onboard_stream import onboard_port

    instance = 47
    params = ParamStore(NAVIGATION_PARAMS)
    commander = Commander(params)
    vehicle = Follower()
    vehicle.converged = True
    vehicle.pos[:] = (1.5, -2.0, -0.25)
    for _ in range(int(0.5e6 / DT_US)):
        vehicle.advance(commander.step(vehicle.estimate()))
    assert commander.handle_command(CommandRequest(CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)).result == 0
    commander.step(vehicle.estimate())
    q_sp = (0.9961946980917455, 0.0, 0.08715574274765817, 0.0)  # 10 deg pitch
    onboard = Gcs(onboard_port(instance))
    gl = GroundLink(instance, commander, params, attitude_setpoint=lambda: q_sp).start()
    try:
        got = {}
        end = time.monotonic() + 5.0
        wanted = {"LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "POSITION_TARGET_LOCAL_NED", "ATTITUDE_TARGET"}
        while time.monotonic() < end and not wanted <= set(got):
            for m in onboard.recv(0.2):
                got.setdefault(m.get_type(), m)
    finally:
        gl.close()
        onboard.close()
    assert wanted <= set(got), sorted(got)
    assert {m.get_srcSystem() for m in got.values()} == {instance + 1}
    t_ms = commander.status().time_us // 1000
    assert all(m.time_boot_ms == t_ms for m in got.values())
    lp = got["LOCAL_POSITION_NED"]
    assert (lp.x, lp.y, lp.z) == pytest.approx(tuple(vehicle.pos), abs=1e-4)
    att = got["ATTITUDE_QUATERNION"]
    assert (att.q1, att.q2, att.q3, att.q4) == pytest.approx((1.0, 0.0, 0.0, 0.0), abs=1e-6)
    sp = commander.status().setpoint
    target = got["POSITION_TARGET_LOCAL_NED"]
    assert target.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    np.testing.assert_allclose((target.x, target.y, target.z), sp.position_ned_m, atol=1e-4)  # NaN == NaN here
    assert list(got["ATTITUDE_TARGET"].q) == pytest.approx(q_sp, abs=1e-6)
