"""The plant's compiled physics: everything numba compiles for the plant lives in this one module.

Per physics step, before ``mj_step``: rotor thrusts into the actuators and the arm's generalised forces
into ``qfrc_applied``. :func:`servo_steps` runs n such steps (either arm) with
MuJoCo's own C step functions in one call; their one caller is
:class:`atdm_sitl.plant.kernel.StepKernel`. The formulas are here once each and plain-callable (tests,
:class:`~atdm_sitl.plant.rotors.RotorModel`, :class:`~atdm_sitl.plant.drives.ServoDrive` and
:class:`~atdm_sitl.plant.cables.Cables` call them): :func:`lag_thrusts_n`, the rotor lag
of all n steps in closed form; :func:`servo_torques_n_m`, the ideal cascaded servo; :func:`tendon_forces`,
the eight cables on the path-change geometry of :mod:`atdm_sitl.arm.tendon_geometry`. Why compiled:
at 1 kHz physics their scalar Python would cost more than a hover ``mj_step`` (bench/plant_step.py).

**Records.** The plant's layout and the drive's state are numpy structured arrays, one record per
independent angle (:data:`ANGLE`), hinge (:data:`HINGE`) or drive shaft (:data:`SERVO`), and single
records for the cables' constants (:data:`TENDON`) and MuJoCo's C entry points (:data:`MUJOCO`), so
the code reads ``servo.integral_rad``, not a row number. A function called from Python takes each as
a plain array of the same memory (:func:`plain`; the cables' float vector as it is) and views it back
with its dtype: numba's dispatcher types plain arrays on its fast path, structured ones on a slower one.

``cache=True``: later processes load the machine code from numba's cache, in the user's cache
directory (:mod:`atdm_sitl._numba_cache`, imported first). numba keys a cached function on its own
file only, which is why all the plant's compiled functions are in this one; what it compiles from
elsewhere (:mod:`~atdm_sitl.arm.tendon_geometry`'s functions, :mod:`~atdm_sitl.plant.mujoco_c`'s
intrinsics) is cached here, so after editing those, touch this file
(tests/test_plant_step.py::test_compiled_cables_use_the_python_geometry fails on a stale cache).

``ext_n_m`` is an external generalised force on th1..th4 (zeros for a plain step), added as
:meth:`~atdm_sitl.plant.plant.Plant.apply_joint_torques` adds it.
"""

from __future__ import annotations

from atdm_sitl import _numba_cache  # noqa: F401  (before numba: it reads its cache directory once)

# isort: split

import math
import threading
from collections import namedtuple
from contextlib import ExitStack

import numpy as np

from atdm_sitl.arm import tendon_geometry as _geo
from atdm_sitl.jit import HAVE_NUMBA, njit, numba_event  # numba if installed (the [fast] extra)
from atdm_sitl.plant.mujoco_c import call_model_data, load_int32, store_int32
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

_F, _I = np.float64, np.int64


def _record(kind: type, names: str) -> np.dtype:
    """A record of fields of one numeric ``kind``, named by the words of ``names``."""
    return np.dtype([(name, kind) for name in names.split()])


