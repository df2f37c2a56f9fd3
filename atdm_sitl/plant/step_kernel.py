"""The plant's compiled physics: everything numba compiles lives in this one module.

Per physics step, before ``mj_step``: rotor thrusts into the actuators and the arm's generalised forces
into ``qfrc_applied``, in one call (:func:`servo_tendon_substep`, :func:`servo_serial_substep`); the
formulas they are made of are here once each and plain-callable (tests, and the Python interfaces
:class:`~atdm_sitl.plant.rotors.RotorModel`, :class:`~atdm_sitl.plant.drives.ServoDrive`,
:class:`~atdm_sitl.plant.tendons.TendonTransmission` call them):

- :func:`lag_thrusts_n`: the rotor lag of all n steps of one ``Plant.step(n)`` in closed form
  (:mod:`atdm_sitl.plant.rotors`);
- :func:`servo_torques_n_m`: the ideal cascaded servo (:class:`~atdm_sitl.plant.drives.ServoGains`);
- :func:`tendon_forces`: the eight cables (:mod:`atdm_sitl.plant.tendons`), on the path-change geometry
  of :mod:`atdm_sitl.plant.tendon_geometry`, whose own (numba-compatible) functions are compiled here.

Why compiled: at 1 kHz physics the scalar Python of the rotor lag, eight cables and four servos cost
~1.5-2.5x a hover ``mj_step``; one call here per step costs a few microseconds, most of it numba's
argument unboxing. What one step does, in order, is written once, in :mod:`atdm_sitl.plant.plant`.

``cache=True``: later processes load the machine code from ``__pycache__`` (start-up figures in
bench/plant_step.py --compile). numba keys that cache on each function's own file, which is why every
compiled function is in this one file; the exception is the geometry, compiled here from
:mod:`atdm_sitl.plant.tendon_geometry`'s own functions: after editing that module, delete
``atdm_sitl/plant/__pycache__/step_kernel.*`` (or touch this file) so the kernels are rebuilt with it
(tests/test_plant_step.py::test_compiled_cables_use_the_python_geometry fails on a stale cache).

The arm functions take MuJoCo's own arrays (``qpos``, ``qvel``, ``qfrc_applied``, ``ctrl`` views) and the
plant's index arrays (:class:`ArmLayout`), resolved once from MJCF names:

- ``joint_idx`` (4 x 4 int): rows :data:`IND_Q`, :data:`IND_V` (qpos/dof address of the hinge that
  carries each independent angle th1..th4), :data:`CAP_Q`, :data:`CAP_V` (the four capstans; atdm only);
- ``ind_sign`` (4): the sign of that hinge's angle;
- ``hinge_idx`` (2 x 7 int): rows :data:`DOF`, :data:`SRC` (each hinge's dof and the independent angle
  it carries) and ``hinge_w`` (7): its share ``sign / count`` of a generalised force on that angle.

``ext_n_m`` is an external generalised force on th1..th4 (zeros for a plain step), added as
:meth:`~atdm_sitl.plant.plant.Plant.apply_joint_torques` adds it.
"""

from __future__ import annotations

import math
import threading
from contextlib import ExitStack
from dataclasses import dataclass

import numpy as np

from atdm_sitl.jit import intrinsic, ir, njit, numba_event, types  # numba if installed (the [fast] extra)
from atdm_sitl.plant import tendon_geometry as _geo
from atdm_sitl.signals import signals_deferred


class _SignalsHeldWhileCompiling(numba_event.Listener):
    """Hold Ctrl-C and SIGTERM while numba compiles or loads a kernel from its cache (the first call of
    each kernel in a process, ~0.5 s at start-up): LLVM hands the object code over through ctypes
    callbacks, and a KeyboardInterrupt raised inside one is printed and lost (see
    :mod:`atdm_sitl.signals`). The signal is delivered when the outermost hold of numba's compiler lock
    is released, in the main thread; other threads' compiles are left alone (they get no signals)."""

    def __init__(self) -> None:
        self._depth = 0  # the compiler lock is re-entrant: one hold from its first acquire to its last release
        self._held = ExitStack()

    def on_start(self, event: numba_event.Event) -> None:
        if threading.current_thread() is threading.main_thread():
            if self._depth == 0:
                self._held.enter_context(signals_deferred())
            self._depth += 1

    def on_end(self, event: numba_event.Event) -> None:
        if threading.current_thread() is threading.main_thread() and self._depth > 0:
            self._depth -= 1
            if self._depth == 0:
                self._held.close()  # raises KeyboardInterrupt here if a Ctrl-C came meanwhile


