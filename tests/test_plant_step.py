"""The plant's compiled physics step against its contracts: the rotor lag's closed form equals the
step-by-step recursion, Plant.step(n) equals n single steps, the fast (built-in servo) path equals the
generic ArmDrive path, step_with_joint_torques adds exactly the spread external force, the servo's
anti-windup and profile limit, and readouts that never latch a cable break. Real MuJoCo model."""

from __future__ import annotations

import math
from functools import partial

import numpy as np
import pytest

from atdm_sitl.plant.cables import CABLE_NAMES
from atdm_sitl.plant.drives import ServoDrive, ServoGains
from atdm_sitl.plant.mjcf import SceneOptions
from atdm_sitl.plant.mujoco_c import entry_points
from atdm_sitl.plant.plant import Plant
from atdm_sitl.plant.rotors import RotorModel
from atdm_sitl.plant.step_kernel import plain as record_bytes
from atdm_sitl.plant.step_kernel import servo_steps, servo_torques_n_m


def _recursion_thrusts(cfg, omega: list[float], target: list[float], dt: float, n: int) -> list[list[float]]:
    """The reference: the first-order lag advanced one step at a time (the exact discretisation
    w += (target - w) (1 - exp(-dt / tau)), tau switching with the sign of the error at every step)."""
    up = 1.0 - math.exp(-dt / cfg.time_constant_up_s)
    down = 1.0 - math.exp(-dt / cfg.time_constant_down_s)
    out = []
    for _ in range(n):
        row = []
        for i in range(len(omega)):
            omega[i] += (target[i] - omega[i]) * (up if target[i] > omega[i] else down)
            row.append(cfg.thrust_coefficient_n_s2 * omega[i] ** 2)
        out.append(row)
    return out


def test_rotor_lag_closed_form_equals_the_step_by_step_recursion(vehicle):
    cfg = vehicle.rotors
    rotors = RotorModel(cfg)
    omega, rng = [0.0] * cfg.count, np.random.default_rng(11)
    for n in (1, 4, 7, 1, 40, 3, 4, 4):
        u = rng.uniform(0.0, 1.0, cfg.count)
        u[rng.integers(cfg.count)] = 0.0  # some rotor spinning down (disarmed) in every call
        rotors.set_commands(u)
        expected = _recursion_thrusts(cfg, omega, (u * cfg.max_omega_rad_s).tolist(), 1e-3, n)
        got = rotors.advance(n, 1e-3)
        assert got.shape == (n, cfg.count)
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(rotors.omega_rad_s, omega, rtol=1e-12, atol=1e-9)


def _hover_plant(vehicle, variant: str, drive=None) -> Plant:
    p = Plant(
        vehicle,
        variant,
        scene=SceneOptions(variant=variant, start_position_nwu_m=(0.0, 0.0, 5.0)),  # type: ignore[arg-type]
        drive=drive,
    )
    return p


def _script(p: Plant) -> np.ndarray:
    """Rotors spinning up and varied, the arm moving to a new pose under an external load, rotors cut."""
    p.set_rotor_commands(np.full(6, 1.02 * p.hover_command()))
    p.step(40)
    p.set_arm_targets(np.array([0.3, 0.2, -0.3, 0.5]))
    for i in range(30):
        p.set_rotor_commands(np.full(6, p.hover_command() * (0.95 + 0.003 * i)))
        p.step(4)
    p.step_with_joint_torques(np.array([2.0, -0.5, 0.4, 0.1]), 25)
    p.set_rotor_commands(np.zeros(6))
    p.step(5)
    return np.concatenate([p.data.qpos, p.data.qvel, p.rotors.omega_rad_s])


