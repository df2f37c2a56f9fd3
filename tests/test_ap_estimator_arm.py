"""The embedded estimator's accuracy against TRUTH while hovering with the arm reaching out (the
aerial grasp's pose), in still air: the real MuJoCo plant and sensor models, estimator and controller
in process (tests/support/ap_harness.py); truth is only compared with, never fed back.

Seed 0 is the IMU noise realisation whose accelerometer bias walks ~0.07 m/s^2 vertically within a
minute: with the filter's bias random walk at PX4's 0.003 (30x slower than the simulated sensor's),
the vertical bias lagged, and the persistent vertical velocity innovation drove the unobservable
tilt / horizontal-bias pair apart exponentially (tilt estimate 2 deg off 35 s after the arm moved,
5 deg with the yaw-coupled heading Jacobian; see estimation/parameters.py, EKF2_ACC_B_NOISE).

Arming waits on the ground until ARM_AT_S, as the aerial grasp does (it arms ~10 s in; home is the
estimate at that instant). With the baro as the height reference the estimate carries the baro's
noise (10 cm white, smoothed to +-2-4 cm) and drift, and the reference instant takes one sample of
that: the hover height came out 5.5 cm high when armed at convergence (2.5 s in; the height estimate
then sat 3.8 cm off the later ground average), 0.1 cm when armed at 10 s, -3.0 cm with IMU seed 1.
GPS height as the reference on an RTK receiver takes that out (seeds 0-2: |mean| <= 0.6 cm, max 2.3 cm).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.ap_harness import ClosedLoop

from atdm_sitl.autopilot.interfaces import Setpoint
from atdm_sitl.rotations import to_matrix
from atdm_sitl.scenarios.scenario import load_scenario
from atdm_sitl.sensors.gps import GpsConfig
from atdm_sitl.sensors.suite import SensorsConfig

#: The aerial grasp's nominal reach (missions/grasp_tuning.py nominal_angles_rad): elbow 0.5 rad,
#: wrist bent -0.5 rad; the tips 0.33 m ahead of and 0.84 m below the vehicle.
REACH_RAD = np.array([0.5, 0.0, -0.5, 0.0])
HOVER_M = 3.0
MEASURE_S = 35.0
ARM_AT_S = 10.0


def _tilt_error_deg(est_q: np.ndarray, truth_q: np.ndarray) -> np.ndarray:
    """Angle between the estimated and the true body z axes (the tilt part of the attitude error)."""
    ze = np.array([to_matrix(q)[:, 2] for q in est_q])
    zt = np.array([to_matrix(q)[:, 2] for q in truth_q])
    return np.degrees(np.arccos(np.clip(np.sum(ze * zt, axis=1), -1.0, 1.0)))


def _reach_hover(vehicle, sensors: SensorsConfig, overrides: dict[str, float]):
    loop = ClosedLoop(vehicle, seed=0, sensors=sensors, overrides={"EKF2_REQ_GPS_H": 2.0, **overrides})
    while loop.est is None or not loop.est.converged:
        loop.run(0.1)
        assert loop.plant.time_s < 10.0, loop.est.reason
    loop.run(ARM_AT_S - loop.plant.time_s)
    ground = len(loop.log.time_s) - 1
    loop.armed = True
    target = loop.est.position_ned_m + np.array([0.0, 0.0, -HOVER_M])
    setpoint = lambda est: Setpoint(est.time_us, target)
    loop.run(8.0, setpoint)
    loop.plant.set_arm_targets(REACH_RAD)
    loop.run(5.0, setpoint)
    start = len(loop.log.time_s)
    loop.run(MEASURE_S, setpoint)
    assert loop.plant.warnings() == {}
    return loop, ground, start


@pytest.fixture(scope="module")
def reach_hover(vehicle):
    # GPS without random walk (white noise only, converged from power-on), as the still-air tests;
    # the default height reference (baro, GPS height fused with its offset estimated).
    gps = GpsConfig(
        eph_initial_m=0.8, epv_initial_m=1.2, horizontal_random_walk_m_rt_s=0.0, vertical_random_walk_m_rt_s=0.0
    )
    return _reach_hover(vehicle, SensorsConfig(gps=gps), {})


@pytest.fixture(scope="module")
def reach_hover_rtk(vehicle):
    """The aerial grasp's RTK receiver with GPS as the height reference and the GPS noise floor
    lowered to what the receiver reports (PX4 RTK practice), the baro's offset estimated."""
    sensors = load_scenario("grasp").sensors
    return _reach_hover(vehicle, sensors, {"EKF2_HGT_REF": 1.0, "EKF2_GPS_P_NOISE": 0.02})


