"""HIL message values through the real codec, read back by pymavlink: fields, units and PX4's flag
conventions (the byte-for-byte comparisons are tests/test_hil_fastpath.py)."""

from __future__ import annotations

import numpy as np
import pytest

from atdm_sitl.errors import ProtocolError
from atdm_sitl.mavlink import hil_messages as hm
from atdm_sitl.mavlink import hil_protocol as hp
from atdm_sitl.mavlink.codec import MavCodec, OtherMessage, mavlink
from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.baro import BaroSample
from atdm_sitl.sensors.geodetic import Geodetic
from atdm_sitl.sensors.gps import GpsSample
from atdm_sitl.sensors.imu import ImuSample
from atdm_sitl.sensors.mag import MagSample
from atdm_sitl.sensors.suite import SensorFrame
from atdm_sitl.sim import hil_convert
from atdm_sitl.sim.arm_channels import ArmChannelMap


def to_pymavlink(value):
    """``value`` on the wire, parsed by pymavlink (a codec without a vocabulary)."""
    (out,) = MavCodec(2, 1).decode(MavCodec(1, 200).encode_value(value))
    return out


def from_pymavlink(msg, *vocabulary):
    """pymavlink's frame of ``msg``, decoded by a codec with ``vocabulary``."""
    (out,) = MavCodec(2, 1, vocabulary=vocabulary).decode(MavCodec(1, 200).encode(msg))
    return out


def frame(time_us=4000, mag=True, baro=True) -> SensorFrame:
    return SensorFrame(
        time_us,
        ImuSample(time_us, np.array([0.1, -0.2, -9.8]), np.array([0.01, 0.02, -0.03])),
        MagSample(time_us, np.array([0.21, 0.01, 0.43])) if mag else None,
        BaroSample(time_us, 955.98, 11.83, 488.0) if baro else None,
        None,
    )


def test_hil_sensor_fields_land_where_px4_reads_them():
    m = to_pymavlink(hil_convert.hil_sensor(frame()))
    assert m.get_type() == "HIL_SENSOR" and m.id == 0 and m.time_usec == 4000
    assert (m.xacc, m.yacc, m.zacc) == pytest.approx((0.1, -0.2, -9.8), abs=1e-6)
    assert (m.xgyro, m.ygyro, m.zgyro) == pytest.approx((0.01, 0.02, -0.03), abs=1e-7)
    assert (m.xmag, m.ymag, m.zmag) == pytest.approx((0.21, 0.01, 0.43), abs=1e-7)
    assert m.abs_pressure == pytest.approx(955.98, abs=1e-3)
    assert m.temperature == pytest.approx(11.83, abs=1e-5)
    assert m.pressure_alt == pytest.approx(488.0, abs=1e-4)
    assert m.fields_updated == 0b111 | 0b111000 | 0b111000000 | 512 | 2048 | 4096


def test_hil_sensor_sets_only_the_groups_that_updated():
    m = to_pymavlink(hil_convert.hil_sensor(frame(mag=False, baro=False)))
    assert m.fields_updated == 0b111111
    m = to_pymavlink(hil_convert.hil_sensor(frame(mag=False, baro=True)))
    assert m.fields_updated & hp.FIELDS_BARO == hp.FIELDS_BARO and m.fields_updated & hp.FIELDS_MAG == 0


def test_hil_sensor_refuses_time_zero():
    with pytest.raises(ProtocolError, match="must be > 0"):
        MavCodec(1, 200).encode_value(hil_convert.hil_sensor(frame(time_us=0)))


