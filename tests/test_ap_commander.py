"""Commander + navigator state machines on simulation time.

The only fake is at the lowest seam: an estimate produced by an ideal point-mass follower of the
navigator's setpoints (no plant, estimator or controller), which is enough to exercise arming,
modes, missions, landing detection, auto-disarm and the failsafe.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from support.ap_follower import DT_US, ORIGIN, Follower

from atdm_sitl.autopilot import commander as cm
from atdm_sitl.autopilot import mission as ms
from atdm_sitl.autopilot.commands import (
    CMD_COMPONENT_ARM_DISARM,
    CMD_DO_REPOSITION,
    CMD_DO_SET_ACTUATOR,
    CMD_DO_SET_MODE,
    CMD_NAV_LAND,
    CMD_NAV_TAKEOFF,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_TEMPORARILY_REJECTED,
    RESULT_UNSUPPORTED,
    CommandRequest,
    LandedState,
    MissionItemReached,
    StatusText,
)
from atdm_sitl.autopilot.geo import ned_to_geo
from atdm_sitl.autopilot.interfaces import EstimatorHealth
from atdm_sitl.autopilot.navigator import MissionState
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore
from atdm_sitl.autopilot.px4_modes import FlightMode


def make():
    params = ParamStore(NAVIGATION_PARAMS)
    return cm.Commander(params), Follower(), params


def run(commander, vehicle, seconds, until=None):
    for _ in range(int(seconds * 1e6 / DT_US)):
        sp = commander.step(vehicle.estimate())
        vehicle.advance(sp)
        if until is not None and until(commander.status()):
            return True
    return False


def arm(commander):
    return commander.handle_command(CommandRequest(CMD_COMPONENT_ARM_DISARM, 1.0, 0.0))


def take_off_to_hold(commander, vehicle):
    """Converged on the ground, armed, taken off: in Hold at the take-off altitude."""
    vehicle.converged = True
    run(commander, vehicle, 0.5)
    arm(commander)
    commander.handle_command(CommandRequest(CMD_NAV_TAKEOFF))
    assert run(commander, vehicle, 20, until=lambda s: s.mode is FlightMode.HOLD)


def set_mode(commander, mode: FlightMode):
    main, sub = mode.value
    return commander.handle_command(CommandRequest(CMD_DO_SET_MODE, 1.0, float(main), float(sub)))


def test_arming_refused_with_reason_before_convergence_then_accepted():
    commander, vehicle, _ = make()
    run(commander, vehicle, 0.2)
    result = arm(commander)
    assert result.result == RESULT_TEMPORARILY_REJECTED and "eph" in result.text
    status = commander.status()
    assert not status.armed and not status.ready_to_arm and status.home is None
    vehicle.converged = True
    run(commander, vehicle, 0.5)  # converged and at rest for LNDMC_TRIG_TIME / 3
    assert commander.status().ready_to_arm and commander.status().home is not None
    assert arm(commander).result == RESULT_ACCEPTED
    assert arm(commander).result == RESULT_ACCEPTED  # MAVSDK retry: idempotent
    assert commander.status().armed


def test_takeoff_to_mis_takeoff_alt_then_hold_then_land_and_auto_disarm():
    commander, vehicle, params = make()
    vehicle.converged = True
    run(commander, vehicle, 0.5)
    arm(commander)
    takeoff = CommandRequest(CMD_NAV_TAKEOFF)  # NaN altitude, as MAVSDK sends for PX4
    assert commander.handle_command(takeoff).result == RESULT_ACCEPTED
    assert commander.handle_command(takeoff).result == RESULT_ACCEPTED
    run(commander, vehicle, 0.1)
    assert commander.status().landed_state is LandedState.TAKEOFF
    assert run(commander, vehicle, 20, until=lambda s: s.mode is FlightMode.HOLD)
    status = commander.status()
    assert status.landed_state is LandedState.IN_AIR
    assert -vehicle.pos[2] == pytest.approx(params.get("MIS_TAKEOFF_ALT"), abs=params.get("NAV_MC_ALT_RAD"))
    # Disarm in the air is denied without force.
    denied = commander.handle_command(CommandRequest(CMD_COMPONENT_ARM_DISARM, 0.0, 0.0))
    assert denied.result == RESULT_DENIED and denied.text
    assert commander.handle_command(CommandRequest(CMD_NAV_LAND)).result == RESULT_ACCEPTED
    assert run(commander, vehicle, 20, until=lambda s: s.landed_state is LandedState.ON_GROUND)
    assert commander.status().armed  # COM_DISARM_LAND not over yet
    assert run(commander, vehicle, params.get("COM_DISARM_LAND") + 1.0, until=lambda s: not s.armed)
    texts = [e.text for e in commander.drain_events() if isinstance(e, StatusText)]
    assert "Landing detected" in texts and "Disarmed after landing" in texts


def square_plan():
    d = 20.0
    items = []
    for seq, (n, e) in enumerate([(d, 0), (d, d), (0, d), (0, 0)]):
        lat, lon = ned_to_geo(ORIGIN.lat_deg, ORIGIN.lon_deg, n, e)
        items.append(
            ms.MissionItem(
                seq,
                ms.FRAME_GLOBAL_RELATIVE_ALT_INT,
                ms.CMD_NAV_WAYPOINT,
                int(seq == 0),
                1,
                0.0,
                1.0,
                0.0,
                math.nan,
                round(lat * 1e7),
                round(lon * 1e7),
                10.0,
            )
        )
    items.insert(1, ms.MissionItem(1, ms.FRAME_MISSION, ms.CMD_DO_CHANGE_SPEED, 0, 1, 1.0, 4.0, -1, 0, 0, 0, 0))
    items = [ms.MissionItem(i, *(getattr(it, f) for f in ms.MissionItem.__slots__[1:])) for i, it in enumerate(items)]
    items.append(ms.MissionItem(len(items), ms.FRAME_MISSION, ms.CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0, 0, 0, 0, 0, 0, 0))
    return ms.MissionPlan(tuple(items), 1)


def test_mission_from_ground_takes_off_flies_square_rtl_lands_home_disarms():
    commander, vehicle, _ = make()
    vehicle.converged = True
    run(commander, vehicle, 0.5)
    assert set_mode(commander, FlightMode.MISSION).result == RESULT_DENIED  # no mission yet
    plan = square_plan()
    commander.load_mission(plan)
    assert commander.status().mission.state is MissionState.NOT_STARTED
    arm(commander)
    assert set_mode(commander, FlightMode.MISSION).result == RESULT_ACCEPTED
    assert set_mode(commander, FlightMode.MISSION).result == RESULT_ACCEPTED
    run(commander, vehicle, 0.1)
    assert commander.status().landed_state is LandedState.TAKEOFF
    corners = []

    def watch(s):
        for e in commander.drain_events():
            if isinstance(e, MissionItemReached):
                corners.append((e.seq, vehicle.pos.copy()))
        return s.mission.state is MissionState.COMPLETE

    assert run(commander, vehicle, 120, until=watch)
    assert [seq for seq, _ in corners] == list(range(len(plan.items)))
    # The first corner was reached at 20 m north, 10 m up (acceptance 1 m).
    first = corners[0][1]
    assert first[0] == pytest.approx(20.0, abs=1.0) and -first[2] == pytest.approx(10.0, abs=1.0)
    assert commander.status().mode is FlightMode.RTL
    assert run(commander, vehicle, 120, until=lambda s: not s.armed)
    home = commander.status().home.position_ned_m
    assert float(np.hypot(*(vehicle.pos[:2] - home[:2]))) < 1.0 and vehicle.pos[2] == 0.0


def test_estimator_loss_in_air_triggers_failsafe_land():
    commander, vehicle, params = make()
    take_off_to_hold(commander, vehicle)
    vehicle.health = EstimatorHealth(gyro_ok=True, accel_ok=True, mag_ok=True, baro_ok=True, attitude_ok=True)
    run(commander, vehicle, params.get("COM_POS_FS_DELAY") - 0.2)
    assert commander.status().mode is FlightMode.HOLD
    run(commander, vehicle, 0.5)
    assert commander.status().mode is FlightMode.LAND
    assert any("Failsafe" in e.text for e in commander.drain_events() if isinstance(e, StatusText))
    assert run(commander, vehicle, 30, until=lambda s: s.landed_state is LandedState.ON_GROUND)


def test_preflight_auto_disarm_unknown_commands_and_actuators():
    commander, vehicle, params = make()
    vehicle.converged = True
    run(commander, vehicle, 0.5)
    arm(commander)
    assert commander.handle_command(CommandRequest(31337)).result == RESULT_UNSUPPORTED
    act = CommandRequest(CMD_DO_SET_ACTUATOR, 0.5, math.nan, -2.0, math.nan, math.nan, math.nan, 0.0)
    assert commander.handle_command(act).result == RESULT_ACCEPTED
    assert commander.status().aux[:3] == (0.5, 0.0, -1.0)
    assert run(commander, vehicle, params.get("COM_DISARM_PRFLT") + 1.0, until=lambda s: not s.armed)


def test_reposition_moves_hold_target():
    commander, vehicle, _ = make()
    take_off_to_hold(commander, vehicle)
    lat, lon = ned_to_geo(ORIGIN.lat_deg, ORIGIN.lon_deg, 5.0, -5.0)
    goto = CommandRequest(
        CMD_DO_REPOSITION,
        -1.0,
        1.0,
        0.0,
        math.nan,
        round(lat * 1e7),
        round(lon * 1e7),
        ORIGIN.alt_msl_m + 4.0,
        frame=6,
    )
    assert commander.handle_command(goto).result == RESULT_ACCEPTED
    run(commander, vehicle, 15)
    assert vehicle.pos == pytest.approx([5.0, -5.0, -4.0], abs=0.05)


def _quat_roll_pitch(roll_deg: float, pitch_deg: float) -> np.ndarray:
    r, p = math.radians(roll_deg) / 2, math.radians(pitch_deg) / 2
    return np.array(
        [math.cos(r) * math.cos(p), math.sin(r) * math.cos(p), math.cos(r) * math.sin(p), -math.sin(r) * math.sin(p)]
    )


def _hold(commander, vehicle, seconds, **estimate_fields):
    """Step the commander with the follower's estimate, some fields replaced (a tilted or moving
    vehicle the point-mass follower cannot produce)."""
    for _ in range(int(seconds * 1e6 / DT_US)):
        commander.step(dataclasses.replace(vehicle.estimate(), **estimate_fields))
        vehicle.t_us += DT_US


@pytest.mark.parametrize(
    "axis, roll_deg, pitch_deg, limit",
    [
        ("roll", 76.0, 0.0, "FD_FAIL_R"),  # on its side: two feet and the body edge (76 deg)
        ("roll", -180.0, 0.0, "FD_FAIL_R"),  # inverted
        ("pitch", 0.0, -65.0, "FD_FAIL_P"),
    ],
)
def test_arming_refused_while_tilted_with_a_reason(axis, roll_deg, pitch_deg, limit):
    commander, vehicle, params = make()
    vehicle.converged = True
    quat = _quat_roll_pitch(roll_deg, pitch_deg)
    _hold(commander, vehicle, 1.0, quat_ned_frd=quat)
    status = commander.status()
    assert not status.ready_to_arm and "tilted" in status.not_ready_reason and axis in status.not_ready_reason
    result = arm(commander)
    assert result.result == RESULT_TEMPORARILY_REJECTED and not commander.status().armed
    assert result.text.startswith("Arming denied: vehicle tilted") and len(result.text) <= 50, result.text
    # The limit is the parameter: raised above the tilt (or 0 = check off), the same vehicle may arm.
    assert params.set(limit, 0)
    assert commander.status().ready_to_arm
    assert params.set(limit, 60)
    _hold(commander, vehicle, 0.1, quat_ned_frd=_quat_roll_pitch(roll_deg / 20, pitch_deg / 20))  # upright
    assert commander.status().ready_to_arm
    assert arm(commander).result == RESULT_ACCEPTED


@pytest.mark.parametrize(
    "moving",
    [
        {"velocity_ned_m_s": np.array([0.0, 0.0, 0.6])},  # still falling / bouncing
        {"velocity_ned_m_s": np.array([2.0, 0.0, 0.0])},  # sliding
        {"angular_velocity_frd_rad_s": np.array([0.0, 0.8, 0.0])},  # tumbling
        {"velocity_ned_m_s": np.array([np.nan, 0.0, 0.0])},  # no velocity at all
    ],
    ids=["vertical", "horizontal", "rotating", "nan"],
)
def test_arming_refused_until_the_vehicle_has_been_at_rest(moving):
    commander, vehicle, params = make()
    vehicle.converged = True
    _hold(commander, vehicle, 2.0, **moving)
    result = arm(commander)
    assert result.result == RESULT_TEMPORARILY_REJECTED and result.text == "Arming denied: vehicle not at rest"
    # Still, but not yet for the ground-contact hysteresis (LNDMC_TRIG_TIME / 3): still refused.
    dwell = params.get("LNDMC_TRIG_TIME") / 3
    run(commander, vehicle, dwell / 2)
    assert not commander.status().ready_to_arm and arm(commander).result == RESULT_TEMPORARILY_REJECTED
    # One moving sample restarts the hold.
    _hold(commander, vehicle, DT_US * 1e-6, **moving)
    run(commander, vehicle, dwell * 0.8)
    assert not commander.status().ready_to_arm
    run(commander, vehicle, dwell * 0.4)
    assert commander.status().ready_to_arm
    assert arm(commander).result == RESULT_ACCEPTED and commander.status().armed


def test_reposition_yaw_is_in_radians():
    commander, vehicle, _ = make()
    take_off_to_hold(commander, vehicle)
    # MAVSDK goto_location(lat, lon, alt, yaw_deg=90): param4 = pi/2 (MAVSDK converts to radians).
    goto = CommandRequest(CMD_DO_REPOSITION, -1.0, 1.0, 0.0, math.pi / 2, math.nan, math.nan, math.nan)
    assert commander.handle_command(goto).result == RESULT_ACCEPTED
    run(commander, vehicle, 10)
    assert vehicle.yaw == pytest.approx(math.pi / 2, abs=0.02)