@pytest.mark.parametrize("variant", ["atdm", "serial"])
def test_step_n_equals_n_single_steps(vehicle, variant):
    a, b = _hover_plant(vehicle, variant), _hover_plant(vehicle, variant)
    for p, chunk in ((a, 8), (b, 1)):
        p.set_rotor_commands(np.full(6, p.hover_command()))
        p.set_arm_targets(np.array([0.2, -0.3, 0.4, -1.0]))
        for _ in range(120 // chunk):
            p.step(chunk)
    assert a.time_us == b.time_us == 120_000
    np.testing.assert_allclose(a.data.qpos, b.data.qpos, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.rotors.omega_rad_s, b.rotors.omega_rad_s, rtol=1e-12)


class _PythonServo:
    """The built-in servo seen through the generic ArmDrive interface (not a ServoDrive: the plant
    takes its generic path, asking for torques in Python every step)."""

    def __init__(self, servo: ServoDrive) -> None:
        self.servo = servo
        self.calls = 0

    def set_shaft_targets(self, shaft_angles_rad) -> None:
        self.servo.set_shaft_targets(shaft_angles_rad)

    def output_torques_n_m(self, dt_s, shaft_angles_rad, shaft_rates_rad_s):
        self.calls += 1
        return self.servo.output_torques_n_m(dt_s, shaft_angles_rad, shaft_rates_rad_s)


@pytest.mark.parametrize("variant", ["atdm", "serial"])
def test_compiled_servo_path_equals_the_generic_arm_drive_path(vehicle, variant):
    fast = _hover_plant(vehicle, variant)
    generic = _hover_plant(vehicle, variant)
    wrapper = _PythonServo(generic.drive)
    generic.drive = wrapper
    generic.reset()
    a, b = _script(fast), _script(generic)
    assert wrapper.calls == 40 + 30 * 4 + 25 + 5
    assert np.array_equal(a, b)  # the same servo law and cables, compiled in either loop: bit for bit
    assert fast.data.qpos[2] > 4.0  # still in the air: no contacts in either run


def test_mujoco_c_entry_points_are_in_use(vehicle):
    """On this platform the compiled step loop is in use (a silent fall-back would only be slower)."""
    assert entry_points() is not None
    import ctypes

    for variant in ("atdm", "serial"):
        p = Plant(vehicle, variant)
        c = p._kernel.mujoco[0]
        assert p._kernel.entry_points is entry_points() and c["data"] == p.data._address
        # The compiled loop, with the atdm arm's cables or (serial) none.
        advance = p._kernel.advance
        assert isinstance(advance, partial) and advance.func is servo_steps
        assert (advance.args[-2] is None) == (variant == "serial")
    # The loop writes opt.disableflags through its address: it must read back what the bindings set.
    for flags in (0, 0x3C, 1 << 14):
        p.model.opt.disableflags = flags
        assert ctypes.c_int32.from_address(int(c["disableflags"])).value == flags
    p.model.opt.disableflags = 0


def _climb_swing_cut(
    p: Plant, tick: int, *, climb: float, swing_at: int, joints_rad: list[float], gripper: float, cut_at: int
) -> None:
    """The commands of tick ``tick`` of a flight: rotors at ``climb`` times the hover command from the
    first tick, the arm sent to ``joints_rad`` and ``gripper`` at tick ``swing_at``, rotors cut at tick
    ``cut_at``."""
    if tick == 0:
        p.set_rotor_commands(np.full(6, climb * p.hover_command()))
    elif tick == swing_at:
        p.set_arm_targets(np.array(joints_rad), gripper)
    elif tick == cut_at:
        p.set_rotor_commands(np.zeros(6))


def _ticks(p: Plant, *, reuse_readout: bool) -> np.ndarray:
    """A lockstep-like session: a readout per tick, then new inputs and 4 steps. Rotors up, the arm
    moving, an external load, rotors cut: the vehicle falls onto its gear (contacts)."""
    for i in range(400):
        _climb_swing_cut(p, i, climb=1.05, swing_at=40, joints_rad=[0.3, 0.2, -0.3, 0.5], gripper=0.2, cut_at=150)
        p.truth()
        if not reuse_readout:
            p.state_changed()  # every step a whole mj_step, as with no readout in between
        if 60 <= i < 90:
            p.step_with_joint_torques(np.array([2.0, -0.5, 0.4, 0.1]), 4)
        else:
            p.step(4)
    d = p.data
    return np.concatenate([d.qpos, d.qvel, d.qacc, d.sensordata, p.rotors.omega_rad_s, [d.ncon]])


def _without_c_entry_points(monkeypatch) -> None:
    """Plants built from now on find no C entry points (another platform): they take the Python loop."""
    from atdm_sitl.plant import plant as plant_module

    monkeypatch.setattr(plant_module, "entry_points", lambda: None)


@pytest.mark.parametrize("variant", ["atdm", "serial"])
def test_compiled_loop_and_readout_reuse_equal_plain_mj_steps_bit_for_bit(vehicle, variant, monkeypatch):
    """The compiled loop (C mj_step/mj_step2) with the readout's stages reused for the next step, the
    Python fall-back doing the same, and plain mujoco.mj_step every step: one flight, bit for bit."""

    def plant(compiled: bool) -> Plant:
        with monkeypatch.context() as mp:
            if not compiled:
                _without_c_entry_points(mp)
            p = Plant(vehicle, variant, scene=SceneOptions(variant=variant, start_position_nwu_m=(0.0, 0.0, 0.6)))  # type: ignore[arg-type]
        assert (p._kernel.mujoco is not None) == compiled
        return p

    reference = _ticks(plant(compiled=False), reuse_readout=False)
    assert reference[-1] > 0  # landed: contacts in the run
    for compiled in (True, False):
        assert np.array_equal(_ticks(plant(compiled), reuse_readout=True), reference)


@pytest.mark.parametrize("variant", ["atdm", "serial"])
def test_step_with_joint_torques_adds_exactly_the_spread_external_force(vehicle, variant):
    plain, loaded = _hover_plant(vehicle, variant), _hover_plant(vehicle, variant)
    for p in (plain, loaded):
        p.set_arm_targets(np.array([0.3, 0.2, -0.3, 0.5]))
        p.step(30)
    tq = np.array([1.5, -0.7, 0.3, 0.2])
    plain.step()
    loaded.step_with_joint_torques(tq)
    expected = np.zeros(plain.model.nv)
    expected[plain._hinge_dof] = plain._spread @ tq
    np.testing.assert_allclose(loaded.data.qfrc_applied - plain.data.qfrc_applied, expected, atol=1e-12)
    assert np.any(plain.data.qfrc_applied != 0.0)  # the arm forces themselves are there too
    with pytest.raises(ValueError, match="4 joint torques"):
        loaded.step_with_joint_torques(np.zeros(3))


def test_servo_profile_limit_and_anti_windup():
    """Unsaturated: the integral grows by the velocity error x dt and the velocity command is capped at
    sqrt(2 a |e|); saturated: the torque is the limit and the integral stays (conditional anti-windup)."""
    gains = ServoGains.for_inertia(np.full(4, 1e-3), 20.0, np.array([100.0, 1.0, 0.01, 0.01]))
    drive = ServoDrive(gains, [1e-4, 2.0, 2.0, -2.0])
    decel = 0.5 * gains.torque_limit_n_m / gains.inertia_kg_m2
    kv = gains.inertia_kg_m2 * gains.velocity_bandwidth_rad_s
    # shaft 0: small error, v = kp e (below the profile cap); shaft 1: the cap sqrt(2 a e) binds (the
    # shaft already moving at nearly that speed, so the loop is not saturated)
    v0 = gains.position_gain_1_s[0] * 1e-4
    v1 = math.sqrt(2 * decel[1] * 2.0)
    assert v1 < gains.position_gain_1_s[1] * 2.0
    angles, rates = np.zeros(4), np.array([0.0, v1 - 1.0, 0.0, 0.0])
    before = drive.shafts["integral_rad"].copy()
    tau = servo_torques_n_m(record_bytes(drive.shafts), 1e-3, angles, rates)
    assert tau[0] == pytest.approx(kv[0] * v0) and tau[1] == pytest.approx(kv[1] * 1.0)
    np.testing.assert_allclose(drive.shafts["integral_rad"][:2], before[:2] + np.array([v0, 1.0]) * 1e-3)
    # shafts 2, 3: saturated either way, integrals held
    assert tau[2] == 0.01 and tau[3] == -0.01
    assert np.array_equal(drive.shafts["integral_rad"][2:], before[2:])


def test_a_readout_never_latches_a_break_and_a_set_flag_cuts_the_cable(vehicle):
    p = Plant(vehicle, "atdm", fix_uav=True)
    p.step(20)
    # Turn the elbow capstan far enough that the '+' cable is way past its breaking load.
    cap = p._cap_qpos[0]
    over = 2 * vehicle.cable.breaking_load_n / p.transmission.k_elbow_n_m / p.transmission.rc_e
    p.data.qpos[cap] += over
    for _ in range(3):
        st = p.tendon_state()
        assert st.tensions_n[0] == 0.0 and not any(st.broken)  # reads as it would after the break...
    assert not any(p.transmission.broken)  # ...but only stepping latches it
    p.step()
    assert p.tendon_state().broken == tuple(name == "elbow+" for name in CABLE_NAMES)
    p.reset()
    assert p.transmission.broken == [False] * 8
    # The flags are a live view: cutting roll+ through it reaches the compiled step.
    p.step(20)
    assert p.tendon_state().tensions_n[6] > 0.0
    p.transmission.broken[6] = True
    p.step()
    assert p.tendon_state().tensions_n[6] == 0.0 and p.transmission.broken[6:] == [True, False]


def test_compiled_cables_use_the_python_geometry(vehicle):
    """Where the pure-Python geometry puts the capstans (psi = dL(th) / r, moving with the joint at
    psi_dot = J th_dot / r), every cable of the compiled model sits exactly at pretension and pulls
    nothing. Fails if the kernels' on-disk numba cache predates an edit of tendon_geometry.py."""
    p = Plant(vehicle, "atdm", fix_uav=True)
    tr, geo = p.transmission, p.transmission.geometry
    rng = np.random.default_rng(7)
    radii = np.array(geo.capstan_radii_m)
    for _ in range(20):
        th = rng.uniform(vehicle.arm.joints.lower_rad, vehicle.arm.joints.upper_rad)
        th_dot = rng.uniform(-2.0, 2.0, 4)
        psi, psi_dot = geo.capstan_angles(th), geo.path_change_jacobian_m(th) @ th_dot / radii
        f = tr.forces(th, th_dot, psi, psi_dot, latch=False)
        np.testing.assert_allclose(f.tensions_n, vehicle.cable.pretension_n, rtol=1e-9)
        np.testing.assert_allclose(f.joint_n_m, 0.0, atol=1e-9)
        # and a capstan turned off that pose loads its own DOF's pair only, in opposite senses
        moved = psi.copy()
        moved[1] += 1e-3
        t = np.asarray(tr.forces(th, th_dot, moved, psi_dot, latch=False).tensions_n)
        assert t[2] > vehicle.cable.pretension_n > t[3]
        np.testing.assert_allclose(np.delete(t, [2, 3]), vehicle.cable.pretension_n, rtol=1e-9)


@pytest.mark.parametrize(
    "bad", [np.zeros(5), np.zeros((6, 1)), np.zeros((2, 3)), [0.1] * 5 + [float("nan")], [0.1] * 5 + [float("inf")]]
)
def test_rotor_commands_of_the_wrong_shape_or_not_finite_are_refused(vehicle, bad):
    rotors = RotorModel(vehicle.rotors)
    rotors.set_commands(np.full(vehicle.rotors.count, 0.5))
    with pytest.raises(ValueError):
        rotors.set_commands(bad)
    np.testing.assert_allclose(rotors.advance(1, 1e-3)[0] > 0, True)  # the last good command stands


def test_rotor_commands_are_clipped_to_the_unit_interval(vehicle):
    rotors = RotorModel(vehicle.rotors)
    rotors.set_commands(np.array([-0.5, 0.0, 0.25, 1.0, 1.5, 0.75]))
    np.testing.assert_array_equal(
        rotors._target, np.array([0.0, 0.0, 0.25, 1.0, 1.0, 0.75]) * vehicle.rotors.max_omega_rad_s
    )


def _flight_with_touchdown(p: Plant) -> np.ndarray:
    """From 3 m: climb, swing the arm, then rotors off: the vehicle falls through the culling height,
    lands on its gear and tips over onto the arm (contacts on the gear, then the arm). Every tick's
    state, sensors and contact count."""
    rows = []
    for i in range(450):
        _climb_swing_cut(p, i, climb=1.1, swing_at=30, joints_rad=[1.2, 0.6, -0.8, 1.0], gripper=0.0, cut_at=100)
        if i == 300:
            p.set_rotor_commands(np.array([0.9, 0.0, 0.9, 0.0, 0.9, 0.0]))  # thrown over on the ground
        p.truth()
        p.step(4)
        d = p.data
        rows.append(np.concatenate([d.qpos, d.qvel, d.qacc, d.sensordata, [d.ncon]]))
    return np.array(rows)


@pytest.mark.parametrize("variant", ["atdm", "serial"])
def test_contact_culling_changes_no_bit_of_a_flight_that_lands(vehicle, variant):
    """Collision detection skipped while the vehicle is clear of the ground: the same flight bit for
    bit as with it always on, through the take-off height, a touchdown and a tip-over."""

    def plant(culling: bool) -> Plant:
        scene = SceneOptions(variant=variant, start_position_nwu_m=(0.0, 0.0, 3.0))  # type: ignore[arg-type]
        return Plant(vehicle, variant, scene=scene, contact_culling=culling)

    culled, reference = plant(True), plant(False)
    got, want = _flight_with_touchdown(culled), _flight_with_touchdown(reference)
    assert want[:, -1].max() > 0 and want[0, -1] == 0  # the run has contacts, but not from the start
    assert reference.steps_without_collisions == 0
    assert 0 < culled.steps_without_collisions < 1800  # culled in the air, detected near the ground
    assert np.array_equal(got, want)


def test_contact_reach_bounds_every_collidable_geom_in_any_pose(vehicle):
    """The culling bound (contact_reach_m) holds over random joint configurations within the limits."""
    import mujoco

    from atdm_sitl.plant.contacts import contact_reach_m

    p = Plant(vehicle, scene=SceneOptions(start_position_nwu_m=(0.0, 0.0, 5.0)))
    m, d = p.model, p.data
    uav = m.body("uav").id
    reach = contact_reach_m(m, uav, m.geom("ground").id)
    assert reach is not None
    collidable = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0 and (m.geom_contype[g] or m.geom_conaffinity[g])]
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(300):
        for j in range(m.njnt):
            if m.jnt_type[j] != int(mujoco.mjtJoint.mjJNT_FREE):
                lo, hi = m.jnt_range[j] if m.jnt_limited[j] else (-np.pi, np.pi)
                d.qpos[m.jnt_qposadr[j]] = rng.uniform(lo, hi)
        mujoco.mj_kinematics(m, d)
        dist = np.linalg.norm(d.geom_xpos[collidable] - d.xpos[uav], axis=1) + m.geom_rbound[collidable]
        worst = max(worst, float(dist.max()))
    assert 0.5 * reach < worst <= reach