#: numba's compiler lock is process-wide, so is this hold: registered once, when the kernels are imported.
SIGNALS_HELD_WHILE_COMPILING = _SignalsHeldWhileCompiling()
numba_event.register("numba:compiler_lock", SIGNALS_HELD_WHILE_COMPILING)

# Rows of ArmLayout.joint_idx and ArmLayout.hinge_idx.
IND_Q, IND_V, CAP_Q, CAP_V = range(4)
DOF, SRC = range(2)

# The geometry's own functions, compiled for tendon_forces (one implementation: tendon_geometry's).
_elbow_path_change_m = njit(_geo.elbow_path_change_m)
_elbow_path_partial_m = njit(_geo.elbow_path_partial_m)
_wrist_path_changes_m = njit(_geo.wrist_path_changes_m)
_wrist_path_partials_m = njit(_geo.wrist_path_partials_m)
_roll_path_change_m = njit(_geo.roll_path_change_m)


# ---- rotors -------------------------------------------------------------------------------------


@njit(cache=True)
def lag_thrusts_n(omega_rad_s, target_rad_s, alpha_up, alpha_down, k_f, out_n):
    """Advance every rotor's lag by ``out_n.shape[0]`` steps (``omega_rad_s`` updated in place) and
    write each step's thrust k_f omega^2 (N) into ``out_n[k, rotor]``.

    ``alpha_*`` = 1 - exp(-dt / tau_*): the fraction of the remaining error closed per step, spinning
    up (target above omega) or down.
    """
    for i in range(omega_rad_s.shape[0]):
        w0, target = omega_rad_s[i], target_rad_s[i]
        keep = 1.0 - (alpha_up if target > w0 else alpha_down)
        w = w0
        for k in range(out_n.shape[0]):
            w = target + (w0 - target) * keep ** (k + 1)
            out_n[k, i] = k_f * w * w
        omega_rad_s[i] = w


# ---- servo drive --------------------------------------------------------------------------------

#: Rows of :attr:`ServoDrive.params`: position gain (1/s), velocity-loop P (N m s), its I (N m), torque
#: limit (N m), profile deceleration (rad/s^2, half the torque-limited one; see :class:`ServoGains`).
KP, KV, KI, LIMIT, DECEL = range(5)
#: Rows of :attr:`ServoDrive.state`: shaft targets (rad), velocity-error integrals (rad).
TARGET, INTEGRAL = range(2)


@njit(cache=True)
def servo_torques_n_m(params, state, dt_s, shaft_angles_rad, shaft_rates_rad_s):
    """One evaluation of the cascaded servos (see :class:`ServoGains`): output torques (N m) for the
    next step of dt_s; advances the integrals in ``state`` in place (only while unsaturated)."""
    out = np.empty(state.shape[1])
    _servo_torques_into(params, state, dt_s, shaft_angles_rad, shaft_rates_rad_s, out)
    return out


@njit(cache=True)
def _servo_torques_into(params, state, dt_s, shaft_angles_rad, shaft_rates_rad_s, out):
    """:func:`servo_torques_n_m` into ``out`` (the step loop's scratch: no allocation per step)."""
    for i in range(state.shape[1]):
        err = state[TARGET, i] - shaft_angles_rad[i]
        v_cmd = params[KP, i] * err
        v_stop = math.sqrt(2.0 * params[DECEL, i] * abs(err))
        if v_cmd > v_stop:
            v_cmd = v_stop
        elif v_cmd < -v_stop:
            v_cmd = -v_stop
        v_err = v_cmd - shaft_rates_rad_s[i]
        raw = params[KV, i] * v_err + params[KI, i] * state[INTEGRAL, i]
        lim = params[LIMIT, i]
        if raw > lim:
            raw = lim
        elif raw < -lim:
            raw = -lim
        else:
            state[INTEGRAL, i] += v_err * dt_s  # conditional anti-windup: integrate only while unsaturated
        out[i] = raw


