"""Control: allocation algebra and saturation, the cascade's pieces and setpoint semantics, on the real
vehicle description. Closed-loop flights are in test_ap_closed_loop.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from atdm_sitl import rotations as quat
from atdm_sitl.autopilot import control, estimation
from atdm_sitl.autopilot.control.allocation import Allocator, effectiveness_matrix
from atdm_sitl.autopilot.control.control_math import attitude_rate_setpoint, body_z_to_attitude, limit_tilt
from atdm_sitl.autopilot.control.model import VehicleModel
from atdm_sitl.autopilot.interfaces import EstimatorHealth, EstimatorOutput, GeoOrigin, Setpoint
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore
from atdm_sitl.plant.plant import Plant


@pytest.fixture(scope="module")
def model(vehicle) -> VehicleModel:
    return VehicleModel.from_vehicle(vehicle)


@pytest.fixture(scope="module")
def allocator(model) -> Allocator:
    return Allocator(
        effectiveness_matrix(model.rotor_positions_frd_m, model.rotor_directions, model.moment_coefficient_m),
        model.max_thrust_n,
    )


def _store(**overrides: float) -> ParamStore:
    store = ParamStore((*NAVIGATION_PARAMS, *estimation.PARAMS, *control.PARAMS))
    for k, v in overrides.items():
        assert store.set(k, v)
    return store


def _estimate(
    q=(1.0, 0.0, 0.0, 0.0), pos=(0.0, 0.0, -5.0), vel=(0.0, 0.0, 0.0), rate=(0.0, 0.0, 0.0), t_us=1_000_000
) -> EstimatorOutput:
    return EstimatorOutput(
        t_us,
        np.array(pos, float),
        np.array(vel, float),
        np.array(q, float),
        np.array(rate, float),
        np.zeros(3),
        GeoOrigin(47.4, 8.5, 488.0),
        EstimatorHealth(*(True,) * 8),
        True,
    )


def test_effectiveness_times_allocation_is_identity(allocator):
    b, a = allocator.effectiveness, allocator.allocation
    np.testing.assert_allclose(b @ a, np.eye(4), atol=1e-12)


def test_effectiveness_signs_follow_the_frd_convention(model, allocator):
    b = allocator.effectiveness
    right = np.argmax(model.rotor_positions_frd_m[:, 1])  # rotor 0 at 90 deg: on the right
    assert b[0, right] < 0  # thrust on the right rolls left (negative FRD roll)
    front = np.argmax(model.rotor_positions_frd_m[:, 0])
    assert b[1, front] > 0  # thrust in front pitches the nose up
    ccw = np.flatnonzero(model.rotor_directions > 0)
    assert np.all(b[2, ccw] > 0)  # a CCW rotor's reaction is a positive FRD yaw moment (plant/mjcf.py)
    np.testing.assert_allclose(b[3], 1.0)


def test_unsaturated_allocation_delivers_the_demand(allocator, model):
    demand = np.array([1.5, -2.0, 0.3])
    thrust = model.mass_kg * model.gravity_m_s2
    out = allocator.allocate(demand, thrust)
    assert not out.saturated
    np.testing.assert_allclose(allocator.effectiveness @ out.thrusts_n, [*demand, thrust], atol=1e-9)


def test_saturation_keeps_roll_pitch_and_gives_up_yaw(allocator, model):
    # A big yaw demand near hover: yaw alone would push rotors below 0 / above T_max.
    thrust = model.mass_kg * model.gravity_m_s2
    demand = np.array([4.0, 3.0, 6.0])
    out = allocator.allocate(demand, thrust)
    achieved = allocator.effectiveness @ out.thrusts_n
    assert np.all(out.thrusts_n >= 0.0) and np.all(out.thrusts_n <= model.max_thrust_n + 1e-9)
    np.testing.assert_allclose(achieved[0:2], demand[0:2], atol=1e-9)
    assert 0.0 < out.yaw_scale < 1.0
    assert achieved[2] == pytest.approx(out.yaw_scale * demand[2], rel=1e-9)


def test_saturation_at_full_thrust_shifts_collective_not_attitude(allocator, model):
    demand = np.array([3.0, 0.0, 0.0])
    out = allocator.allocate(demand, 6 * model.max_thrust_n)  # full collective plus a roll demand
    achieved = allocator.effectiveness @ out.thrusts_n
    np.testing.assert_allclose(achieved[0:2], demand[0:2], atol=1e-9)
    assert out.thrust_shift_n < 0.0
    assert out.thrusts_n.max() == pytest.approx(model.max_thrust_n)


def test_roll_pitch_beyond_authority_is_scaled_keeping_direction(allocator, model):
    demand = np.array([60.0, 40.0, 0.0])
    out = allocator.allocate(demand, model.mass_kg * model.gravity_m_s2)
    achieved = allocator.effectiveness @ out.thrusts_n
    assert out.roll_pitch_scale < 1.0
    assert achieved[0] / achieved[1] == pytest.approx(1.5, rel=1e-6)
    assert np.all(out.thrusts_n >= -1e-9) and np.all(out.thrusts_n <= model.max_thrust_n + 1e-9)


def test_hover_thrust_default_matches_the_vehicle(model):
    spec = {s.name: s for s in control.PARAMS}["MPC_THR_HOVER"]
    assert spec.default == pytest.approx(model.hover_thrust_normalised, abs=5e-4)


def test_level_hover_output_is_the_plants_hover_command(vehicle):
    ctl = control.Controller(vehicle, _store())
    out = ctl.update(_estimate(), Setpoint(1_000_000, np.array([0.0, 0.0, -5.0])), 0.004)
    plant = Plant(vehicle, "atdm")
    np.testing.assert_allclose(out.motors, plant.hover_command(), atol=2e-3)


def test_idle_on_ground_spins_at_idle(vehicle):
    store = _store()
    ctl = control.Controller(vehicle, store)
    out = ctl.update(_estimate(pos=(0, 0, 0)), Setpoint(1_000_000, idle_on_ground=True), 0.004)
    np.testing.assert_allclose(out.motors, store.get("ATDM_MOT_IDLE"))
    np.testing.assert_allclose(out.aux, 0.0)


def test_the_cascade_split_in_two_halves_equals_update(vehicle):
    """update == update_position + update_attitude, frame by frame; update_attitude alone after a
    reset (no attitude setpoint yet) or toward an idle_on_ground setpoint gives idle motors."""
    store = _store()
    whole, halves = control.Controller(vehicle, store), control.Controller(vehicle, store)
    idle = store.get("ATDM_MOT_IDLE")
    np.testing.assert_allclose(halves.update_attitude(_estimate(), 0.004).motors, idle)
    sp = Setpoint(1_000_000, np.array([2.0, -1.0, -5.0]), yaw_rad=0.3)
    for k in range(50):
        est = _estimate(pos=(0.01 * k, 0.0, -5.0 + 0.002 * k), vel=(0.1, 0.0, 0.05))
        a = whole.update(est, sp, 0.004)
        halves.update_position(est, sp, 0.004)
        b = halves.update_attitude(est, 0.004)
        np.testing.assert_array_equal(a.motors, b.motors)
    halves.update_position(_estimate(pos=(0, 0, 0)), Setpoint(1_000_000, idle_on_ground=True), 0.004)
    np.testing.assert_allclose(halves.update_attitude(_estimate(pos=(0, 0, 0)), 0.004).motors, idle)


def test_position_error_tilts_toward_the_target(vehicle):
    ctl = control.Controller(vehicle, _store())
    ctl.update(_estimate(), Setpoint(1_000_000, np.array([10.0, 0.0, -5.0])), 0.004)
    r = quat.to_matrix(ctl.last_attitude_setpoint)
    thrust_dir = -r[:, 2]  # thrust along body -z
    assert thrust_dir[0] > 0.1  # leaning north
    tilt = math.degrees(math.acos(r[2, 2]))
    assert tilt <= 45.0 + 1e-6  # MPC_TILTMAX_AIR


def test_velocity_setpoint_on_nan_position_axis(vehicle):
    """NaN position + finite velocity: velocity control (landing descent): more descent wanted ->
    less thrust than hover; NaN both: hold zero velocity."""
    ctl = control.Controller(vehicle, _store())
    sp = Setpoint(1_000_000, np.array([0.0, 0.0, np.nan]), np.array([np.nan, np.nan, 0.7]))
    ctl.update(_estimate(), sp, 0.004)
    hover_n = ctl.model.hover_thrust_normalised * 6 * ctl.model.max_thrust_n
    assert ctl.last_thrust_n < hover_n
    ctl.reset()
    ctl.update(_estimate(vel=(1.0, 0.0, 0.0)), Setpoint(1_000_000), 0.004)
    assert (-quat.to_matrix(ctl.last_attitude_setpoint)[:, 2])[0] < -0.05  # braking: leaning south


def test_nan_yaw_holds_the_heading_it_had(vehicle):
    ctl = control.Controller(vehicle, _store())
    q30 = quat.from_yaw(math.radians(30.0))
    sp = Setpoint(1_000_000, np.array([0.0, 0.0, -5.0]))
    ctl.update(_estimate(q=q30), sp, 0.004)
    ctl.update(_estimate(q=quat.from_yaw(math.radians(40.0))), sp, 0.004)
    assert math.degrees(quat.yaw_of(ctl.last_attitude_setpoint)) == pytest.approx(30.0, abs=1e-6)
    assert ctl.last_rate_setpoint[2] < 0.0  # turning back toward 30 deg


def test_attitude_error_gives_rates_toward_the_setpoint():
    q = np.array([1.0, 0.0, 0.0, 0.0])
    gains = np.array([6.5, 6.5, 6.5])
    roll = quat.exp_map(np.array([0.1, 0.0, 0.0]))
    np.testing.assert_allclose(attitude_rate_setpoint(q, roll, gains, 1.0), [0.65, 0.0, 0.0], atol=1e-3)
    pitch = quat.exp_map(np.array([0.0, -0.1, 0.0]))
    assert attitude_rate_setpoint(q, pitch, gains, 1.0)[1] == pytest.approx(-0.65, abs=1e-3)
    yaw = quat.from_yaw(0.2)
    # Yaw is corrected with weight MC_YAW_P / MC_ROLL_P.
    w = 2.8 / 6.5
    assert attitude_rate_setpoint(q, yaw, gains, w)[2] == pytest.approx(6.5 * 2 * math.sin(0.1 * w), rel=1e-6)


def test_tilt_limit_and_body_z_to_attitude():
    z = limit_tilt(np.array([1.0, 0.0, 0.2]) / math.hypot(1.0, 0.2), math.radians(30.0))
    assert math.degrees(math.acos(z[2])) == pytest.approx(30.0)
    assert z[0] > 0
    q = body_z_to_attitude(z, math.radians(90.0))
    r = quat.to_matrix(q)
    np.testing.assert_allclose(r[:, 2], z, atol=1e-12)
    assert math.degrees(quat.yaw_of(q)) == pytest.approx(90.0, abs=1e-6)


def test_controller_refuses_a_store_without_its_parameters(vehicle):
    with pytest.raises(KeyError, match="MPC_XY_P"):
        control.Controller(vehicle, ParamStore((*NAVIGATION_PARAMS,)))


def test_parameters_fit_mavlink_and_do_not_collide():
    store = _store()
    assert store.count == len(NAVIGATION_PARAMS) + len(estimation.PARAMS) + len(control.PARAMS)
    for spec in (*estimation.PARAMS, *control.PARAMS):
        assert len(spec.name) <= 16 and spec.description


@pytest.mark.parametrize("eso", [0, 1])
def test_touchdown_while_landing_stops_the_integrators(vehicle, eso):
    """Landing (velocity control down), held by the ground: after 0.5 s the controller counts it as
    ground contact and clears its integrators (PID) / disturbance estimates (ESO), so nothing winds
    up until the commander disarms."""
    ctl = control.Controller(vehicle, _store(ATDM_ESO_EN=eso))
    climb = Setpoint(1_000_000, np.array([0.0, 0.0, -5.0]))
    ctl.update(_estimate(pos=(0, 0, -1.0), vel=(0, 0, -1.0)), climb, 0.004)  # airborne
    land = Setpoint(1_000_000, np.array([0.0, 0.0, np.nan]), np.array([np.nan, np.nan, 0.7]), landing=True)

    def winding() -> float:
        return float(abs(ctl.disturbance_estimates[0][0]) if eso else abs(ctl.rate_integrator[0]))

    for _ in range(100):  # 0.4 s on the ground with a small roll-rate error: integrators run
        ctl.update(_estimate(pos=(0, 0, -0.5), rate=(0.05, 0.0, 0.0)), land, 0.004)
    assert winding() > 0.0
    for _ in range(50):
        ctl.update(_estimate(pos=(0, 0, -0.5), rate=(0.05, 0.0, 0.0)), land, 0.004)
    assert winding() == 0.0
    np.testing.assert_allclose(ctl.rate_integrator, 0.0)
    np.testing.assert_allclose(ctl.velocity_integrator, 0.0)
    np.testing.assert_allclose(ctl.disturbance_estimates[1], 0.0)
