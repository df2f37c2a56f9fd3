"""Closed loop, in process: the REAL MuJoCo plant (1 kHz) -> the REAL sensor models -> HIL message
builders -> Estimator -> Controller (250 Hz, lockstep like PX4 SITL) -> rotor commands. Every figure
is measured against the plant's ground truth (or, where stated, in the estimator's frame), never fed
back. See tests/support/ap_harness.py for the loop.

Flights (module fixtures, each simulated once):

* ``flight``: default sensors (GPS with its start-up error and 0.02 m/sqrt(s) random walk) and default
  parameters. Converge on the ground, take off to 5 m at MPC_TKO_SPEED, hover, step 2 m north,
  then run working condition 2 (:mod:`atdm_sitl.studies.motions`: the three wrist angles, amplitude
  pi/2 within the joint limits, period 10 s, elbow at zero) while hovering.
* ``still_air``: a GPS without random walk (white noise only, eph at its final 0.8 m from power-on),
  so the hold measures the flight control rather than the receiver's wander; with and without the
  disturbance observers.
* working condition 3 (elbow and wrist) for both arms, and an elbow step with and without observers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from support.ap_harness import ClosedLoop

from atdm_sitl import rotations as quat
from atdm_sitl.autopilot.interfaces import EstimatorOutput, Setpoint
from atdm_sitl.sensors.gps import GpsConfig
from atdm_sitl.sensors.suite import SensorsConfig
from atdm_sitl.studies import motions

HOVER_ALT_M = 5.0
STEP_NORTH_M = 2.0
YAW_STEP_DEG = 90.0


class Profile:
    """Scripted setpoints in the estimator's frame: a take-off ramp at ``climb_m_s`` (position moving
    with velocity feed-forward, as the navigator does) to HOVER_ALT_M above where it armed, then
    whatever position :attr:`target` is set to."""

    def __init__(self, armed_at: EstimatorOutput, climb_m_s: float) -> None:
        self.t0_us = armed_at.time_us
        self.start = armed_at.position_ned_m.copy()
        self.climb = climb_m_s
        self.target = self.start + np.array([0.0, 0.0, -HOVER_ALT_M])
        self.yaw_rad = math.nan

    def __call__(self, est: EstimatorOutput) -> Setpoint:
        t = (est.time_us - self.t0_us) * 1e-6
        z = max(self.target[2], self.start[2] - self.climb * t)
        vz = -self.climb if z > self.target[2] else 0.0
        return Setpoint(
            est.time_us, np.array([self.target[0], self.target[1], z]), np.array([np.nan, np.nan, vz]), self.yaw_rad
        )


@dataclass
class Phase:
    start: int
    stop: int

    @property
    def s(self) -> slice:
        return slice(self.start, self.stop)


def _converge(loop: ClosedLoop, limit_s: float) -> None:
    steps = 0
    while loop.est is None or not loop.est.converged:
        loop.run(0.1)
        steps += 1
        assert steps * 0.1 < limit_s, f"estimator not converged after {limit_s} s: {loop.est.reason}"


def _mark(loop: ClosedLoop) -> int:
    return len(loop.log.time_s)


def _fly_motion(loop: ClosedLoop, profile: Profile, motion: motions.ArmMotion, seconds: float) -> Phase:
    """Move the arm to the motion's start pose (3 s, not measured), then run the motion (its smooth
    start, then ``seconds`` of the pure sinusoid); returns the phase of the pure sinusoid."""
    loop.plant.set_arm_targets(motion.start_angles_rad())
    loop.run(3.0, profile)
    t0 = loop.plant.time_s - motion.start_time_s  # plant time of motion time 0

    def move(cl: ClosedLoop) -> None:
        cl.plant.set_arm_targets(motion.angles_rad(cl.plant.time_s - t0))

    loop.run(-motion.start_time_s, profile, on_tick=move)
    a = _mark(loop)
    loop.run(seconds, profile, on_tick=move)
    return Phase(a, _mark(loop))


@pytest.fixture(scope="module")
def flight(vehicle):
    loop = ClosedLoop(vehicle, seed=11)
    _converge(loop, 25.0)
    loop.armed = True
    profile = Profile(loop.est, loop.params.get("MPC_TKO_SPEED"))
    phases = {}
    a = _mark(loop)
    loop.run(8.0, profile)
    phases["takeoff"] = Phase(a, _mark(loop))
    a = _mark(loop)
    loop.run(8.0, profile)
    phases["hover"] = Phase(a, _mark(loop))
    profile.target = profile.target + np.array([STEP_NORTH_M, 0.0, 0.0])
    a = _mark(loop)
    loop.run(7.0, profile)
    phases["step"] = Phase(a, _mark(loop))
    phases["wrist"] = _fly_motion(loop, profile, motions.working_condition_2(), 10.0)
    profile.yaw_rad = math.radians(YAW_STEP_DEG)
    a = _mark(loop)
    loop.run(6.0, profile)
    phases["yaw"] = Phase(a, _mark(loop))
    return loop, profile, phases


def _alt_gain_truth(loop: ClosedLoop, ph: Phase, start_index: int) -> np.ndarray:
    z = loop.log.arrays()["truth_pos_local"][:, 2]
    return -(z[ph.s] - z[start_index])


def test_takes_off_to_5_m(flight):
    loop, profile, ph = flight
    start = ph["takeoff"].start
    gain = _alt_gain_truth(loop, ph["takeoff"], start)
    t = np.asarray(loop.log.time_s)[ph["takeoff"].s] - loop.log.time_s[start]
    # 5 m at 1.5 m/s is 3.3 s of climb; within 0.2 m of 5 m (truth) 6 s after arming and after.
    settled = t > 6.0
    assert np.abs(gain[settled] - HOVER_ALT_M).max() < 0.2
    assert gain.max() < HOVER_ALT_M + 0.4  # overshoot
    hover_gain = _alt_gain_truth(loop, ph["hover"], start)
    assert np.abs(hover_gain - HOVER_ALT_M).max() < 0.2


def test_estimator_tracks_truth_in_flight(flight):
    loop, _, ph = flight
    lg = loop.log.arrays()
    s = slice(ph["takeoff"].start, ph["yaw"].stop)
    att_err = np.degrees([quat.rotation_angle_rad(a, b) for a, b in zip(lg["est_quat"][s], lg["truth_quat"][s])])
    assert att_err.max() < 2.0
    pos_err = np.linalg.norm(lg["est_pos"][s] - lg["truth_pos_local"][s], axis=1)
    assert pos_err.max() < 0.5
    assert all(lg["converged"][s])


def test_hover_holds_position(flight):
    """Arm at rest, still air. In the estimator's frame (what the controller can act on) the vehicle
    stays within 0.1 m of the setpoint; against truth it also follows the GPS receiver's wander
    (random walk 0.02 m/sqrt(s)), so the truth bound here is looser; the 0.1 m truth hold is
    test_still_air_hold_within_0_1_m."""
    loop, profile, ph = flight
    lg = loop.log.arrays()
    s = ph["hover"].s
    est_dev = lg["est_pos"][s] - profile.start - np.array([0.0, 0.0, -HOVER_ALT_M])
    assert np.linalg.norm(est_dev[:, :2], axis=1).max() < 0.1
    assert np.abs(est_dev[:, 2]).max() < 0.1
    truth = lg["truth_pos_local"][s]
    dev = np.linalg.norm(truth - truth.mean(axis=0), axis=1)
    assert math.sqrt(float(np.mean(dev**2))) < 0.06
    assert dev.max() < 0.15


def test_step_response_north(flight):
    loop, profile, ph = flight
    lg = loop.log.arrays()
    s = ph["step"].s
    x0 = lg["est_pos"][ph["step"].start - 1, 0]
    x = lg["est_pos"][s, 0] - x0
    t = lg["time_s"][s] - lg["time_s"][ph["step"].start]
    rise = t[np.argmax(x >= 0.9 * STEP_NORTH_M)]
    assert x.max() >= 0.9 * STEP_NORTH_M
    assert rise < 4.0
    # A raw 2 m step (the navigator never sends one: it slides the setpoint): overshoot < 25 %.
    assert x.max() < 1.25 * STEP_NORTH_M
    assert np.abs(x[t > 5.0] - STEP_NORTH_M).max() < 0.1
    # No cross-coupling into east or height worth the name.
    assert np.abs(lg["est_pos"][s, 1] - lg["est_pos"][ph["step"].start - 1, 1]).max() < 0.1
    assert np.abs(lg["est_pos"][s, 2] - profile.target[2]).max() < 0.1


def test_yaw_step_90_deg(flight):
    """Heading 0 -> 90 deg (east): reached within 3 deg in 3 s without losing the position (the
    estimator's heading is checked with the whole attitude in test_estimator_tracks_truth_in_flight)."""
    loop, profile, ph = flight
    lg = loop.log.arrays()
    s = ph["yaw"].s
    yaw = np.degrees([quat.yaw_of(q) for q in lg["truth_quat"][s]])
    t = lg["time_s"][s] - lg["time_s"][ph["yaw"].start]
    assert np.abs(yaw[t > 3.0] - YAW_STEP_DEG).max() < 3.0
    assert yaw.max() < YAW_STEP_DEG + 5.0
    assert np.linalg.norm(lg["est_pos"][s] - profile.target, axis=1).max() < 0.2


def _tilt_deg(quats: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip([quat.to_matrix(q)[2, 2] for q in quats], -1.0, 1.0)))