def test_hil_sensor_decodes_a_group_only_when_all_its_bits_are_set():
    for fields, has_mag, has_baro in (
        (0b111111, False, False),
        (0b111111 | hp.FIELDS_MAG, True, False),
        (0b111111 | 0b011000000 | 512 | 2048, False, False),
        (0b111111 | hp.FIELDS_BARO, False, True),
    ):
        msg = mavlink.MAVLink_hil_sensor_message(4000, 0, 0, -9.8, 0, 0, 0, 0.2, 0, 0.4, 955.0, 0, 488.0, 11.0, fields)
        s = from_pymavlink(msg, hm.HilSensor)
        assert isinstance(s, hm.HilSensor) and s.gps is None
        assert (s.mag_frd_gauss is not None, s.baro_pressure_hpa is not None) == (has_mag, has_baro)
        assert (s.baro_temperature_c is not None, s.baro_pressure_alt_m is not None) == (has_baro, has_baro)


def test_hil_gps_units():
    g = GpsSample(100_000, 0, 47.397742, 8.545594, 488.5, np.array([1.0, -2.0, 0.5]), 0.8, 1.25, 14, 3)
    m = to_pymavlink(hil_convert.hil_gps(g))
    assert (m.lat, m.lon, m.alt) == (473977420, 85455940, 488500)
    assert (m.eph, m.epv) == (80, 125)  # cm
    assert (m.vn, m.ve, m.vd) == (100, -200, 50)  # cm/s
    assert m.vel == round(np.hypot(1.0, 2.0) * 100)
    assert m.cog == round((np.degrees(np.arctan2(-2.0, 1.0)) % 360) * 100)  # cdeg, 0..35999
    assert m.fix_type == 3 and m.satellites_visible == 14
    back = from_pymavlink(m, hm.HilGps)
    assert (back.eph_m, back.epv_m, back.alt_msl_m) == pytest.approx((0.8, 1.25, 488.5))
    assert back.velocity_ned_m_s == pytest.approx([1.0, -2.0, 0.5])


def test_hil_state_quaternion_units():
    t = VehicleTruth(
        8000,
        np.zeros(3),
        np.array([1.5, 0.0, -0.2]),
        np.array([0.0, 0.0, -9.80665]),
        np.array([0.9, 0.1, 0.0, 0.4]) / np.linalg.norm([0.9, 0.1, 0.0, 0.4]),
        np.array([0.1, 0.2, 0.3]),
        np.zeros(3),
        False,
    )
    m = to_pymavlink(hil_convert.hil_state_quaternion(t, Geodetic(47.4, 8.5, 500.0)))
    assert list(m.attitude_quaternion) == pytest.approx(list(t.quat_ned_frd), abs=1e-7)
    assert (m.vx, m.vy, m.vz) == (150, 0, -20)
    assert m.ind_airspeed == m.true_airspeed == round(np.hypot(1.5, 0.2) * 100)  # no wind
    assert m.zacc == -1000  # mG
    assert (m.lat, m.lon, m.alt) == (474000000, 85000000, 500000)
    back = from_pymavlink(m, hm.HilStateQuaternion)
    assert back.acceleration_ned_m_s2 == pytest.approx((0.0, 0.0, -9.80665))
    assert (back.lat_deg, back.lon_deg, back.alt_m) == pytest.approx((47.4, 8.5, 500.0))


def test_actuator_controls_armed_and_lockstep_bits():
    controls = list(np.linspace(0, 1, 16))
    msg = mavlink.MAVLink_hil_actuator_controls_message(time_usec=1234, controls=controls, mode=129, flags=1)
    c = from_pymavlink(msg, hm.ActuatorControls)
    assert c.armed and c.lockstep and c.time_us == 1234
    np.testing.assert_allclose(c.controls, controls, atol=1e-7)
    msg = mavlink.MAVLink_hil_actuator_controls_message(time_usec=1, controls=[0.0] * 16, mode=1, flags=0)
    c = from_pymavlink(msg, hm.ActuatorControls)
    assert not c.armed and not c.lockstep
    c = hm.ActuatorControls(5, (0.0,) * 16, hp.MODE_FLAG_CUSTOM | hp.MODE_FLAG_ARMED, hp.FLAG_LOCKSTEP)
    assert c.armed and c.lockstep
    m = to_pymavlink(c)
    assert (m.time_usec, m.mode, m.flags) == (5, 129, 1)


