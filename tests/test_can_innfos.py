"""QddNe30 on the simulated bus, driven by the host InnfosDriver: every behaviour of docs/can-protocols.md §1.5."""

from __future__ import annotations

import can
import numpy as np
import pytest

from atdm_sitl.can.devices.qdd_ne30 import QddNe30, QddParams
from atdm_sitl.can.drivers.innfos import InnfosDriver, TensionLimit
from atdm_sitl.can.errors import AlarmError, CommandRejectedError, ReplyTimeoutError
from atdm_sitl.can.innfos_commands import Alarm, Cmd, Mode
from atdm_sitl.can.medium import CanMedium
from atdm_sitl.can.nodes import InnfosNode
from atdm_sitl.can.simbus import SimCanBus
from atdm_sitl.errors import LimitError, VehicleConfigError


class Rig:
    """One medium, some drives, one host handle; nothing leaks past the test."""

    def __init__(self, ids=(1,), latency_ns=50_000, tension=None, params=None):
        self.medium = CanMedium("can0", rng=np.random.default_rng(3))
        self.drives = {i: QddNe30(i, params) for i in ids}
        self.nodes = [InnfosNode(d, self.medium, response_latency_ns=latency_ns) for d in self.drives.values()]
        self.host = SimCanBus(medium=self.medium, node_name="host")
        self.driver = InnfosDriver(self.host, tension_limits=tension)

    def close(self):
        self.host.shutdown()
        for n in self.nodes:
            n.close()
        assert not self.medium.nodes, "a node leaked"


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_happy_path(rig):
    d, drv = rig.drives[1], rig.driver
    assert drv.handshake(1)
    assert drv.current_full_scale(1) == 16.5
    drv.configure(1, Mode.POSITION)
    assert d.powered and d.mode == Mode.POSITION
    drv.set_position(1, 0.5)
    rig.medium.step_to(rig.medium.now_ns + 1_000_000)
    assert d.target_position_r == 0.5
    d.step(0.001, 0.3 * 2 * np.pi / 36, 0.0)  # the plant moved the shaft to 0.3 R (motor side)
    st = drv.read_cvp(1)
    assert st.position_r == pytest.approx(0.3, abs=2**-14)
    assert st.time_s == pytest.approx(rig.medium.now_ns / 1e9, abs=2e-4)
    drv.power(1, False)
    assert not d.powered


def test_setpoint_before_power_on_is_ignored(rig):
    d, drv = rig.drives[1], rig.driver
    drv.set_position(1, 0.5)
    drv.set_current(1, 1.0)
    rig.medium.step_to(1_000_000)
    assert d.target_position_r == 0.0 and d.target_current_a == 0.0
    assert d.ignored_setpoints == 2
    with pytest.raises(CommandRejectedError):
        drv.set_mode(1, Mode.CURRENT)  # a mode write before power-on is refused
    assert d.step(0.001, 0.0, 0.0) == 0.0


def test_position_step_over_one_revolution_alarms(rig):
    d, drv = rig.drives[1], rig.driver
    drv.configure(1)
    drv.set_position(1, 1.5)
    rig.medium.step_to(rig.medium.now_ns + 500_000)
    assert d.target_position_r == 0.0  # ignored
    with pytest.raises(AlarmError) as ei:
        drv.check_alarms(1)
    assert ei.value.alarms == Alarm.POSITION_STEP
    assert d.step(0.001, 0.0, 0.0) == 0.0  # inoperable until cleared
    assert drv.clear_alarms(1)
    drv.set_position(1, 0.9)
    rig.medium.step_to(rig.medium.now_ns + 500_000)
    assert d.target_position_r == pytest.approx(0.9)
    assert d.step(0.001, 0.0, 0.0) > 0.0


def test_profile_position_has_no_step_rule(rig):
    d, drv = rig.drives[1], rig.driver
    drv.configure(1, Mode.PROFILE_POSITION)
    drv.set_position(1, 20.0)
    rig.medium.step_to(rig.medium.now_ns + 500_000)
    assert d.target_position_r == 20.0 and not d.alarms