#: Per independent angle th1..th4: the hinge that carries it (qpos and dof address, and the sign of its
#: angle), and its drive's shaft: a capstan (atdm; -1 in serial) or the joint itself, turning
#: ``shaft_ratio`` times the angle (serial; NaN in atdm, which never reads it).
ANGLE = np.dtype(
    [("qpos", _I), ("dof", _I), ("sign", _F), ("capstan_qpos", _I), ("capstan_dof", _I), ("shaft_ratio", _F)]
)
#: Per hinge j1..j7: its dof, the independent angle it carries, and its share (sign / number of hinges
#: carrying that angle) of a generalised force on the angle.
HINGE = np.dtype([("dof", _I), ("angle", _I), ("share", _F)])
#: Per drive shaft, the servo's constants (see :class:`~atdm_sitl.plant.drives.ServoGains`): position
#: gain, velocity-loop P and I, torque limit, profile deceleration (half the torque-limited one); then
#: its state: the shaft target and the velocity-error integral.
SERVO = _record(_F, "kp_1_s kv_n_m_s ki_n_m limit_n_m decel_rad_s2 target_rad integral_rad")
#: :attr:`Cables.params` as a record (:func:`tendon_forces`); PARAM_NAMES: its entries in order.
TENDON = _record(
    _F,
    "elbow_m wrist_m roll_m rc_e rc_w rc_r rolling_radius_m d_e k_elbow_n_m k_wrist_n_m k_roll_n_m pretension_n "
    "breaking_load_n",
)
PARAM_NAMES: tuple[str, ...] = TENDON.names or ()
#: MuJoCo's C step functions (:class:`~atdm_sitl.plant.mujoco_c.EntryPoints`), the model and data
#: they run on, the address of the model's ``opt.disableflags`` and the sensor stage's bit in it.
MUJOCO = _record(_I, "mj_step mj_step2 mj_check_pos mj_check_vel mj_forward model data disableflags sensor_bit")


def _viewed(dtype: np.dtype) -> np.dtype:
    """The dtype the functions below view their byte arguments as: the record itself under numba,
    which gives its elements attribute access; numpy's ``np.record`` flavour of it when they run as
    plain Python (without the [fast] extra), whose elements have the same attributes."""
    return dtype if HAVE_NUMBA else np.dtype((np.record, dtype))


_ANGLE_V, _HINGE_V, _SERVO_V, _TENDON_V, _MUJOCO_V = (_viewed(d) for d in (ANGLE, HINGE, SERVO, TENDON, MUJOCO))


def plain(records: np.ndarray) -> np.ndarray:
    """``records``' memory as a plain byte array, the form the compiled functions take them in."""
    return records.view(np.uint8)  # shares the memory: writes in compiled code land in ``records``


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


@njit(cache=True)
def set_rotor_thrusts(ctrl, rotor_act, thrusts_n, k):
    """ctrl[rotor actuators] = the k-th step's thrusts (N)."""
    for i in range(rotor_act.shape[0]):
        ctrl[rotor_act[i]] = thrusts_n[k, i]


# ---- servo drive --------------------------------------------------------------------------------


@njit(cache=True)
def servo_torques_n_m(servo_bytes, dt_s, shaft_angles_rad, shaft_rates_rad_s):
    """One evaluation of the cascaded servos (:data:`SERVO` records, as :func:`plain` bytes): output
    torques (N m) for the next step of dt_s; advances the integrals in place (only while unsaturated)."""
    servo = servo_bytes.view(_SERVO_V)
    out = np.empty(servo.shape[0])
    _servo_torques_into(servo, dt_s, shaft_angles_rad, shaft_rates_rad_s, out)
    return out


@njit(cache=True)
def _servo_torques_into(servo, dt_s, shaft_angles_rad, shaft_rates_rad_s, out):
    """:func:`servo_torques_n_m` into ``out`` (the step loop's work array: no allocation per step)."""
    for i in range(servo.shape[0]):
        s = servo[i]
        err = s.target_rad - shaft_angles_rad[i]
        v_cmd = s.kp_1_s * err
        v_stop = math.sqrt(2.0 * s.decel_rad_s2 * abs(err))
        if v_cmd > v_stop:
            v_cmd = v_stop
        elif v_cmd < -v_stop:
            v_cmd = -v_stop
        v_err = v_cmd - shaft_rates_rad_s[i]
        raw = s.kv_n_m_s * v_err + s.ki_n_m * s.integral_rad
        lim = s.limit_n_m
        if raw > lim:
            raw = lim
        elif raw < -lim:
            raw = -lim
        else:
            s.integral_rad += v_err * dt_s  # conditional anti-windup: integrate only while unsaturated
        out[i] = raw


# ---- tendons ------------------------------------------------------------------------------------