def test_set_message_interval_request_and_its_acknowledgement():
    cmd = mavlink.MAVLink_command_long_message(
        0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115.0, 5000.0, 0, 0, 0, 0, 0
    )
    got = from_pymavlink(cmd, hm.CommandLong)
    assert (got.source_system, got.source_component) == (1, 200)  # the sender, from the frame header
    assert hm.message_interval_request(got) == hm.MessageIntervalRequest(115, 5000)
    ack = to_pymavlink(hm.command_ack(got, True))
    assert (ack.command, ack.result, ack.target_system, ack.target_component) == (
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        mavlink.MAV_RESULT_ACCEPTED,
        1,
        200,
    )
    other = mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    got = from_pymavlink(other, hm.CommandLong)
    assert hm.message_interval_request(got) is None
    assert to_pymavlink(hm.command_ack(got, False)).result == mavlink.MAV_RESULT_UNSUPPORTED
    nan = mavlink.MAVLink_command_long_message(
        0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115.0, float("nan"), 0, 0, 0, 0, 0
    )
    assert hm.message_interval_request(from_pymavlink(nan, hm.CommandLong)) is None


def test_a_codec_with_a_vocabulary_yields_values_only():
    """A message outside the vocabulary comes as an OtherMessage (pymavlink's, wrapped); without a
    vocabulary the codec yields pymavlink's messages (the ground link's generic traffic)."""
    msg = mavlink.MAVLink_system_time_message(123, 456)
    other = from_pymavlink(msg, *hm.HIL_VOCABULARY)
    assert isinstance(other, OtherMessage)
    assert (other.msg_id, other.name, other.system_id, other.component_id) == (2, "SYSTEM_TIME", 1, 200)
    assert other.message.time_unix_usec == 123
    hb = from_pymavlink(mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3), *hm.HIL_VOCABULARY)
    assert hb == hm.Heartbeat(2, 12, 0, 0, 0, 3)
    assert MavCodec(2, 1).decode(MavCodec(1, 200).encode(msg))[0].get_type() == "SYSTEM_TIME"


def test_port_for_instance():
    assert hp.port_for_instance(0) == hp.BASE_PORT == 4560 and hp.port_for_instance(7) == 4567
    with pytest.raises(Exception, match="0..999"):
        hp.port_for_instance(1000)


def test_arm_channel_mapping(vehicle):
    cmap = ArmChannelMap(vehicle)
    stow = np.array(vehicle.arm.stow_angles_rad)
    lo, hi = np.array(vehicle.arm.joints.lower_rad), np.array(vehicle.arm.joints.upper_rad)
    np.testing.assert_allclose(cmap.joint_targets(np.zeros(4)), stow)  # zero = stowed, safe on the ground
    np.testing.assert_allclose(cmap.joint_targets(np.ones(4)), hi)
    np.testing.assert_allclose(cmap.joint_targets(-np.ones(4)), lo)
    np.testing.assert_allclose(
        cmap.joint_targets(np.array([5.0, -5.0, np.nan, 0.5])),
        [hi[0], lo[1], stow[2], stow[3] + 0.5 * (hi[3] - stow[3])],
    )
    target = np.array([0.1, -0.3, 0.2, 1.0])
    u = cmap.channels_for(target, 0.75)
    c = np.zeros(16)
    c[6:11] = u
    cmd = cmap.command(c, armed=True)
    np.testing.assert_allclose(cmd.joint_targets_rad, target)
    assert cmd.gripper_opening == pytest.approx(0.75)
    c[:6] = [0.5, 1.5, -0.2, np.nan, 0.1, 0.2]
    np.testing.assert_allclose(cmap.command(c, armed=True).rotor_commands, [0.5, 1.0, 0.0, 0.0, 0.1, 0.2])
    np.testing.assert_allclose(cmap.command(c, armed=False).rotor_commands, np.zeros(6))