def test_hover_through_working_condition_2_stays_stable(flight):
    loop, profile, ph = flight
    lg = loop.log.arrays()
    s = ph["wrist"].s
    dev = np.linalg.norm(lg["est_pos"][s] - profile.target, axis=1)
    truth_dev = np.linalg.norm(lg["truth_pos_local"][s] - lg["truth_pos_local"][s].mean(axis=0), axis=1)
    tilt = _tilt_deg(lg["truth_quat"][s])
    assert dev.max() < 0.15
    assert truth_dev.max() < 0.2
    assert tilt.max() < 3.0
    # No growth: the second half is not worse than the first by more than half.
    half = len(dev) // 2
    assert dev[half:].max() < 1.5 * dev[:half].max() + 0.02
    assert loop.plant.warnings() == {}


@pytest.fixture(scope="module", params=[0, 1], ids=["pid", "eso"])
def still_air(request, vehicle):
    gps = GpsConfig(
        eph_initial_m=0.8, epv_initial_m=1.2, horizontal_random_walk_m_rt_s=0.0, vertical_random_walk_m_rt_s=0.0
    )
    loop = ClosedLoop(
        vehicle,
        seed=5,
        sensors=SensorsConfig(gps=gps),
        overrides={"ATDM_ESO_EN": float(request.param), "EKF2_REQ_GPS_H": 2.0},
    )
    _converge(loop, 6.0)
    loop.armed = True
    profile = Profile(loop.est, loop.params.get("MPC_TKO_SPEED"))
    loop.run(8.0, profile)
    a = _mark(loop)
    loop.run(8.0, profile)
    hover = Phase(a, _mark(loop))
    wrist = _fly_motion(loop, profile, motions.working_condition_2(), 10.0)
    return request.param, loop, hover, wrist