_LOSS_TIME_CONSTANT_S = 5e-4  # steel cable's loss time constant: see atdm_sitl.plant.cables (Damping)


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
    state (psi, psi_dot), all length-4 arrays; ``params`` in :data:`PARAM_NAMES` order. Latches breaks
    into ``broken`` (8 flags, CABLE_NAMES order). Returns (joint_n_m (4), capstan_n_m (4), tensions_n (8))."""
    joint, capstan, t = np.empty(4), np.empty(4), np.empty(8)
    _tendon_forces_into(params.view(_TENDON_V)[0], broken, th, th_dot, psi, psi_dot, joint, capstan, t)
    return joint, capstan, t


@njit(cache=True)
def _tendon_forces_into(p, broken, th, th_dot, psi, psi_dot, joint, capstan, t):
    """:func:`tendon_forces` of the :data:`TENDON` record ``p`` into ``joint``, ``capstan`` and ``t``."""
    elbow_m, wrist_m, roll_m = p.elbow_m, p.wrist_m, p.roll_m
    rc_e, rc_w, rc_r, two_r, d_e = p.rc_e, p.rc_w, p.rc_r, 2 * p.rolling_radius_m, p.d_e
    k_elbow, k_wrist, k_roll, pre, brk = p.k_elbow_n_m, p.k_wrist_n_m, p.k_roll_n_m, p.pretension_n, p.breaking_load_n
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


#: The atdm step's work arrays, made once per call (:func:`_tendon_work`): per independent angle its
#: joint and capstan state, the drive torque and the cables' forces on joint and capstan; the tensions.
TendonWork = namedtuple("TendonWork", "th th_dot psi psi_dot motor_n_m joint_n_m capstan_n_m tensions_n")
#: The serial step's work arrays (:func:`_serial_work`): per independent angle its state, its drive
#: shaft's state, the drive torque and the generalised force that makes.
SerialWork = namedtuple("SerialWork", "th th_dot shaft_rad shaft_rate_rad_s motor_n_m joint_n_m")


@njit(cache=True)
def _tendon_work():
    rows = np.empty((7, 4))
    return TendonWork(rows[0], rows[1], rows[2], rows[3], rows[4], rows[5], rows[6], np.empty(8))


@njit(cache=True)
def _serial_work():
    rows = np.empty((6, 4))
    return SerialWork(rows[0], rows[1], rows[2], rows[3], rows[4], rows[5])


@njit(cache=True)
def _joint_state_into(qpos, qvel, angles, th, th_dot):
    for k in range(angles.shape[0]):
        a = angles[k]
        th[k] = qpos[a.qpos] * a.sign
        th_dot[k] = qvel[a.dof] * a.sign


@njit(cache=True)
def _capstan_state_into(qpos, qvel, angles, psi, psi_dot):
    for k in range(angles.shape[0]):
        a = angles[k]
        psi[k] = qpos[a.capstan_qpos]
        psi_dot[k] = qvel[a.capstan_dof]


@njit(cache=True)
def _serial_shafts_into(qpos, qvel, angles, w):
    """Serial drive shafts: angle and rate = ratio x the independent angle's."""
    _joint_state_into(qpos, qvel, angles, w.th, w.th_dot)
    for k in range(angles.shape[0]):
        w.shaft_rad[k] = angles[k].shaft_ratio * w.th[k]
        w.shaft_rate_rad_s[k] = angles[k].shaft_ratio * w.th_dot[k]


@njit(cache=True)
def _spread(qfrc, hinges, q_th, ext_n_m):
    for i in range(hinges.shape[0]):
        h = hinges[i]
        qfrc[h.dof] = h.share * q_th[h.angle] + h.share * ext_n_m[h.angle]


@njit(cache=True)
def _tendon_arm_forces_into(qpos, qvel, qfrc, angles, hinges, ext_n_m, p, broken, w):
    """atdm: qfrc_applied = capstans: drive torque + cable reaction; hinges: the cables' generalised
    forces (+ ext) spread over the coupled hinges; every other dof zero. Latches cable breaks. The
    capstan state and drive torques are in ``w`` already."""
    _joint_state_into(qpos, qvel, angles, w.th, w.th_dot)
    _tendon_forces_into(p, broken, w.th, w.th_dot, w.psi, w.psi_dot, w.joint_n_m, w.capstan_n_m, w.tensions_n)
    qfrc[:] = 0.0
    for k in range(angles.shape[0]):
        qfrc[angles[k].capstan_dof] = w.motor_n_m[k] + w.capstan_n_m[k]
    _spread(qfrc, hinges, w.joint_n_m, ext_n_m)


