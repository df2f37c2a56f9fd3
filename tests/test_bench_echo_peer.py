"""The benchmark's echo peer (bench/harness.py: EchoFlightStack), sans I/O against the real plant,
sensors and codec: it speaks valid MAVLink back and really keeps the vehicle hovering."""

from __future__ import annotations

import numpy as np

from atdm_sitl.mavlink import hil_messages as hm
from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
from atdm_sitl.sim.arm_channels import ArmChannelMap
from atdm_sitl.sim.hil_convert import hil_state_quaternion
from atdm_sitl.sim.lockstep import encode_sensor_frames
from bench import harness as bench


def test_handshake_is_px4s_heartbeat_and_ground_truth_request(vehicle):
    plant, _ = bench._hovering_plant(vehicle)
    stack = bench.EchoFlightStack(bench.echo_peer_params(plant, 0, None))
    hb, cmd = MavCodec(1, 200, vocabulary=hm.HIL_VOCABULARY).decode(stack.handshake())
    assert hb == hm.Heartbeat(mavlink.MAV_TYPE_HEXAROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)
    assert isinstance(cmd, hm.CommandLong) and (cmd.target_system, cmd.target_component) == (1, 200)
    request = hm.message_interval_request(cmd)
    assert request == hm.MessageIntervalRequest(mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 5000)


def test_echo_peer_replies_to_every_sensor_frame_and_holds_a_hover(vehicle):
    """Closed loop without sockets: plant -> sensors -> HIL frames -> peer -> HIL_ACTUATOR_CONTROLS
    (decoded by the simulator's codec) -> rotors, for 3 s of simulation starting at BENCH_ALTITUDE_M."""
    plant, _ = bench._hovering_plant(vehicle)
    stack = bench.EchoFlightStack(bench.echo_peer_params(plant, 0, None))
    sensors = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(0))
    tx, channels = MavCodec(1, 200), ArmChannelMap(vehicle)
    rx = MavCodec(2, 1, vocabulary=(hm.ActuatorControls,))
    start_m = -float(plant.truth().position_ned_m[2])
    heights, tilts = [], []
    steps = plant.physics_dt_s
    for k in range(750):
        truth = plant.truth()
        if truth.time_us % 4000:  # align to the 4 ms sensor grid once
            plant.step(1)
            continue
        frame = sensors.sample(truth)
        out = encode_sensor_frames(tx, frame)
        if k % 5:  # ~HIL_STATE_QUATERNION at 5 ms against 4 ms ticks
            out += tx.encode_value(hil_state_quaternion(truth, sensors.geodetic.linear(truth.position_ned_m)))
        (controls,) = rx.decode(stack.feed(out[:17]) + stack.feed(out[17:]))  # a frame split across reads
        stack.settle()
        assert isinstance(controls, hm.ActuatorControls) and controls.time_us == truth.time_us
        assert controls.armed and controls.lockstep
        plant.set_rotor_commands(channels.rotor_commands(controls.controls, controls.armed))
        plant.step(int(round(0.004 / steps)))
        heights.append(-float(truth.position_ned_m[2]))
        w, x, y, z = truth.quat_ned_frd
        tilts.append(2.0 * float(np.hypot(x, y)))
    assert stack.replies == len(heights) > 700
    assert max(abs(h - start_m) for h in heights) < 0.5
    assert max(tilts[100:]) < 0.1  # rad: level after the first 0.4 s
    assert not plant.truth().on_ground