# ---- tendons ------------------------------------------------------------------------------------

_LOSS_TIME_CONSTANT_S = 5e-4  # steel cable's loss time constant: see atdm_sitl.plant.tendons (Damping)
#: The entries of :attr:`TendonTransmission.params`, in order (what :func:`tendon_forces` reads).
PARAM_NAMES = (
    "elbow_m",
    "wrist_m",
    "roll_m",
    "rc_e",
    "rc_w",
    "rc_r",
    "rolling_radius_m",
    "d_e",
    "k_elbow_n_m",
    "k_wrist_n_m",
    "k_roll_n_m",
    "pretension_n",
    "breaking_load_n",
)


@njit(cache=True)
def _cable_tension_n(raw_n, index, broken, breaking_load_n):
    """One cable: nothing once broken; above the breaking load it breaks for good (latched in
    ``broken``); below zero it is slack (a cable cannot push)."""
    if broken[index]:
        return 0.0
    if raw_n > breaking_load_n:
        broken[index] = True
        return 0.0
    if raw_n < 0.0:
        return 0.0
    return raw_n


@njit(cache=True)
def tendon_forces(params, broken, th, th_dot, psi, psi_dot):
    """Cable tensions and the generalised forces they exert for joint state (th, th_dot) and capstan
    state (psi, psi_dot), all length-4 arrays. Latches breaks into ``broken`` (8 flags, CABLE_NAMES
    order). Returns (joint_n_m (4), capstan_n_m (4), tensions_n (8)) as arrays."""
    joint, capstan, t = np.empty(4), np.empty(4), np.empty(8)
    _tendon_forces_into(params, broken, th, th_dot, psi, psi_dot, joint, capstan, t)
    return joint, capstan, t


@njit(cache=True)
def _tendon_forces_into(params, broken, th, th_dot, psi, psi_dot, joint, capstan, t):
    """:func:`tendon_forces` into ``joint``, ``capstan`` and ``t`` (the step loop's scratch)."""
    elbow_m, wrist_m, roll_m = params[0], params[1], params[2]
    rc_e, rc_w, rc_r, two_r, d_e = params[3], params[4], params[5], 2 * params[6], params[7]
    k_elbow, k_wrist, k_roll, pre, brk = params[8], params[9], params[10], params[11], params[12]
    th1, th2, th3, th4 = th[0], th[1], th[2], th[3]
    # dL of each DOF and its partial derivatives w.r.t. (th1..th4).
    dl_e, dle_d1 = _elbow_path_change_m(elbow_m, th1), _elbow_path_partial_m(elbow_m, th1)
    dl_p, dl_y = _wrist_path_changes_m(wrist_m, th2, th3)
    dlp_d2, dlp_d3, dly_d2, dly_d3 = _wrist_path_partials_m(wrist_m, th2, th3)
    dl_r, dlr_d4 = _roll_path_change_m(roll_m, th4), roll_m

    # Per-cable rates: elbow segments between the rolling pulleys shorten/lengthen with the bend.
    s_half = d_e * np.sin(th1)  # d_e sin(theta/2), theta = 2 th1
    k_e_plus = k_elbow * two_r / (two_r - s_half)
    k_e_minus = k_elbow * two_r / (two_r + s_half)
    # Stretch of each DOF's '+' cable plus the loss time constant times its rate (the '-' cable: minus it).
    tau = _LOSS_TIME_CONSTANT_S
    x_e = (rc_e * psi[0] - dl_e) + tau * (rc_e * psi_dot[0] - dle_d1 * th_dot[0])
    x_p = (rc_w * psi[1] - dl_p) + tau * (rc_w * psi_dot[1] - dlp_d2 * th_dot[1] - dlp_d3 * th_dot[2])
    x_y = (rc_w * psi[2] - dl_y) + tau * (rc_w * psi_dot[2] - dly_d2 * th_dot[1] - dly_d3 * th_dot[2])
    x_r = (rc_r * psi[3] - dl_r) + tau * (rc_r * psi_dot[3] - dlr_d4 * th_dot[3])
    t[0] = _cable_tension_n(pre + k_e_plus * x_e, 0, broken, brk)
    t[1] = _cable_tension_n(pre - k_e_minus * x_e, 1, broken, brk)
    t[2] = _cable_tension_n(pre + k_wrist * x_p, 2, broken, brk)
    t[3] = _cable_tension_n(pre - k_wrist * x_p, 3, broken, brk)
    t[4] = _cable_tension_n(pre + k_wrist * x_y, 4, broken, brk)
    t[5] = _cable_tension_n(pre - k_wrist * x_y, 5, broken, brk)
    t[6] = _cable_tension_n(pre + k_roll * x_r, 6, broken, brk)
    t[7] = _cable_tension_n(pre - k_roll * x_r, 7, broken, brk)
    d_el, d_p, d_y, d_r = t[0] - t[1], t[2] - t[3], t[4] - t[5], t[6] - t[7]
    joint[0] = d_el * dle_d1
    joint[1] = d_p * dlp_d2 + d_y * dly_d2
    joint[2] = d_p * dlp_d3 + d_y * dly_d3
    joint[3] = d_r * dlr_d4
    capstan[0], capstan[1], capstan[2], capstan[3] = -d_el * rc_e, -d_p * rc_w, -d_y * rc_w, -d_r * rc_r