def test_wrong_dlc_gets_no_reply(rig):
    d, drv = rig.drives[1], rig.driver
    drv.retries = 0
    with pytest.raises(ReplyTimeoutError):
        drv.request(1, bytes([Cmd.SET_MODE]))  # a class-1 write without its byte
    assert d.ignored_frames == 1


def test_unknown_id_and_command_time_out(rig):
    drv = rig.driver
    drv.retries = 1
    with pytest.raises(ReplyTimeoutError, match="0x009:HEARTBEAT"):
        drv.handshake(9)
    assert drv.retransmissions == 1
    rig.host.send(can.Message(arbitration_id=1, data=b"\x3e", is_extended_id=False))
    rig.medium.step_to(rig.medium.now_ns + 1_000_000)
    assert rig.drives[1].unknown_commands == 1
    assert rig.host.recv(timeout=0.001) is None


def test_timeout_then_late_reply_is_not_mistaken():
    r = Rig(latency_ns=8_000_000)  # the drive answers after 8 ms; the driver waits 5 ms
    try:
        drv = r.driver
        drv.retries = 0
        with pytest.raises(ReplyTimeoutError):
            drv.read_value(1, Cmd.READ_MOTOR_TEMP)
        # The late temperature reply arrives now; it must be dropped, not answer the next question.
        r.medium.step_to(r.medium.now_ns + 5_000_000)
        drv.poll()
        assert drv.late_replies == 1
        r.nodes[0].response_latency_ns = 50_000
        assert drv.current_full_scale(1) == 16.5
    finally:
        r.close()


def test_retry_recovers_from_a_dropped_request():
    from atdm_sitl.can.wire import FaultPlan

    r = Rig()
    try:
        r.medium.faults = FaultPlan(drop_probability=1.0, senders=frozenset({"host"}))
        calls = {"n": 0}
        orig = r.medium.submit

        def submit(node, msg, at_ns=None):  # drop only the first attempt
            calls["n"] += 1
            if calls["n"] > 1:
                r.medium.faults = None
            return orig(node, msg, at_ns)

        r.medium.submit = submit
        assert r.driver.handshake(1)
        assert r.driver.retransmissions == 1
    finally:
        r.close()


def test_over_limit_current_is_refused_not_clipped():
    lim = TensionLimit(capstan_radius_m=0.011, working_load_n=135.0, torque_constant_n_m_a=1.2545)
    r = Rig(tension={1: lim})
    try:
        drv = r.driver
        drv.configure(1, Mode.CURRENT)
        assert r.drives[1].current_limit_a == pytest.approx(lim.max_current_a, rel=1e-6)
        frames = r.medium.stats().frames
        with pytest.raises(LimitError, match="working load 135 N"):
            drv.set_current(1, 1.5)  # 1.5 A * 1.2545 / 0.011 = 171 N per strand
        with pytest.raises(LimitError):
            drv.set_current_limit(1, 16.5)
        r.medium.step_to(r.medium.now_ns + 1_000_000)
        assert r.medium.stats().frames == frames  # nothing was sent
        drv.set_current(1, 1.0)
        r.medium.step_to(r.medium.now_ns + 1_000_000)
        assert r.drives[1].target_current_a == pytest.approx(1.0, rel=1e-6)
        with pytest.raises(LimitError, match="counter"):
            drv.set_position(1, 127.5)
    finally:
        r.close()


def test_drive_clamps_to_its_current_limit(rig):
    d, drv = rig.drives[1], rig.driver
    drv.configure(1, Mode.CURRENT)
    drv.set_current_limit(1, 2.0)
    drv.set_current(1, 5.0)
    rig.medium.step_to(rig.medium.now_ns + 1_000_000)
    for _ in range(20):
        tau = d.step(0.001, 0.0, 0.0)
    assert tau == pytest.approx(2.0 * 1.2545, rel=1e-3)


