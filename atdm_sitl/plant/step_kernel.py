"""The plant's compiled per-physics-step work before ``mj_step``: rotor thrusts into the actuators and
the arm's generalised forces into ``qfrc_applied``. Numba, ``cache=True`` (later processes load the
machine code from ``__pycache__``; the first compile is reported in bench/plant_step.py).

Why compiled: at 1 kHz physics the scalar Python of the rotor lag, eight cables and four servos cost
~2.5x a hover ``mj_step``; one call here per step costs about a microsecond. What the step does, in
order, is written once, in :mod:`atdm_sitl.plant.plant`; the formulas live in their own modules
(:func:`atdm_sitl.plant.drives.servo_torques_n_m`, :func:`atdm_sitl.plant.tendons.tendon_forces`,
:mod:`atdm_sitl.plant.tendon_geometry`) and are only called here.

All functions take MuJoCo's own arrays (``qpos``, ``qvel``, ``qfrc_applied``, ``ctrl`` views) and the
plant's index arrays (:class:`ArmLayout`), resolved once from MJCF names:

- ``ind_q``/``ind_v``/``ind_sign``: qpos/dof address and sign of the hinge that carries each
  independent angle th1..th4;
- ``cap_q``/``cap_v``: qpos/dof address of the four capstans (atdm; empty for serial);
- ``spread_dof``/``spread_src``/``spread_w``: for each of the seven hinges, its dof, the independent
  angle it carries and its share ``sign / count`` of a generalised force on that angle.

``ext_n_m`` is an external generalised force on th1..th4 (zeros for a plain step), added as
:meth:`Plant.apply_joint_torques` adds it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from atdm_sitl.plant.drives import servo_torques_n_m
from atdm_sitl.plant.tendons import tendon_forces


@dataclass(frozen=True, slots=True)
class ArmLayout:
    ind_q: np.ndarray
    ind_v: np.ndarray
    ind_sign: np.ndarray
    cap_q: np.ndarray
    cap_v: np.ndarray
    spread_dof: np.ndarray
    spread_src: np.ndarray
    spread_w: np.ndarray

    def joints(self) -> tuple[np.ndarray, ...]:
        """The layout arrays in the order the kernels take them after (qpos, qvel, qfrc)."""
        return (self.ind_q, self.ind_v, self.ind_sign, self.cap_q, self.cap_v,
                self.spread_dof, self.spread_src, self.spread_w)


@njit(cache=True)
def _joint_state(qpos, qvel, ind_q, ind_v, ind_sign):
    n = ind_q.shape[0]
    th, th_dot = np.empty(n), np.empty(n)
    for k in range(n):
        th[k] = qpos[ind_q[k]] * ind_sign[k]
        th_dot[k] = qvel[ind_v[k]] * ind_sign[k]
    return th, th_dot


@njit(cache=True)
def _capstan_state(qpos, qvel, cap_q, cap_v):
    psi, psi_dot = np.empty(4), np.empty(4)
    for k in range(4):
        psi[k] = qpos[cap_q[k]]
        psi_dot[k] = qvel[cap_v[k]]
    return psi, psi_dot


@njit(cache=True)
def _spread(qfrc, spread_dof, spread_src, spread_w, q_th, ext_n_m):
    for i in range(spread_dof.shape[0]):
        w = spread_w[i]
        qfrc[spread_dof[i]] = w * q_th[spread_src[i]] + w * ext_n_m[spread_src[i]]


@njit(cache=True)
def set_rotor_thrusts(ctrl, rotor_act, thrusts_n, k):
    """ctrl[rotor actuators] = the k-th step's thrusts (N)."""
    for i in range(rotor_act.shape[0]):
        ctrl[rotor_act[i]] = thrusts_n[k, i]


@njit(cache=True)
def tendon_arm_forces(qpos, qvel, qfrc, ind_q, ind_v, ind_sign, cap_q, cap_v, spread_dof, spread_src, spread_w,
                      motor_n_m, ext_n_m, tendon_params, broken):
    """atdm: qfrc_applied = capstans: drive torque + cable reaction; hinges: the cables' generalised
    forces (+ ext) spread over the coupled hinges; every other dof zero. Latches cable breaks."""
    th, th_dot = _joint_state(qpos, qvel, ind_q, ind_v, ind_sign)
    psi, psi_dot = _capstan_state(qpos, qvel, cap_q, cap_v)
    joint, capstan, _ = tendon_forces(tendon_params, broken, th, th_dot, psi, psi_dot)
    qfrc[:] = 0.0
    for k in range(4):
        qfrc[cap_v[k]] = motor_n_m[k] + capstan[k]
    _spread(qfrc, spread_dof, spread_src, spread_w, joint, ext_n_m)


@njit(cache=True)
def serial_arm_forces(qpos, qvel, qfrc, ind_q, ind_v, ind_sign, cap_q, cap_v, spread_dof, spread_src, spread_w,
                      motor_n_m, ext_n_m, shaft_ratio):
    """serial: the joint drives' torques (shaft = ratio x independent angle, so Q = ratio x torque)
    spread over the coupled hinges (+ ext); every other dof zero."""
    q_th = shaft_ratio * motor_n_m
    qfrc[:] = 0.0
    _spread(qfrc, spread_dof, spread_src, spread_w, q_th, ext_n_m)


@njit(cache=True)
def serial_shafts(qpos, qvel, ind_q, ind_v, ind_sign, shaft_ratio):
    """Serial drive shafts: angle and rate = ratio x the independent angle's."""
    th, th_dot = _joint_state(qpos, qvel, ind_q, ind_v, ind_sign)
    return shaft_ratio * th, shaft_ratio * th_dot


@njit(cache=True)
def servo_tendon_substep(qpos, qvel, qfrc, ind_q, ind_v, ind_sign, cap_q, cap_v, spread_dof, spread_src, spread_w,
                         ctrl, rotor_act, thrusts_n, k, ext_n_m, servo_params, servo_state, dt_s,
                         tendon_params, broken):
    """atdm with the built-in servo drive: one physics step's inputs (rotors, drives, cables)."""
    set_rotor_thrusts(ctrl, rotor_act, thrusts_n, k)
    psi, psi_dot = _capstan_state(qpos, qvel, cap_q, cap_v)
    motor = servo_torques_n_m(servo_params, servo_state, dt_s, psi, psi_dot)
    tendon_arm_forces(qpos, qvel, qfrc, ind_q, ind_v, ind_sign, cap_q, cap_v, spread_dof, spread_src, spread_w,
                      motor, ext_n_m, tendon_params, broken)


@njit(cache=True)
def servo_serial_substep(qpos, qvel, qfrc, ind_q, ind_v, ind_sign, cap_q, cap_v, spread_dof, spread_src, spread_w,
                         ctrl, rotor_act, thrusts_n, k, ext_n_m, servo_params, servo_state, dt_s, shaft_ratio):
    """serial with the built-in servo drive: one physics step's inputs (rotors, joint drives)."""
    set_rotor_thrusts(ctrl, rotor_act, thrusts_n, k)
    shaft, shaft_rate = serial_shafts(qpos, qvel, ind_q, ind_v, ind_sign, shaft_ratio)
    motor = servo_torques_n_m(servo_params, servo_state, dt_s, shaft, shaft_rate)
    serial_arm_forces(qpos, qvel, qfrc, ind_q, ind_v, ind_sign, cap_q, cap_v, spread_dof, spread_src, spread_w,
                      motor, ext_n_m, shaft_ratio)