# ---- one physics step's arm forces ---------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ArmLayout:
    """The plant's index arrays for the kernels (see the module docstring)."""

    joint_idx: np.ndarray
    ind_sign: np.ndarray
    hinge_idx: np.ndarray
    hinge_w: np.ndarray

    def args(self) -> tuple[np.ndarray, ...]:
        """The layout arrays in the order the arm functions take them after (qpos, qvel, qfrc)."""
        return self.joint_idx, self.ind_sign, self.hinge_idx, self.hinge_w


@njit(cache=True)
def _joint_state(qpos, qvel, joint_idx, ind_sign):
    th, th_dot = np.empty(4), np.empty(4)
    _joint_state_into(qpos, qvel, joint_idx, ind_sign, th, th_dot)
    return th, th_dot


@njit(cache=True)
def _joint_state_into(qpos, qvel, joint_idx, ind_sign, th, th_dot):
    for k in range(4):
        th[k] = qpos[joint_idx[IND_Q, k]] * ind_sign[k]
        th_dot[k] = qvel[joint_idx[IND_V, k]] * ind_sign[k]


@njit(cache=True)
def _capstan_state_into(qpos, qvel, joint_idx, psi, psi_dot):
    for k in range(4):
        psi[k] = qpos[joint_idx[CAP_Q, k]]
        psi_dot[k] = qvel[joint_idx[CAP_V, k]]


#: Rows of the atdm step's scratch (:func:`tendon_scratch`): th, th_dot, psi, psi_dot, drive torques,
#: joint and capstan forces (4 each), then the eight tensions.
_TH, _TH_DOT, _PSI, _PSI_DOT, _MOTOR, _JOINT, _CAPSTAN = range(7)


@njit(cache=True)
def tendon_scratch():
    """Work arrays of :func:`_servo_tendon_substep_into`, made once per call of the step loop."""
    return np.empty((7, 4)), np.empty(8)


@njit(cache=True)
def _spread(qfrc, hinge_idx, hinge_w, q_th, ext_n_m):
    for i in range(hinge_idx.shape[1]):
        w, src = hinge_w[i], hinge_idx[SRC, i]
        qfrc[hinge_idx[DOF, i]] = w * q_th[src] + w * ext_n_m[src]