def test_thermal_cutoff_and_recovery(rig):
    d, drv = rig.drives[1], rig.driver
    drv.configure(1, Mode.CURRENT)
    drv.set_current(1, 16.0)
    rig.medium.step_to(rig.medium.now_ns + 1_000_000)
    t = 0.0
    while not d.alarms and t < 60:
        d.step(0.01, 0.0, 0.0)
        t += 0.01
    assert d.alarms == Alarm.OVER_TEMPERATURE and 5 < t < 40
    assert d.motor_temp_c >= 80.0
    assert drv.read_value(1, Cmd.READ_MOTOR_TEMP) == pytest.approx(d.motor_temp_c, abs=0.01)
    for _ in range(10):
        assert d.step(0.01, 0.0, 0.0) == pytest.approx(0.0, abs=1e-3)  # cut off
    assert not drv.clear_alarms(1)  # still above the recover temperature
    while d.motor_temp_c > 59.0:
        d.step(1.0, 0.0, 0.0)
    assert drv.clear_alarms(1)
    assert d.target_current_a == 0.0  # resumes holding, not with the old 16 A


def test_tendon_break_surfaces_as_alarm(rig):
    d, drv = rig.drives[1], rig.driver
    drv.configure(1)
    d.set_load_lost(True)
    with pytest.raises(AlarmError) as ei:
        drv.check_alarms(1)
    assert Alarm.SIM_LOAD_LOST in ei.value.alarms
    assert not drv.clear_alarms(1)
    d.set_load_lost(False)
    assert drv.clear_alarms(1)


def test_undervoltage(rig):
    d, drv = rig.drives[1], rig.driver
    d.set_supply_voltage(20.0)
    assert drv.read_alarms(1) == Alarm.UNDER_VOLTAGE
    assert drv.read_value(1, Cmd.READ_VOLTAGE) == pytest.approx(20.0, abs=1e-3)


def test_lite_variant_and_config_check(vehicle):
    from dataclasses import replace

    std = QddParams.from_config(vehicle.qdd)
    assert std.max_current_a == pytest.approx(16.5, rel=1e-3)
    lite_cfg = replace(vehicle.qdd, variant="lite", peak_torque_n_m=10.0, rated_torque_n_m=2.3)
    lite = QddParams.from_config(lite_cfg)
    assert lite.max_current_a == pytest.approx(10.0 / 1.2545)
    with pytest.raises(VehicleConfigError, match="datasheet peak"):
        QddParams.from_config(replace(vehicle.qdd, variant="lite"))


def test_encoder_quantisation():
    d = QddNe30(1)
    d.step(0.001, (0.3 + 1e-6) * 2 * np.pi / 36, 0.0)
    assert d.measured_position_r * 2**14 == int(d.measured_position_r * 2**14)


def test_three_drives_one_cycle_timing():
    r = Rig(ids=(1, 2, 3))
    try:
        for i in (1, 2, 3):
            r.driver.configure(i)
        t0 = r.medium.now_ns
        states = r.driver.cycle({1: 0.1, 2: 0.1, 3: 0.1})
        dt_us = (r.medium.now_ns - t0) / 1e3
        assert set(states) == {1, 2, 3}
        # 3 x (position write + CVP request + CVP reply) ~ 3 x 290 bit times, plus one drive latency.
        assert 700 < dt_us < 1000
    finally:
        r.close()


def test_bus_overload_four_drives_cannot_hold_1khz():
    """Four drives' cycles need ~1.2 ms of wire time: a 1 kHz loop overruns and the bus is saturated."""
    r = Rig(ids=(1, 2, 3, 4))
    try:
        for i in (1, 2, 3, 4):
            r.driver.configure(i)
        s0 = r.medium.stats()
        t0 = r.medium.now_ns
        for k in range(50):
            r.driver.cycle({i: 0.001 * k for i in (1, 2, 3, 4)})
        period_ms = (r.medium.now_ns - t0) / 50 / 1e6
        load = r.medium.stats().load_since(s0)
        assert period_ms > 1.0 and load > 0.9
    finally:
        r.close()
