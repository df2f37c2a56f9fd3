"""Estimation on the REAL sensor models fed by the REAL plant (vehicle at rest on its gear, motors
off): alignment, convergence with reasons, and tracking of the ground truth. In-flight tracking is
checked in test_ap_closed_loop.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support.ap_harness import ClosedLoop, decode_frame

from atdm_sitl import rotations as quat
from atdm_sitl.autopilot import estimation
from atdm_sitl.autopilot.estimation.estimator import magnetic_declination_rad
from atdm_sitl.autopilot.interfaces import SensorFrame
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore

#: The simulated receiver reaches EKF2_REQ_EPH = 3 m after 4 s * ln(24.2 / 2.2) = 9.6 s (sensors/gps.py);
#: the checks must then hold for EKF2_REQ_GPS_H = 10 s: convergence at ~20 s, asserted by 23 s.
CONVERGED_BY_S = 23.0


@pytest.fixture(scope="module")
def ground_run(vehicle):
    loop = ClosedLoop(vehicle, seed=7)
    reasons: list[tuple[float, str]] = []

    def record(cl: ClosedLoop) -> None:
        reasons.append((cl.est.time_us * 1e-6, cl.est.reason))

    loop.run(26.0, on_tick=record)
    return loop, reasons


def test_refuses_with_reasons_until_converged(ground_run):
    loop, reasons = ground_run
    texts = [r for _, r in reasons]
    assert texts[0].startswith("attitude not converged")
    assert any(r.startswith("gps: eph") and "> 3.0 m" in r for r in texts)
    assert any(r.startswith("gps: checks passing for") for r in texts)
    converged = np.asarray(loop.log.converged)
    first = int(np.argmax(converged))
    assert converged[first]
    t_first = loop.log.time_s[first]
    assert 15.0 < t_first < CONVERGED_BY_S
    assert not any(converged[:first])
    assert all(r == "" for t, r in reasons if t > t_first)  # stays converged at rest
    h = loop.est.health
    assert all(
        (h.gyro_ok, h.accel_ok, h.mag_ok, h.baro_ok, h.gps_ok, h.attitude_ok, h.local_position_ok, h.global_position_ok)
    )


def test_tracks_truth_at_rest(ground_run):
    loop, _ = ground_run
    lg = loop.log.arrays()
    after_align = lg["time_s"] > 1.0
    att_err = np.degrees(
        [quat.rotation_angle_rad(a, b) for a, b in zip(lg["est_quat"][after_align], lg["truth_quat"][after_align])]
    )
    assert att_err.max() < 2.0
    conv = lg["converged"]
    pos_err = np.linalg.norm(lg["est_pos"][conv] - lg["truth_pos_local"][conv], axis=1)
    assert pos_err.max() < 0.5
    vel_err = np.linalg.norm(lg["est_vel"][conv] - lg["truth_vel"][conv], axis=1)
    assert vel_err.max() < 0.1


def test_origin_is_where_the_vehicle_stands(ground_run, vehicle):
    loop, _ = ground_run
    o = loop.est.origin
    assert o is not None
    env = vehicle.environment
    truth = loop.sensors.geodetic.exact(loop.truth.position_ned_m)
    # The origin is one GPS fix: within a few of its eph of the truth when it was taken.
    assert abs(o.lat_deg - truth.lat_deg) * 111_000 < 1.0
    assert abs(o.lon_deg - truth.lon_deg) * 111_000 * math.cos(math.radians(env.home_lat_deg)) < 1.0
    assert abs(o.alt_msl_m - truth.alt_m) < 1.5


def test_declination_is_the_wmm_value_at_home(vehicle):
    env = vehicle.environment
    # WMM2025 at Zurich for 2026.0: about 3.5 deg east (NOAA's calculator gives 3 deg 33').
    assert math.degrees(magnetic_declination_rad(env.home_lat_deg, env.home_lon_deg, env.home_alt_m)) == pytest.approx(
        3.55, abs=0.1
    )


def test_without_gps_the_estimator_never_converges(vehicle):
    """Drop every GPS sample: attitude converges, position never does, and the reason says GPS."""
    loop = ClosedLoop(vehicle, seed=3)
    est = estimation.Estimator(vehicle, loop.params)  # a second estimator that never sees GPS
    last = None
    for _ in range(int(3.0 / loop.dt_s)):
        truth = loop.plant.truth()
        f = decode_frame(loop.sensors.sample(truth))
        last = est.update(
            SensorFrame(
                f.time_us,
                f.accel_frd_m_s2,
                f.gyro_frd_rad_s,
                f.mag_frd_gauss,
                f.baro_pressure_hpa,
                f.baro_temperature_c,
                f.baro_pressure_alt_m,
                None,
            )
        )
        loop.plant.step(loop.steps_per_tick)
    assert last is not None and not last.converged
    assert last.health.attitude_ok and not last.health.local_position_ok
    assert last.reason == "gps: no fix"
    assert last.origin is None


def test_a_deferred_filter_step_reaches_the_output_one_frame_later_and_nothing_else_changes(vehicle):
    """The app's order (update with defer_filter, reply, complete): the filter and the output predictor
    are the same as with the fusion at once, seen one IMU period later. Real plant and sensors at rest."""
    loop = ClosedLoop(vehicle, seed=4)
    at_once = estimation.Estimator(vehicle, loop.params)
    deferred = estimation.Estimator(vehicle, loop.params)
    previous_updated = False
    filter_frames = compared = 0
    for k in range(int(4.0 / loop.dt_s)):
        frame = decode_frame(loop.sensors.sample(loop.plant.truth()))
        a = at_once.update(frame)
        b = deferred.update(frame, defer_filter=True)
        if k * loop.dt_s > 1.0:  # aligned (ATDM_EKF_ALIGN 0.5 s; the alignment itself is never deferred)
            assert b.local_position_updated == previous_updated  # the flag follows the step, one frame late
            if not a.local_position_updated:  # no step due now: both outputs carry the same corrections
                for name in ("position_ned_m", "velocity_ned_m_s", "quat_ned_frd", "angular_velocity_frd_rad_s"):
                    np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
                compared += 1
            else:
                filter_frames += 1
        previous_updated = a.local_position_updated
        deferred.complete()
        deferred.complete()  # idempotent: nothing left
        loop.plant.step(loop.steps_per_tick)
    assert filter_frames > 300 and compared > 300


def test_time_must_increase(vehicle):
    est = estimation.Estimator(vehicle, ParamStore((*NAVIGATION_PARAMS, *estimation.PARAMS)))
    frame = SensorFrame(1000, np.array([0.0, 0.0, -9.8]), np.zeros(3))
    est.update(frame)
    with pytest.raises(ValueError, match="increase"):
        est.update(frame)


def test_missing_parameters_fail_fast(vehicle):
    with pytest.raises(KeyError, match="EKF2_GPS_DELAY"):
        estimation.Estimator(vehicle, ParamStore(NAVIGATION_PARAMS))


def _synthetic_run(vehicle, delay_ms: float) -> tuple[float, float]:
    """A noise-free vehicle at the lowest seam (SensorFrames built here): level, at rest 3 s, then
    1 m/s^2 north for 2 s and 2 m/s north for 4 s. The GPS reports each position 120 ms late.
    Returns the largest |estimated - true| north position error over the last 2 s, and the same
    for velocity."""
    from atdm_sitl.autopilot.geo import ned_to_geo
    from atdm_sitl.autopilot.interfaces import GpsSample
    from atdm_sitl.sensors.mag import earth_field_ned_gauss

    store = ParamStore((*NAVIGATION_PARAMS, *estimation.PARAMS))
    assert store.set("EKF2_GPS_DELAY", delay_ms) and store.set("EKF2_REQ_GPS_H", 0.5)
    est = estimation.Estimator(vehicle, store)
    env = vehicle.environment
    field = earth_field_ned_gauss(env, 2026.0)
    g = env.gravity_m_s2
    dt_us, gps_every, lag_us = 4000, 25, 120_000

    def truth(t_us: int) -> tuple[float, float, float]:
        t = t_us * 1e-6
        if t < 3.0:
            return 0.0, 0.0, 0.0
        if t < 5.0:
            return 0.5 * (t - 3.0) ** 2, t - 3.0, 1.0
        return 2.0 + 2.0 * (t - 5.0), 2.0, 0.0

    errors_p, errors_v = [], []
    for k in range(1, int(9.0e6 / dt_us) + 1):
        t_us = k * dt_us
        x, v, a = truth(t_us)
        gps = None
        if k % gps_every == 0 and t_us > lag_us:
            xm, vm, _ = truth(t_us - lag_us)
            lat, lon = ned_to_geo(env.home_lat_deg, env.home_lon_deg, xm, 0.0)
            gps = GpsSample(t_us, lat, lon, env.home_alt_m, np.array([vm, 0.0, 0.0]), 0.8, 1.2, 3, 12)
        frame = SensorFrame(
            t_us, np.array([a, 0.0, -g]), np.zeros(3), field if k % 2 == 0 else None, 955.7, 11.8, env.home_alt_m, gps
        )
        out = est.update(frame)
        if t_us > 7.0e6:
            errors_p.append(abs(out.position_ned_m[0] - x))
            errors_v.append(abs(out.velocity_ned_m_s[0] - v))
    assert out.converged, out.reason
    return max(errors_p), max(errors_v)


def test_gps_delay_is_compensated(vehicle):
    """With EKF2_GPS_DELAY matching the receiver the estimate is the CURRENT position; ignoring the
    delay it lags by about speed x delay (2 m/s x 0.12 s = 0.24 m)."""
    pos_err, vel_err = _synthetic_run(vehicle, 120.0)
    assert pos_err < 0.03 and vel_err < 0.02
    pos_err_ignored, _ = _synthetic_run(vehicle, 0.0)
    assert pos_err_ignored > 0.15


def test_bias_estimator_learns_an_offset_and_gates_outliers():
    """The one-state offset filter behind the secondary height source: a 0.5 m offset seen through
    0.1 m white noise at 50 Hz is learnt within a few of its ~6 s time constants; a 5 m outlier is
    refused and leaves the estimate alone; the variance never exceeds the measurement's."""
    from atdm_sitl.autopilot.estimation.bias_estimator import BiasEstimator

    rng = np.random.default_rng(3)
    est = BiasEstimator()
    est.reset(0.0, 0.01)
    for _ in range(50 * 30):
        est.predict(0.02, 0.01)
        assert est.variance <= 0.01
        est.fuse(0.5 + 0.1 * rng.standard_normal(), 0.01)
    assert est.bias == pytest.approx(0.5, abs=0.05)
    before = est.bias
    assert not est.fuse(5.0, 0.01)
    assert est.bias == before
    assert est.last_test_ratio > 1.0