def test_contact_culling_is_off_with_objects_in_the_scene_or_a_welded_uav(vehicle):
    box = (("box", (0.05, 0.05, 0.05), (0.5, 0.0, 0.05), 0.2),)
    with_objects = Plant(vehicle, scene=SceneOptions(start_position_nwu_m=(0.0, 0.0, 5.0), objects=box))
    welded = Plant(vehicle, fix_uav=True)
    for p in (with_objects, welded):
        p.set_rotor_commands(np.full(6, p.hover_command()))
        p.truth()
        p.step(40)
        assert p.steps_without_collisions == 0


def _readout_flight(p: Plant, ticks: int, *, sensordata: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Climb with the arm moving, a readout (truth, mount wrench) every tick, then 4 steps: every
    tick's readings and qpos, and the final state with ``sensordata``. After each call the sensor
    stage's flag is back as it was (clear)."""
    import mujoco

    rows = []
    p.set_rotor_commands(np.full(6, 1.05 * p.hover_command()))
    p.set_arm_targets(np.array([0.8, 0.4, -0.5, 0.7]), 0.3)
    for _ in range(ticks):
        t, w = p.truth(), p.mount_wrench()
        rows.append(
            np.concatenate(
                [t.specific_force_frd_m_s2, t.acceleration_ned_m_s2, w.force_frd_n, w.torque_frd_n_m, p.data.qpos]
            )
        )
        p.step(4, sensordata=sensordata)
        assert not p.model.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    d = p.data
    return np.array(rows), np.concatenate([d.qpos, d.qvel, d.qacc, d.sensordata])


@pytest.mark.parametrize("variant", ["atdm", "serial"])
def test_sensor_stage_in_the_last_step_only_changes_no_readout(vehicle, variant, monkeypatch):
    """Steps skip MuJoCo's sensor stage except the last of each call: every tick's readouts and the
    final state equal those of plain mj_steps with every sensor computed; the caller's own
    mjDSBL_SENSOR setting survives a call."""
    import mujoco

    from atdm_sitl.plant import kernel as kernel_module

    scene = SceneOptions(variant=variant, start_position_nwu_m=(0.0, 0.0, 4.0))  # type: ignore[arg-type]
    fast_rows, fast_end = _readout_flight(Plant(vehicle, variant, scene=scene), 200)
    with monkeypatch.context() as mp:
        mp.setattr(kernel_module, "sensor_stage_flags", lambda flags, k, n, last_sensors, sensor_bit: flags)
        _without_c_entry_points(mp)  # the Python loop, now with every sensor in every step
        plain_rows, plain_end = _readout_flight(Plant(vehicle, variant, scene=scene), 200)
    assert np.array_equal(fast_rows, plain_rows) and np.array_equal(fast_end, plain_end)

    p = Plant(vehicle, variant, scene=scene)
    sensor_bit = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
    p.step(4)
    assert not p.model.opt.disableflags & sensor_bit
    p.model.opt.disableflags |= sensor_bit
    p.step(4)
    assert p.model.opt.disableflags & sensor_bit


@pytest.mark.parametrize("variant", ["atdm", "serial"])
@pytest.mark.parametrize("compiled", [True, False])
def test_steps_without_sensordata_leave_the_readouts_and_the_flags_alone(vehicle, compiled, variant, monkeypatch):
    """step(n, sensordata=False) (the lockstep loop's) skips the sensor stage in every step, the
    trajectory and every readout as with sensordata=True, the caller's flags restored after."""
    if not compiled:
        _without_c_entry_points(monkeypatch)

    def flight(sensordata: bool) -> tuple[np.ndarray, np.ndarray]:
        scene = SceneOptions(variant=variant, start_position_nwu_m=(0.0, 0.0, 4.0))  # type: ignore[arg-type]
        p = Plant(vehicle, variant, scene=scene)
        rows, end = _readout_flight(p, 100, sensordata=sensordata)
        return rows, end[-p.model.nsensordata :]

    (with_rows, with_sens), (without_rows, without_sens) = flight(True), flight(False)
    assert np.array_equal(with_rows, without_rows)
    assert not np.array_equal(with_sens, without_sens)  # after the steps: the last readout's, not the last step's