@njit(cache=True)
def set_rotor_thrusts(ctrl, rotor_act, thrusts_n, k):
    """ctrl[rotor actuators] = the k-th step's thrusts (N)."""
    for i in range(rotor_act.shape[0]):
        ctrl[rotor_act[i]] = thrusts_n[k, i]


@njit(cache=True)
def tendon_arm_forces(
    qpos, qvel, qfrc, joint_idx, ind_sign, hinge_idx, hinge_w, motor_n_m, ext_n_m, tendon_params, broken
):
    """atdm: qfrc_applied = capstans: drive torque + cable reaction; hinges: the cables' generalised
    forces (+ ext) spread over the coupled hinges; every other dof zero. Latches cable breaks."""
    rows, tensions = tendon_scratch()
    _capstan_state_into(qpos, qvel, joint_idx, rows[_PSI], rows[_PSI_DOT])
    rows[_MOTOR, :] = motor_n_m
    _tendon_arm_forces_into(
        qpos, qvel, qfrc, joint_idx, ind_sign, hinge_idx, hinge_w, ext_n_m, tendon_params, broken, rows, tensions
    )


@njit(cache=True)
def _tendon_arm_forces_into(
    qpos, qvel, qfrc, joint_idx, ind_sign, hinge_idx, hinge_w, ext_n_m, tendon_params, broken, rows, tensions
):
    """:func:`tendon_arm_forces` on the scratch ``rows`` (capstan state and drive torques filled in)."""
    _joint_state_into(qpos, qvel, joint_idx, ind_sign, rows[_TH], rows[_TH_DOT])
    joint, capstan = rows[_JOINT], rows[_CAPSTAN]
    _tendon_forces_into(
        tendon_params, broken, rows[_TH], rows[_TH_DOT], rows[_PSI], rows[_PSI_DOT], joint, capstan, tensions
    )
    qfrc[:] = 0.0
    for k in range(4):
        qfrc[joint_idx[CAP_V, k]] = rows[_MOTOR, k] + capstan[k]
    _spread(qfrc, hinge_idx, hinge_w, joint, ext_n_m)


@njit(cache=True)
def serial_shafts(qpos, qvel, joint_idx, ind_sign, shaft_ratio):
    """Serial drive shafts: angle and rate = ratio x the independent angle's."""
    th, th_dot = _joint_state(qpos, qvel, joint_idx, ind_sign)
    return shaft_ratio * th, shaft_ratio * th_dot


@njit(cache=True)
def serial_arm_forces(qpos, qvel, qfrc, joint_idx, ind_sign, hinge_idx, hinge_w, motor_n_m, ext_n_m, shaft_ratio):
    """serial: the joint drives' torques (shaft = ratio x independent angle, so Q = ratio x torque)
    spread over the coupled hinges (+ ext); every other dof zero."""
    qfrc[:] = 0.0
    _spread(qfrc, hinge_idx, hinge_w, shaft_ratio * motor_n_m, ext_n_m)


@njit(cache=True)
def servo_tendon_substep(
    qpos,
    qvel,
    qfrc,
    joint_idx,
    ind_sign,
    hinge_idx,
    hinge_w,
    ctrl,
    rotor_act,
    thrusts_n,
    k,
    ext_n_m,
    servo_params,
    servo_state,
    dt_s,
    tendon_params,
    broken,
):
    """atdm with the built-in servo drive: one physics step's inputs (rotors, drives, cables)."""
    rows, tensions = tendon_scratch()
    _servo_tendon_substep_into(
        qpos,
        qvel,
        qfrc,
        joint_idx,
        ind_sign,
        hinge_idx,
        hinge_w,
        ctrl,
        rotor_act,
        thrusts_n,
        k,
        ext_n_m,
        servo_params,
        servo_state,
        dt_s,
        tendon_params,
        broken,
        rows,
        tensions,
    )