def _height_error_m(run) -> np.ndarray:
    """Height above the arming point, estimate minus truth (the local frame's origin altitude comes
    from a GPS fix and is not what the arm or the flight control see)."""
    loop, ground, start = run
    lg = loop.log.arrays()
    est_up = -(lg["est_pos"][start:, 2] - lg["est_pos"][ground, 2])
    truth_up = -(lg["truth_pos_local"][start:, 2] - lg["truth_pos_local"][ground, 2])
    assert truth_up.mean() == pytest.approx(HOVER_M, abs=0.05)  # hovering where it was sent
    return est_up - truth_up


def test_tilt_estimate_within_1_5_deg_with_the_arm_out(reach_hover):
    loop, _, start = reach_hover
    lg = loop.log.arrays()
    assert np.allclose(loop.plant.arm_state().angles_rad, REACH_RAD, atol=0.02)  # the arm is out
    err = _tilt_error_deg(lg["est_quat"][start:], lg["truth_quat"][start:])
    # Measured 0.2 deg mean, 0.5 deg max over the 35 s (was 2 deg and growing with PX4's bias noise).
    assert err.max() < 1.5
    assert err.mean() < 0.75


def test_altitude_estimate_with_the_arm_out(reach_hover):
    """Baro-referenced height (the default). Measured 0.1 cm mean, 4.3 cm max over the window for
    this seed (stowed arm the same within 0.1 cm); -3.0 / 6.0 cm with IMU seed 1: the bound is what
    the baro's noise allows, not this realisation (see the module docstring)."""
    err = _height_error_m(reach_hover)
    assert abs(err.mean()) < 0.04
    assert np.abs(err).max() < 0.08


def test_altitude_estimate_follows_rtk_height(reach_hover_rtk):
    """GPS-referenced height on the grasp's RTK receiver: measured 0.4 cm mean, 2.3 cm max, stowed the same (seeds 1
    and 2: -0.0 / 1.7 cm and -0.6 / 2.0 cm)."""
    loop, _, _ = reach_hover_rtk
    assert np.allclose(loop.plant.arm_state().angles_rad, REACH_RAD, atol=0.02)
    err = _height_error_m(reach_hover_rtk)
    assert abs(err.mean()) < 0.015
    assert np.abs(err).max() < 0.035


def test_heading_estimate_holds_with_the_arm_out(reach_hover):
    """No drift of the heading error over the window (it drifted with the tilt mode before)."""
    loop, _, start = reach_hover
    lg = loop.log.arrays()

    def yaw(q: np.ndarray) -> float:
        w, x, y, z = q
        return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))

    err = np.degrees(np.unwrap([yaw(a) - yaw(b) for a, b in zip(lg["est_quat"][start:], lg["truth_quat"][start:])]))
    slope = np.polyfit(lg["time_s"][start:], err, 1)[0]
    # Measured (arming at ARM_AT_S): a bounded wander within +-0.4 deg (70 s: slope -0.008 deg/s),
    # -0.021 deg/s fitted over this 35 s window; the drift this guards against was 0.03 deg/s and
    # growing, which the max bound (1.05 deg after 35 s) also catches.
    assert abs(slope) < 0.025  # deg/s
    assert np.abs(err).max() < 1.0