@njit(cache=True)
def _serial_arm_forces_into(qfrc, angles, hinges, ext_n_m, w):
    """serial: the joint drives' torques (in ``w``; shaft = ratio x independent angle, so Q = ratio x
    torque) spread over the coupled hinges (+ ext); every other dof zero."""
    for k in range(angles.shape[0]):
        w.joint_n_m[k] = angles[k].shaft_ratio * w.motor_n_m[k]
    qfrc[:] = 0.0
    _spread(qfrc, hinges, w.joint_n_m, ext_n_m)


@njit(cache=True)
def _servo_tendon_substep_into(
    qpos, qvel, qfrc, ctrl, angles, hinges, rotor_act, thrusts_n, k, ext_n_m, servo, dt_s, p, broken, w
):
    """atdm with the built-in servo drive: step k's inputs (rotors, drives, cables)."""
    set_rotor_thrusts(ctrl, rotor_act, thrusts_n, k)
    _capstan_state_into(qpos, qvel, angles, w.psi, w.psi_dot)
    _servo_torques_into(servo, dt_s, w.psi, w.psi_dot, w.motor_n_m)
    _tendon_arm_forces_into(qpos, qvel, qfrc, angles, hinges, ext_n_m, p, broken, w)


@njit(cache=True)
def _servo_serial_substep_into(
    qpos, qvel, qfrc, ctrl, angles, hinges, rotor_act, thrusts_n, k, ext_n_m, servo, dt_s, w
):
    """serial with the built-in servo drive: step k's inputs (rotors, joint drives)."""
    set_rotor_thrusts(ctrl, rotor_act, thrusts_n, k)
    _serial_shafts_into(qpos, qvel, angles, w)
    _servo_torques_into(servo, dt_s, w.shaft_rad, w.shaft_rate_rad_s, w.motor_n_m)
    _serial_arm_forces_into(qfrc, angles, hinges, ext_n_m, w)


# One physics step's arm forces from Python, around any other ArmDrive's torques (asked for in Python
# between reading the shafts and applying the forces), and the step loop without MuJoCo's C entry points.


@njit(cache=True)
def serial_shafts(qpos, qvel, angle_bytes):
    """Serial drive shafts' angles and rates (ratio x the independent angle's)."""
    w = _serial_work()
    _serial_shafts_into(qpos, qvel, angle_bytes.view(_ANGLE_V), w)
    return w.shaft_rad, w.shaft_rate_rad_s


@njit(cache=True)
def tendon_arm_forces(qpos, qvel, qfrc, angle_bytes, hinge_bytes, motor_n_m, ext_n_m, params, broken):
    """atdm: qfrc_applied from the drive torques ``motor_n_m`` and the cables (latching breaks)."""
    angles, w = angle_bytes.view(_ANGLE_V), _tendon_work()
    _capstan_state_into(qpos, qvel, angles, w.psi, w.psi_dot)
    w.motor_n_m[:] = motor_n_m
    _tendon_arm_forces_into(
        qpos, qvel, qfrc, angles, hinge_bytes.view(_HINGE_V), ext_n_m, params.view(_TENDON_V)[0], broken, w
    )


@njit(cache=True)
def serial_arm_forces(qfrc, angle_bytes, hinge_bytes, motor_n_m, ext_n_m):
    """serial: qfrc_applied from the joint drives' torques ``motor_n_m``."""
    w = _serial_work()
    w.motor_n_m[:] = motor_n_m
    _serial_arm_forces_into(qfrc, angle_bytes.view(_ANGLE_V), hinge_bytes.view(_HINGE_V), ext_n_m, w)


# ---- n physics steps in one call (MuJoCo's C step functions, atdm_sitl.plant.mujoco_c) ----------