@njit(cache=True)
def _servo_tendon_substep_into(
    qpos,
    qvel,
    qfrc,
    joint_idx,
    ind_sign,
    hinge_idx,
    hinge_w,
    ctrl,
    rotor_act,
    thrusts_n,
    k,
    ext_n_m,
    servo_params,
    servo_state,
    dt_s,
    tendon_params,
    broken,
    rows,
    tensions,
):
    """:func:`servo_tendon_substep` on scratch arrays (:func:`tendon_scratch`): ~25 small arrays a step
    otherwise, a third of this function's time."""
    set_rotor_thrusts(ctrl, rotor_act, thrusts_n, k)
    _capstan_state_into(qpos, qvel, joint_idx, rows[_PSI], rows[_PSI_DOT])
    _servo_torques_into(servo_params, servo_state, dt_s, rows[_PSI], rows[_PSI_DOT], rows[_MOTOR])
    _tendon_arm_forces_into(
        qpos, qvel, qfrc, joint_idx, ind_sign, hinge_idx, hinge_w, ext_n_m, tendon_params, broken, rows, tensions
    )


@njit(cache=True)
def servo_serial_substep(
    qpos,
    qvel,
    qfrc,
    joint_idx,
    ind_sign,
    hinge_idx,
    hinge_w,
    ctrl,
    rotor_act,
    thrusts_n,
    k,
    ext_n_m,
    servo_params,
    servo_state,
    dt_s,
    shaft_ratio,
):
    """serial with the built-in servo drive: one physics step's inputs (rotors, joint drives)."""
    set_rotor_thrusts(ctrl, rotor_act, thrusts_n, k)
    shaft, shaft_rate = serial_shafts(qpos, qvel, joint_idx, ind_sign, shaft_ratio)
    motor = servo_torques_n_m(servo_params, servo_state, dt_s, shaft, shaft_rate)
    serial_arm_forces(qpos, qvel, qfrc, joint_idx, ind_sign, hinge_idx, hinge_w, motor, ext_n_m, shaft_ratio)


# ---- n physics steps in one call (MuJoCo's C step functions, atdm_sitl.plant.mujoco_c) ----------


@intrinsic
def call_model_data(typingctx, fn_address, model_address, data_address):
    """Call ``void f(const mjModel*, mjData*)`` at ``fn_address`` (all three plain integers)."""
    if not all(isinstance(a, types.Integer) for a in (fn_address, model_address, data_address)):
        return None

    def codegen(context, builder, signature, args):
        ptr = ir.IntType(8).as_pointer()
        fn = builder.inttoptr(args[0], ir.FunctionType(ir.VoidType(), [ptr, ptr]).as_pointer())
        builder.call(fn, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr)])
        return context.get_dummy_value()

    return types.void(fn_address, model_address, data_address), codegen