def test_still_air_hold_within_0_1_m(still_air):
    """The issue's requirement, against TRUTH: arm at rest, still air, the vehicle stays within 0.1 m
    of where it hovers (the truth's mean position over the 8 s window)."""
    _, loop, hover, _ = still_air
    truth = loop.log.arrays()["truth_pos_local"][hover.s]
    dev = np.linalg.norm(truth - truth.mean(axis=0), axis=1)
    assert dev.max() < 0.1


def test_still_air_working_condition_2_bounded(still_air):
    _, loop, _, wrist = still_air
    lg = loop.log.arrays()
    truth = lg["truth_pos_local"][wrist.s]
    dev = np.linalg.norm(truth - truth.mean(axis=0), axis=1)
    assert dev.max() < 0.15
    assert _tilt_deg(lg["truth_quat"][wrist.s]).max() < 3.0


def test_commander_takeoff_land_and_auto_disarm(vehicle):
    """The flight core as the app runs it (commander + navigator + estimator + controller): arming
    is refused with the estimator's reason before convergence, then take-off to MIS_TAKEOFF_ALT,
    land, auto-disarm, on the ground within 1 m of where it took off (truth)."""
    from atdm_sitl.autopilot import commander as cm
    from atdm_sitl.autopilot.commands import (
        CMD_COMPONENT_ARM_DISARM,
        CMD_NAV_LAND,
        CMD_NAV_TAKEOFF,
        RESULT_ACCEPTED,
        RESULT_TEMPORARILY_REJECTED,
        CommandRequest,
        LandedState,
    )

    gps = GpsConfig(eph_initial_m=0.8, epv_initial_m=1.2)
    loop = ClosedLoop(vehicle, seed=9, sensors=SensorsConfig(gps=gps), overrides={"EKF2_REQ_GPS_H": 2.0})
    commander = cm.Commander(loop.params)
    loop.commander = commander
    loop.run(0.2)
    refused = commander.handle_command(CommandRequest(CMD_COMPONENT_ARM_DISARM, 1.0, 0.0))
    assert refused.result == RESULT_TEMPORARILY_REJECTED
    assert refused.text.startswith("Arming denied: attitude not converged")
    _converge(loop, 6.0)
    loop.run(0.2)  # the commander sets home on a converged estimate
    start = loop.truth.position_ned_m.copy()
    arm = CommandRequest(CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
    assert commander.handle_command(arm).result == RESULT_ACCEPTED
    assert commander.handle_command(CommandRequest(CMD_NAV_TAKEOFF)).result == RESULT_ACCEPTED
    loop.run(6.0)
    climbed = -(loop.truth.position_ned_m[2] - start[2])
    assert climbed == pytest.approx(loop.params.get("MIS_TAKEOFF_ALT"), abs=0.3)
    assert commander.status().landed_state is LandedState.IN_AIR
    assert commander.handle_command(CommandRequest(CMD_NAV_LAND)).result == RESULT_ACCEPTED
    for _ in range(150):
        loop.run(0.1)
        if not commander.armed:
            break
    assert not commander.armed
    assert loop.truth.on_ground
    assert np.linalg.norm(loop.truth.position_ned_m[:2] - start[:2]) < 1.0


def _elbow_step_deviation(vehicle, eso: int) -> tuple[float, float]:
    gps = GpsConfig(
        eph_initial_m=0.8, epv_initial_m=1.2, horizontal_random_walk_m_rt_s=0.0, vertical_random_walk_m_rt_s=0.0
    )
    loop = ClosedLoop(
        vehicle, seed=5, sensors=SensorsConfig(gps=gps), overrides={"ATDM_ESO_EN": float(eso), "EKF2_REQ_GPS_H": 2.0}
    )
    _converge(loop, 6.0)
    loop.armed = True
    profile = Profile(loop.est, loop.params.get("MPC_TKO_SPEED"))
    loop.run(8.0, profile)
    a = _mark(loop)
    elbow_min = loop.vehicle.arm.joints.lower_rad[0]
    loop.plant.set_arm_targets(np.array([elbow_min, 0.0, 0.0, 0.0]))  # elbow from stowed (pi/4) to -pi/4
    loop.run(5.0, profile)
    lg = loop.log.arrays()
    dev = np.linalg.norm(lg["est_pos"][a:] - profile.target, axis=1)
    return float(dev.max()), float(_tilt_deg(lg["truth_quat"][a:]).max())


def test_disturbance_observer_rejects_the_arms_elbow_step(vehicle):
    """The elbow swings 90 deg (through the tendons) while hovering: the system COM moves and the arm's
    reaction hits the UAV. The observers cancel it much better than the PID cascade's integrators."""
    dev_pid, tilt_pid = _elbow_step_deviation(vehicle, 0)
    dev_eso, tilt_eso = _elbow_step_deviation(vehicle, 1)
    assert dev_eso < 0.15
    assert dev_eso < 0.5 * dev_pid
    assert tilt_eso < 10.0 and tilt_pid < 15.0


def _wc3_deviation(vehicle, variant: str) -> tuple[float, float, float, float]:
    gps = GpsConfig(eph_initial_m=0.8, epv_initial_m=1.2)
    loop = ClosedLoop(
        vehicle, variant=variant, seed=5, sensors=SensorsConfig(gps=gps), overrides={"EKF2_REQ_GPS_H": 2.0}
    )
    _converge(loop, 6.0)
    loop.armed = True
    profile = Profile(loop.est, loop.params.get("MPC_TKO_SPEED"))
    loop.run(7.0, profile)
    ph = _fly_motion(loop, profile, motions.working_condition_3(), 20.0)
    lg = loop.log.arrays()
    dev = np.linalg.norm(lg["est_pos"][ph.s] - profile.target, axis=1)
    half = len(dev) // 2
    assert loop.plant.warnings() == {}
    return (
        float(dev.max()),
        float(dev[:half].max()),
        float(dev[half:].max()),
        float(_tilt_deg(lg["truth_quat"][ph.s]).max()),
    )


def test_working_condition_3_both_arms_stable_atdm_disturbs_less(vehicle):
    """Elbow (5 s) and wrist (10 s) at the paper's amplitudes while hovering (default parameters:
    observers on): both arms stay stable, and the ATDM arm (actuators on the base) moves the vehicle
    less than the serial arm (actuators in the links) — the paper's point."""
    atdm, atdm_first, atdm_second, atdm_tilt = _wc3_deviation(vehicle, "atdm")
    serial, serial_first, serial_second, serial_tilt = _wc3_deviation(vehicle, "serial")
    assert atdm < 0.25 and atdm_tilt < 4.0
    assert serial < 0.7 and serial_tilt < 10.0
    for first, second in ((atdm_first, atdm_second), (serial_first, serial_second)):
        assert second < 1.3 * first + 0.02  # no growth from one period to the next
    assert atdm < 0.5 * serial
