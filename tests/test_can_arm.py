"""Arm controller, bus layout, and the closed loop over CAN with a rigid capstan load (the transmission
itself: tests/test_arm_transmission.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from atdm_sitl.can.arm import MAX_STEP_R, ArmBlockedError, ArmController
from atdm_sitl.can.bus_layout import BusLayout, load_report, max_innfos_per_bus
from atdm_sitl.can.drivers.innfos import InnfosDriver
from atdm_sitl.errors import LimitError


def test_default_layout_fits_and_one_bus_does_not(vehicle):
    layout = BusLayout.from_vehicle(vehicle)
    assert layout.gateway_can == "can1" and layout.gateway_ttl == "ttl0"
    rows = load_report(layout)
    by = {r.bus: r for r in rows}
    assert by["can0"].fits and by["can1"].fits
    assert not by["(one bus)"].fits and by["(one bus)"].load > 0.85
    assert max_innfos_per_bus() == 2


def make_arm(bench, vehicle):
    """The rig paused (``clock="manual"``): each host handle's waits step it in lockstep."""
    drivers = {ch: InnfosDriver(bench.sim_bus(ch, node_name="host")) for ch in bench.channels}
    ids = {a.role: a for a in vehicle.actuators}
    arm = ArmController(vehicle, {r: drivers[ids[r].bus] for r in ("elbow", "wrist_pitch", "wrist_yaw")})
    return bench.rig, arm


@pytest.mark.atdm_rig(clock="manual")
def test_closed_loop_tracks_a_joint_trajectory(atdm_rig, vehicle):
    """Host driver -> CAN -> QddNe30 loops -> rigid capstan load -> CVP -> joint state, at 1 kHz."""
    rig, arm = make_arm(atdm_rig, vehicle)
    rig.load.phi = arm.tr.capstan_angles([0.0, 0.0, 0.2, 0.0, 0.0]).tolist()  # the plant starts at q(0)
    arm.configure()
    t0 = rig.now_ns
    errs, t = [], 0.0
    # Joint rates stay within the drives' 6000 rpm: th1 <= 0.47 rad/s through the elbow's 37:1 tendon.
    while t < 3.0:
        q = np.array(
            [
                0.2 * math.sin(2 * math.pi * t / 4.0),
                0.2 * math.sin(2 * math.pi * t / 3.0),
                0.2 + 0.1 * math.sin(2 * math.pi * t / 3.0),
                0.0,
                0.0,
            ]
        )
        st = arm.command(q)
        t = (rig.now_ns - t0) / 1e9
        if t > 1.0:
            errs.append(np.abs(st.angles_rad[:3] - q[:3]))
    errs = np.array(errs)
    # Stated tracking error: below 0.02 rad (1.1 deg) on every INNFOS joint after 1 s; the
    # measurement is one control cycle old, which is most of it at 1 kHz.
    assert errs.max() < 0.02, errs.max(axis=0)
    assert np.all(st.strand_tension_n < vehicle.cable.working_load_n)
    assert 1.7 < len(errs) / 1000 < 2.1  # ~1 kHz control


@pytest.mark.atdm_rig(clock="manual")
def test_arm_refuses_jumps_and_unreachable_targets(atdm_rig, vehicle):
    rig, arm = make_arm(atdm_rig, vehicle)
    rig.load.phi = arm.tr.capstan_angles([0.0, 0.0, 0.0, 0.0, 0.0]).tolist()
    arm.configure()
    with pytest.raises(LimitError, match="trajectory"):
        arm.command([0.3, 0, 0, 0, 0])
    with pytest.raises(LimitError, match="counter"):
        arm.command([-0.7, 0, 0, 0, 0])


@pytest.mark.atdm_rig(clock="manual")
def test_approach_brings_back_a_sagged_arm_that_command_refuses(atdm_rig, vehicle):
    """The drives were off and the arm hung 0.3 rad away from its last command: command() refuses the
    jump (> MAX_STEP_R), approach() steps there from the drives' present positions."""
    rig, arm = make_arm(atdm_rig, vehicle)
    rig.load.phi = arm.tr.capstan_angles([0.3, 0.0, -0.3, 0.0, 0.0]).tolist()  # sagged, far from q = 0
    arm.configure()
    target = np.zeros(5)
    with pytest.raises(LimitError, match="trajectory"):
        arm.command(target)
    st = arm.approach(target, timeout_s=5.0)
    assert np.all(np.abs(st.angles_rad[:3] - target[:3]) < 0.05), st.angles_rad
    st = arm.command(target)  # now within the step rule
    for _ in range(200):
        st = arm.command(target)
    assert np.all(np.abs(st.angles_rad[:3]) < 0.01), st.angles_rad
    with pytest.raises(LimitError, match="counter|limit"):
        arm.approach([-0.7, 0, 0, 0, 0], timeout_s=1.0)
    with pytest.raises(ValueError):
        arm.approach(target, timeout_s=1.0, step_r=MAX_STEP_R + 0.1)
    # A drive that cannot follow (here: no time at all to do so) is reported, not waited on forever.
    with pytest.raises(ArmBlockedError, match="did not reach"):
        arm.approach([0.3, 0.0, -0.3, 0.0, 0.0], timeout_s=0.0)
