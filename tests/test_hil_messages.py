"""HIL message builders/readers through the real codec: fields, units and PX4's flag conventions."""

from __future__ import annotations

import numpy as np
import pytest

from atdm_sitl.errors import ProtocolError
from atdm_sitl.mavlink import hil_messages as hm
from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.sensors.baro import BaroSample
from atdm_sitl.sensors.geodetic import Geodetic
from atdm_sitl.sensors.gps import GpsSample
from atdm_sitl.sensors.imu import ImuSample
from atdm_sitl.sensors.mag import MagSample
from atdm_sitl.sensors.suite import SensorFrame
from atdm_sitl.sim.arm_channels import ArmChannelMap


def roundtrip(msg):
    tx, rx = MavCodec(1, 200), MavCodec(2, 1)
    (out,) = rx.decode(tx.encode(msg))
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
    m = roundtrip(hm.hil_sensor(frame()))
    assert m.get_type() == "HIL_SENSOR" and m.id == 0 and m.time_usec == 4000
    assert (m.xacc, m.yacc, m.zacc) == pytest.approx((0.1, -0.2, -9.8), abs=1e-6)
    assert (m.xgyro, m.ygyro, m.zgyro) == pytest.approx((0.01, 0.02, -0.03), abs=1e-7)
    assert (m.xmag, m.ymag, m.zmag) == pytest.approx((0.21, 0.01, 0.43), abs=1e-7)
    assert m.abs_pressure == pytest.approx(955.98, abs=1e-3)
    assert m.temperature == pytest.approx(11.83, abs=1e-5)
    assert m.pressure_alt == pytest.approx(488.0, abs=1e-4)
    assert m.fields_updated == 0b111 | 0b111000 | 0b111000000 | 512 | 2048 | 4096


def test_hil_sensor_sets_only_the_groups_that_updated():
    m = roundtrip(hm.hil_sensor(frame(mag=False, baro=False)))
    assert m.fields_updated == 0b111111
    m = roundtrip(hm.hil_sensor(frame(mag=False, baro=True)))
    assert m.fields_updated & hm.FIELDS_BARO == hm.FIELDS_BARO and m.fields_updated & hm.FIELDS_MAG == 0


def test_hil_sensor_refuses_time_zero():
    with pytest.raises(ProtocolError, match="must be > 0"):
        hm.hil_sensor(frame(time_us=0))


def test_hil_gps_units():
    g = GpsSample(100_000, 0, 47.397742, 8.545594, 488.5, np.array([1.0, -2.0, 0.5]), 0.8, 1.25, 14, 3)
    m = roundtrip(hm.hil_gps(g))
    assert (m.lat, m.lon, m.alt) == (473977420, 85455940, 488500)
    assert (m.eph, m.epv) == (80, 125)  # cm
    assert (m.vn, m.ve, m.vd) == (100, -200, 50)  # cm/s
    assert m.vel == round(np.hypot(1.0, 2.0) * 100)
    assert m.cog == round((np.degrees(np.arctan2(-2.0, 1.0)) % 360) * 100)  # cdeg, 0..35999
    assert m.fix_type == 3 and m.satellites_visible == 14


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
    m = roundtrip(hm.hil_state_quaternion(t, Geodetic(47.4, 8.5, 500.0)))
    assert list(m.attitude_quaternion) == pytest.approx(list(t.quat_ned_frd), abs=1e-7)
    assert (m.vx, m.vy, m.vz) == (150, 0, -20)
    assert m.zacc == -1000  # mG
    assert (m.lat, m.lon, m.alt) == (474000000, 85000000, 500000)


def test_actuator_controls_armed_and_lockstep_bits():
    controls = list(np.linspace(0, 1, 16))
    m = roundtrip(mavlink.MAVLink_hil_actuator_controls_message(time_usec=1234, controls=controls, mode=129, flags=1))
    c = hm.actuator_controls(m)
    assert c.armed and c.lockstep and c.time_us == 1234
    np.testing.assert_allclose(c.controls, controls, atol=1e-7)
    c = hm.actuator_controls(
        roundtrip(mavlink.MAVLink_hil_actuator_controls_message(time_usec=1, controls=[0.0] * 16, mode=1, flags=0))
    )
    assert not c.armed and not c.lockstep


def test_set_message_interval_request():
    cmd = mavlink.MAVLink_command_long_message(
        0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 115.0, 5000.0, 0, 0, 0, 0, 0
    )
    assert hm.message_interval_request(roundtrip(cmd)) == hm.MessageIntervalRequest(115, 5000)
    other = mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert hm.message_interval_request(roundtrip(other)) is None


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