def _random_covariance(rng) -> np.ndarray:
    a = rng.normal(size=(15, 15))
    return a @ a.T + 15 * np.eye(15)


def test_compiled_covariance_prediction_is_the_dense_product():
    """The compiled prediction (sparse over Phi's non-zero pattern) equals Phi P Phi^T + Q done
    densely, for a random attitude, delta velocity and delta angle: a Phi entry outside the pattern
    would be missed and show here."""
    from atdm_sitl.autopilot.estimation.ekf import ErrorStateKalmanFilter, ProcessNoise, _quat_rows_scalar

    rng = np.random.default_rng(3)
    ekf = ErrorStateKalmanFilter(9.81)
    q = rng.normal(size=4)
    ekf.initialise(q / np.linalg.norm(q), np.full(15, 0.1))
    ekf.covariance[:] = _random_covariance(rng)
    p0 = ekf.covariance.copy()
    da, dv = tuple(rng.normal(scale=0.01, size=3)), tuple(rng.normal(scale=0.1, size=3))
    ekf.predict(da, dv, 0.008, ProcessNoise(0.35, 0.015, 0.1, 0.001))
    phi = ekf._phi.copy()
    assert np.count_nonzero(phi) > 40  # the attitude-dependent entries were written
    ptr, col = ekf._nz_ptr, ekf._nz_col
    covered = np.zeros((15, 15), dtype=bool)
    for i in range(15):
        covered[i, col[ptr[i] : ptr[i + 1]]] = True
    assert not np.any((phi != 0) & ~covered)
    expected = phi @ p0 @ phi.T + np.diag(ekf._q_diag)
    np.testing.assert_allclose(ekf.covariance, 0.5 * (expected + expected.T), rtol=1e-12, atol=1e-12)
    assert np.array_equal(ekf.covariance, ekf.covariance.T)
    assert _quat_rows_scalar(ekf.quat) == ekf.rot