@njit(cache=True)
def checked_forward(mujoco_bytes):
    """mj_step's first half for a readout: the state's checks, then mj_forward (:data:`MUJOCO` record)."""
    c = mujoco_bytes.view(_MUJOCO_V)[0]
    call_model_data(c.mj_check_pos, c.model, c.data)
    call_model_data(c.mj_check_vel, c.model, c.data)
    call_model_data(c.mj_forward, c.model, c.data)


@njit(cache=True)
def sensor_stage_flags(flags, k, n, last_sensors, sensor_bit):
    """``opt.disableflags`` for step k of n: the caller's ``flags``, with MuJoCo's sensor stage
    (``sensor_bit``: mjDSBL_SENSOR) disabled in every step but the last, and in that one too unless
    ``last_sensors``. The compiled loops and the kernel's Python loop both use it."""
    return flags if k == n - 1 and last_sensors else flags | sensor_bit


@njit(cache=True)
def _mj_step(c, k, n, first_is_step2, flags, last_sensors):
    """Step k of n: the second half of a step if the first one's position and velocity stages are
    already computed (a readout's mj_forward of the same state), else the whole mj_step.

    MuJoCo's sensor stage (``c.sensor_bit``, written into ``opt.disableflags`` on top of the caller's
    ``flags``) runs in the last step only, and there only if ``last_sensors``: the sensors feed
    nothing back into the dynamics, and after a call ``sensordata`` holds what it always held, the
    readings of the last step's forward pass. Those of the steps before are never seen (readouts
    compute their own), and they are a good part of a hover step (the force sensors' RNE pass)."""
    store_int32(c.disableflags, sensor_stage_flags(flags, k, n, last_sensors, c.sensor_bit))
    if k == 0 and first_is_step2:
        call_model_data(c.mj_step2, c.model, c.data)
    else:
        call_model_data(c.mj_step, c.model, c.data)


@njit(cache=True)
def servo_steps(
    mujoco_bytes,
    qpos,
    qvel,
    qfrc,
    ctrl,
    angle_bytes,
    hinge_bytes,
    rotor_act,
    servo_bytes,
    dt_s,
    params,
    broken,
    first_is_step2,
    last_sensors,
    thrusts_n,
    ext_n_m,
):
    """The built-in servo drive: ``thrusts_n.shape[0]`` physics steps, each its inputs then the step
    (the order of :mod:`atdm_sitl.plant.plant`): rotors, drives and the atdm arm's cables (``params``,
    ``broken``), or without cables (both None) rotors and the serial arm's joint drives. numba compiles
    one loop per case (``is None`` on an argument is decided when it compiles). The arguments fixed
    for a drive's lifetime come first, bound once (:meth:`atdm_sitl.plant.kernel.StepKernel.use_drive`)."""
    c, angles, hinges = mujoco_bytes.view(_MUJOCO_V)[0], angle_bytes.view(_ANGLE_V), hinge_bytes.view(_HINGE_V)
    servo = servo_bytes.view(_SERVO_V)
    n, flags = thrusts_n.shape[0], load_int32(c.disableflags)
    if params is not None:
        p, tendon_work = params.view(_TENDON_V)[0], _tendon_work()
        for k in range(n):
            _servo_tendon_substep_into(
                qpos,
                qvel,
                qfrc,
                ctrl,
                angles,
                hinges,
                rotor_act,
                thrusts_n,
                k,
                ext_n_m,
                servo,
                dt_s,
                p,
                broken,
                tendon_work,
            )
            _mj_step(c, k, n, first_is_step2, flags, last_sensors)
    else:
        serial_work = _serial_work()
        for k in range(n):
            _servo_serial_substep_into(
                qpos, qvel, qfrc, ctrl, angles, hinges, rotor_act, thrusts_n, k, ext_n_m, servo, dt_s, serial_work
            )
            _mj_step(c, k, n, first_is_step2, flags, last_sensors)
    store_int32(c.disableflags, flags)  # the caller's flags, whatever the last step ran with