@intrinsic
def load_int32(typingctx, address):
    """The int32 at ``address`` (a plain integer)."""
    if not isinstance(address, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.load(builder.inttoptr(args[0], ir.IntType(32).as_pointer()))

    return types.int32(address), codegen


@intrinsic
def store_int32(typingctx, address, value):
    """Write ``value`` as an int32 at ``address`` (both plain integers)."""
    if not (isinstance(address, types.Integer) and isinstance(value, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        value = context.cast(builder, args[1], signature.args[1], types.int32)
        builder.store(value, builder.inttoptr(args[0], ir.IntType(32).as_pointer()))
        return context.get_dummy_value()

    return types.void(address, value), codegen


@njit(cache=True)
def checked_forward(mj_check_pos, mj_check_vel, mj_forward, model_ptr, data_ptr):
    """mj_step's first half for a readout: the state's checks, then mj_forward."""
    call_model_data(mj_check_pos, model_ptr, data_ptr)
    call_model_data(mj_check_vel, model_ptr, data_ptr)
    call_model_data(mj_forward, model_ptr, data_ptr)


@njit(cache=True)
def sensor_stage_flags(flags, k, n, last_sensors, sensor_bit):
    """``opt.disableflags`` for step k of n: the caller's ``flags``, with MuJoCo's sensor stage
    (``sensor_bit``: mjDSBL_SENSOR) disabled in every step but the last, and in that one too unless
    ``last_sensors``. The compiled loop and the plant's Python loops both use it."""
    return flags if k == n - 1 and last_sensors else flags | sensor_bit


@njit(cache=True)
def _mj_step(k, n, mj_step, mj_step2, first_is_step2, model_ptr, data_ptr, flags_ptr, flags, sensor_bit, last_sensors):
    """Step k of n: the second half of a step if the first one's position and velocity stages are
    already computed (a readout's mj_forward of the same state), else the whole mj_step.

    MuJoCo's sensor stage (``sensor_bit``: mjDSBL_SENSOR, written into ``opt.disableflags`` at
    ``flags_ptr`` on top of the caller's ``flags``) runs in the last step only, and there only if
    ``last_sensors``: the sensors feed nothing back into the dynamics, and after a call
    ``sensordata`` holds what it always held, the readings of the last step's forward pass. Those of
    the steps before are never seen (readouts compute their own), and they are ~15 % of a hover
    step (the force sensors' RNE pass)."""
    store_int32(flags_ptr, sensor_stage_flags(flags, k, n, last_sensors, sensor_bit))
    if k == 0 and first_is_step2:
        call_model_data(mj_step2, model_ptr, data_ptr)
    else:
        call_model_data(mj_step, model_ptr, data_ptr)


@njit(cache=True)
def servo_tendon_steps(
    mj_step,
    mj_step2,
    first_is_step2,
    model_ptr,
    data_ptr,
    flags_ptr,
    sensor_bit,
    last_sensors,
    qpos,
    qvel,
    qfrc,
    joint_idx,
    ind_sign,
    hinge_idx,
    hinge_w,
    ctrl,
    rotor_act,
    thrusts_n,
    ext_n_m,
    servo_params,
    servo_state,
    dt_s,
    tendon_params,
    broken,
):
    """atdm with the built-in servo drive: ``thrusts_n.shape[0]`` physics steps, each
    :func:`servo_tendon_substep` then the step (the order of :mod:`atdm_sitl.plant.plant`)."""
    n, flags = thrusts_n.shape[0], load_int32(flags_ptr)
    rows, tensions = tendon_scratch()
    for k in range(n):
        _servo_tendon_substep_into(
            qpos,
            qvel,
            qfrc,
            joint_idx,
            ind_sign,
            hinge_idx,
            hinge_w,
            ctrl,
            rotor_act,
            thrusts_n,
            k,
            ext_n_m,
            servo_params,
            servo_state,
            dt_s,
            tendon_params,
            broken,
            rows,
            tensions,
        )
        _mj_step(
            k, n, mj_step, mj_step2, first_is_step2, model_ptr, data_ptr, flags_ptr, flags, sensor_bit, last_sensors
        )
    store_int32(flags_ptr, flags)  # the caller's flags, whatever the last step ran with


@njit(cache=True)
def servo_serial_steps(
    mj_step,
    mj_step2,
    first_is_step2,
    model_ptr,
    data_ptr,
    flags_ptr,
    sensor_bit,
    last_sensors,
    qpos,
    qvel,
    qfrc,
    joint_idx,
    ind_sign,
    hinge_idx,
    hinge_w,
    ctrl,
    rotor_act,
    thrusts_n,
    ext_n_m,
    servo_params,
    servo_state,
    dt_s,
    shaft_ratio,
):
    """serial with the built-in servo drive: ``thrusts_n.shape[0]`` physics steps, each
    :func:`servo_serial_substep` then the step."""
    n, flags = thrusts_n.shape[0], load_int32(flags_ptr)
    for k in range(n):
        servo_serial_substep(
            qpos,
            qvel,
            qfrc,
            joint_idx,
            ind_sign,
            hinge_idx,
            hinge_w,
            ctrl,
            rotor_act,
            thrusts_n,
            k,
            ext_n_m,
            servo_params,
            servo_state,
            dt_s,
            shaft_ratio,
        )
        _mj_step(
            k, n, mj_step, mj_step2, first_is_step2, model_ptr, data_ptr, flags_ptr, flags, sensor_bit, last_sensors
        )
    store_int32(flags_ptr, flags)