def test_compiled_fusions_are_the_kalman_update():
    """fuse_state / fuse_sparse against the textbook scalar update K = P H^T / (H P H^T + R),
    P - K H P, dx = K innovation; and an innovation outside the gate changes nothing."""
    from atdm_sitl.autopilot.estimation.ekf import ErrorStateKalmanFilter

    rng = np.random.default_rng(4)
    for h_entries in (((4,), (1.0,)), ((7, 8), (0.3, -1.2))):
        ekf = ErrorStateKalmanFilter(9.81)
        ekf.initialise((1.0, 0.0, 0.0, 0.0), np.full(15, 0.1))
        ekf.covariance[:] = _random_covariance(rng)
        p0 = ekf.covariance.copy()
        h = np.zeros(15)
        h[list(h_entries[0])] = h_entries[1]
        innovation, variance = 0.7, 2.0
        s = h @ p0 @ h + variance
        k = p0 @ h / s
        pos0 = list(ekf.pos)
        if len(h_entries[0]) == 1:
            res = ekf.fuse_state(h_entries[0][0], innovation, variance, 10.0)
        else:
            res = ekf.fuse_sparse(*h_entries, innovation, variance, 10.0)
        assert res.accepted and res.test_ratio == pytest.approx(innovation**2 / (s * 100.0))
        np.testing.assert_allclose(ekf.covariance, p0 - np.outer(k, h @ p0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(ekf.pos) - pos0, (k * innovation)[:3], rtol=1e-12, atol=1e-15)
        p1 = ekf.covariance.copy()
        rejected = ekf.fuse_state(0, 1e3, 1e-6, 1.0)
        assert not rejected.accepted and np.array_equal(ekf.covariance, p1)
