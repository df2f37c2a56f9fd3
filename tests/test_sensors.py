"""Sensor models: signs, units, rates, noise statistics, delays, WMM and ISA reference values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from atdm_sitl.plant.state import VehicleTruth
from atdm_sitl.rotations import from_matrix, matrix_from_euler_zyx
from atdm_sitl.sensors.baro import isa_pressure_altitude_m, isa_pressure_hpa, isa_temperature_degc
from atdm_sitl.sensors.geodetic import GeodeticFrame
from atdm_sitl.sensors.imu import ImuConfig
from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite

G = 9.80665


def truth_at(
    time_us: int, *, position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0)
) -> VehicleTruth:
    rot = matrix_from_euler_zyx(*rpy)
    specific_force = rot.T @ np.array([0.0, 0.0, -G])  # at rest: minus gravity, in the body
    return VehicleTruth(
        time_us,
        np.array(position, float),
        np.array(velocity, float),
        np.zeros(3),
        from_matrix(rot),
        np.array(rates, float),
        specific_force,
        True,
    )


def run(suite: SensorSuite, seconds: float, start_s: float = 0.0, **kw) -> list:
    tick = suite.tick_us
    k0 = int(round(start_s * 1e6 / tick))
    return [suite.sample(truth_at((k0 + k) * tick, **kw)) for k in range(1, int(seconds * 1e6 / tick) + 1)]


@pytest.fixture
def suite(vehicle) -> SensorSuite:
    return SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(7))


def test_accelerometer_reads_minus_gravity_at_rest_level_and_rolled(vehicle):
    level = run(SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(1)), 2.0)
    mean = np.mean([f.imu.accel_frd_m_s2 for f in level], axis=0)
    np.testing.assert_allclose(mean, [0.0, 0.0, -G], atol=0.02)
    # Rolled right by 90 deg, body +y points down: the accelerometer reads -g along +y.
    rolled = run(
        SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(2)), 1.0, rpy=(math.pi / 2, 0.0, 0.0)
    )
    mean = np.mean([f.imu.accel_frd_m_s2 for f in rolled], axis=0)
    np.testing.assert_allclose(mean, [0.0, -G, 0.0], atol=0.03)


def test_gyro_reads_body_rates(vehicle):
    frames = run(
        SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(3)), 2.0, rates=(0.1, -0.2, 0.3)
    )
    np.testing.assert_allclose(np.mean([f.imu.gyro_frd_rad_s for f in frames], axis=0), [0.1, -0.2, 0.3], atol=2e-3)


def test_imu_white_noise_matches_the_density(vehicle):
    cfg = SensorsConfig(imu=ImuConfig(accel_bias_random_walk_m_s3_rt_hz=0.0, gyro_bias_random_walk_rad_s2_rt_hz=0.0))
    frames = run(SensorSuite(cfg, vehicle.environment, np.random.default_rng(4)), 8.0)
    acc = np.array([f.imu.accel_frd_m_s2 for f in frames])
    gyr = np.array([f.imu.gyro_frd_rad_s for f in frames])
    # sigma = density * sqrt(rate): 0.004 * sqrt(250) = 0.0632 m/s^2; 3.394e-4 * sqrt(250) = 5.37e-3 rad/s
    np.testing.assert_allclose(acc.std(axis=0), 0.004 * math.sqrt(250.0), rtol=0.06)
    np.testing.assert_allclose(gyr.std(axis=0), 3.394e-4 * math.sqrt(250.0), rtol=0.06)


def test_bias_random_walk_drifts(vehicle):
    cfg = SensorsConfig(
        imu=ImuConfig(
            accel_noise_density_m_s2_rt_hz=0.0,
            gyro_noise_density_rad_s_rt_hz=0.0,
            gyro_bias_random_walk_rad_s2_rt_hz=1e-2,
            gyro_bias_correlation_time_s=math.inf,
        )
    )
    frames = run(SensorSuite(cfg, vehicle.environment, np.random.default_rng(5)), 4.0)
    gyr = np.array([f.imu.gyro_frd_rad_s for f in frames])
    # A random walk of 1e-2 rad/s/sqrt(s) over 4 s ends ~0.02 rad/s away; the first sample is ~6e-4 off.
    assert np.abs(gyr[-1]).max() > 3 * np.abs(gyr[0]).max()
    steps = np.diff(gyr, axis=0)
    np.testing.assert_allclose(steps.std(), 1e-2 * math.sqrt(0.004), rtol=0.1)


def test_rates_follow_simulation_time(suite):
    frames = run(suite, 2.0)
    assert len(frames) == 500  # IMU 250 Hz
    assert sum(f.mag is not None for f in frames) == pytest.approx(200, abs=1)
    assert sum(f.baro is not None for f in frames) == pytest.approx(100, abs=1)
    assert sum(f.gps is not None for f in frames) == pytest.approx(20 - 1, abs=1)  # the first is 120 ms late


def test_wmm_field_at_zurich(suite, vehicle):
    field = suite.mag.field_ned_gauss
    # WMM2025 at 47.40 N 8.55 E: total ~0.484 G, inclination ~63.5 deg, declination ~3.7 deg east.
    assert 0.47 < np.linalg.norm(field) < 0.50
    assert math.degrees(math.atan2(field[2], math.hypot(field[0], field[1]))) == pytest.approx(63.5, abs=1.0)
    assert math.degrees(math.atan2(field[1], field[0])) == pytest.approx(3.7, abs=1.0)


def test_magnetometer_rotates_the_field_into_the_body(vehicle):
    s = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(8))
    b = s.mag.field_ned_gauss
    frames = run(s, 1.0, rpy=(0.0, 0.0, math.pi / 2))  # nose east: body x = east, body y = south
    mean = np.mean([f.mag.field_frd_gauss for f in frames if f.mag is not None], axis=0)
    np.testing.assert_allclose(mean, [b[1], -b[0], b[2]], atol=2e-3)


def test_isa_reference_values():
    # ICAO standard atmosphere table: 0 m 1013.25 hPa 15 degC; 1000 m 898.76 hPa 8.5 degC; 11000 m 226.32 hPa.
    assert isa_pressure_hpa(0.0) == pytest.approx(1013.25)
    assert isa_pressure_hpa(1000.0) == pytest.approx(898.76, abs=0.05)
    assert isa_temperature_degc(1000.0) == pytest.approx(8.5)
    assert isa_pressure_hpa(11000.0) == pytest.approx(226.32, abs=0.1)
    assert isa_pressure_altitude_m(isa_pressure_hpa(488.0)) == pytest.approx(488.0, abs=1e-6)


def test_barometer_at_home_altitude_and_climbing(vehicle):
    s = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(9))
    ground = [f.baro for f in run(s, 2.0) if f.baro is not None]
    assert np.mean([b.pressure_hpa for b in ground]) == pytest.approx(955.98, abs=0.02)
    assert np.mean([b.temperature_degc for b in ground]) == pytest.approx(11.83, abs=0.01)
    assert np.mean([b.pressure_altitude_m for b in ground]) == pytest.approx(488.0, abs=0.2)
    up = [f.baro for f in run(s, 1.0, start_s=2.0, position=(0.0, 0.0, -10.0)) if f.baro is not None]
    # 10 m up: about 1.13 hPa less (dp/dh = -rho g = -1.13 hPa per 10 m at 488 m).
    assert np.mean([b.pressure_hpa for b in up]) == pytest.approx(955.98 - 1.13, abs=0.03)
    assert np.mean([b.pressure_altitude_m for b in up]) == pytest.approx(498.0, abs=0.2)


def test_gps_is_delayed_and_tracks_position(vehicle):
    s = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(10))
    frame = GeodeticFrame(vehicle.environment)
    fixes = []
    for k in range(1, 40 * 250):
        t_us = k * s.tick_us
        north = 2.0 * t_us * 1e-6  # flying north at 2 m/s
        f = s.sample(truth_at(t_us, position=(north, 0.0, -5.0), velocity=(2.0, 0.0, 0.0)))
        if f.gps is not None:
            fixes.append(f.gps)
    assert all(g.time_us - g.measured_time_us == pytest.approx(120_000, abs=4000) for g in fixes)
    late = fixes[-50:]  # converged: error within a few decimetres of the truth at the *measured* time
    for g in late:
        want = frame.exact(np.array([2.0 * g.measured_time_us * 1e-6, 0.0, -5.0]))
        north_err = (g.lat_deg - want.lat_deg) * 111_200.0
        assert abs(north_err) < 1.0
        assert abs(g.alt_m - want.alt_m) < 1.5
        assert g.velocity_ned_m_s[0] == pytest.approx(2.0, abs=0.25)


def test_gps_accuracy_converges_from_large_to_about_one_metre(vehicle):
    s = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(11))
    fixes = [f.gps for f in run(s, 30.0) if f.gps is not None]
    assert fixes[0].eph_m > 15.0 and fixes[0].epv_m > 25.0
    assert 0.6 < fixes[-1].eph_m < 1.0 and fixes[-1].epv_m < 1.5
    assert all(b.eph_m <= a.eph_m * 1.1 for a, b in zip(fixes, fixes[1:]))


def test_linear_geodetic_agrees_with_pymap3d(vehicle):
    frame = GeodeticFrame(vehicle.environment)
    p = np.array([300.0, -200.0, -50.0])
    exact, lin = frame.exact(p), frame.linear(p)
    assert abs(exact.lat_deg - lin.lat_deg) * 111_200 < 0.01
    assert abs(exact.lon_deg - lin.lon_deg) * 111_200 * math.cos(math.radians(47.4)) < 0.01
    assert abs(exact.alt_m - lin.alt_m) < 0.02


def test_same_seed_same_samples_other_seed_differs(vehicle):
    a = run(SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(5)), 0.2)
    b = run(SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(5)), 0.2)
    c = run(SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(6)), 0.2)
    assert all(np.array_equal(x.imu.accel_frd_m_s2, y.imu.accel_frd_m_s2) for x, y in zip(a, b))
    assert not np.array_equal(a[-1].imu.accel_frd_m_s2, c[-1].imu.accel_frd_m_s2)


def _recursion(rng_seed: int, dim: int, n: int, dt: float, white, density, tau, initial) -> np.ndarray:
    """The noise model sample by sample (b_k = phi b_(k-1) + s w_k), from the draws BlockNoise makes."""
    from atdm_sitl.sensors.noise import GaussMarkov

    rng = np.random.default_rng(rng_seed)
    white, density, tau, initial = (
        np.broadcast_to(np.asarray(x, float), (dim,)) for x in (white, density, tau, initial)
    )
    b = initial * rng.standard_normal(dim) if np.any(initial > 0) else np.zeros(dim)
    out = []
    block = 250
    while len(out) < n:
        draws = rng.standard_normal((block, 2 * dim))
        for row in draws:
            for c in range(dim):  # the per-channel GaussMarkov coefficients, one step at a time
                gm = GaussMarkov(np.random.default_rng(0), 1, float(density[c]), float(tau[c]), dt)
                b[c] = gm._phi * b[c] + gm._sigma_d * row[dim + c]
            out.append(b + white * row[:dim])
    return np.array(out[:n])


@pytest.mark.parametrize("tau", [math.inf, 300.0, 1.0, 0.01])  # 0.01 s < 250 samples: short sub-blocks
def test_block_noise_is_the_gauss_markov_recursion(tau):
    from atdm_sitl.sensors.noise import BlockNoise

    dim, dt, n = 3, 0.004, 700  # across block boundaries
    noise = BlockNoise(
        np.random.default_rng(11),
        dim,
        dt,
        white_sigma=[0.1, 0.0, 0.02],
        random_walk_density=[0.5, 0.05, 0.0],
        tau_s=tau,
        initial_sigma=[0.3, 0.0, 0.1],
    )
    got = np.array([noise.next().copy() for _ in range(n)])
    want = _recursion(11, dim, n, dt, [0.1, 0.0, 0.02], [0.5, 0.05, 0.0], tau, [0.3, 0.0, 0.1])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)


def test_no_sensor_channel_repeats_a_value_px4_would_call_stale(vehicle):
    """PX4 flags a sensor stale when it repeats a bit-identical value (as sent: float32) for 100
    samples; at constant truth every channel must keep changing."""
    from atdm_sitl.mavlink.hil_messages import HilSensor
    from atdm_sitl.sim.hil_convert import hil_sensor

    wire = lambda f: HilSensor.SPEC.payload.unpack(hil_sensor(f).pack_payload())  # as sent: float32

    s = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(12))
    frames = run(s, 4.0)
    channels = {
        "imu": [wire(f)[1:7] for f in frames],
        "mag": [wire(f)[7:10] for f in frames if f.mag is not None],
        "baro": [wire(f)[10:14:2] for f in frames if f.baro is not None],
        "gps": [(f.gps.lat_deg, f.gps.lon_deg, f.gps.alt_m, f.gps.eph_m) for f in frames if f.gps is not None],
    }
    for name, rows in channels.items():
        values = np.asarray(rows, dtype=np.float32 if name != "gps" else np.float64)
        assert len(values) > 10, name
        same = values[1:] == values[:-1]
        longest = 0
        for col in same.T:
            run_len = 0
            for eq in col:
                run_len = run_len + 1 if eq else 0
                longest = max(longest, run_len)
        assert longest < 3, f"{name}: a channel repeated its value {longest + 1} times in a row"


@pytest.mark.parametrize("north_m", [100.0, 2000.0])  # the linear conversion near home, pymap3d far away
def test_gps_position_is_wgs84_near_and_far(vehicle, north_m):
    from atdm_sitl.sensors.gps import LINEAR_GEODETIC_RADIUS_M

    s = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(13))
    frames = run(s, 30.0, position=(north_m, 0.0, -20.0))  # converged: eph ~0.8 m at the end
    fix = [f.gps for f in frames if f.gps is not None][-1]
    exact = GeodeticFrame(vehicle.environment).exact(np.array([north_m, 0.0, -20.0]))
    assert (north_m <= LINEAR_GEODETIC_RADIUS_M) == (north_m == 100.0)
    assert abs(fix.lat_deg - exact.lat_deg) * 111_200 < 1.0  # within the receiver's error, ~0.2 m here
    assert abs(fix.lon_deg - exact.lon_deg) * 111_200 * math.cos(math.radians(47.4)) < 1.0
    assert abs(fix.alt_m - exact.alt_m) < 1.5
