"""The plant's step kernel: n physics steps, each its inputs then ``mj_step``, behind one method.

:class:`StepKernel` is built once per plant. It holds the arm's layout as records
(:data:`~atdm_sitl.plant.step_kernel.ANGLE`, :data:`~atdm_sitl.plant.step_kernel.HINGE`), MuJoCo's C
entry points with the model and data they run on (:data:`~atdm_sitl.plant.step_kernel.MUJOCO`,
:mod:`atdm_sitl.plant.mujoco_c`), and the loop that steps the plant's present drive, chosen when the
drive is set (:meth:`StepKernel.use_drive`), not per call:

- the built-in :class:`~atdm_sitl.plant.drives.ServoDrive` with the C entry points: all n steps in one
  compiled call (:func:`~atdm_sitl.plant.step_kernel.servo_steps`, with the atdm arm's cables or
  without them for the serial one);
- any other :class:`~atdm_sitl.plant.drives.ArmDrive` (the CAN device models), or no C entry points on
  this platform: a Python loop that asks the drive for its torques every step, the arm forces compiled,
  ``mj_step`` through the bindings. The same physics, bit for bit (tests/test_plant_step.py).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from functools import partial

import mujoco
import numpy as np

from atdm_sitl.plant.cables import Cables
from atdm_sitl.plant.drives import ArmDrive, ServoDrive
from atdm_sitl.plant.mujoco_c import EntryPoints
from atdm_sitl.plant.step_kernel import (
    ANGLE,
    HINGE,
    MUJOCO,
    checked_forward,
    plain,
    sensor_stage_flags,
    serial_arm_forces,
    serial_shafts,
    servo_steps,
    set_rotor_thrusts,
    tendon_arm_forces,
)

_DSBL_SENSOR = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)


def arm_records(
    hinge_qpos: np.ndarray,
    hinge_dof: np.ndarray,
    hinge_angle: Sequence[int],
    hinge_share: Sequence[float],
    independent: Sequence[int],
    independent_sign: np.ndarray,
    capstans: tuple[np.ndarray, np.ndarray] | None,
    shaft_ratio: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The layout records. Per hinge (7): its qpos and dof address, the independent angle it carries
    and its share of a generalised force on that angle. Per independent angle th_k: the hinge
    ``independent[k]`` whose angle times ``independent_sign[k]`` it is, and its drive's shaft:
    ``capstans`` (qpos and dof addresses; atdm) or the joint at ``shaft_ratio`` times th_k (serial)."""
    angles = np.zeros(len(independent), ANGLE)
    angles["qpos"], angles["dof"], angles["sign"] = hinge_qpos[independent], hinge_dof[independent], independent_sign
    angles["capstan_qpos"], angles["capstan_dof"] = capstans if capstans is not None else (-1, -1)
    angles["shaft_ratio"] = shaft_ratio if shaft_ratio is not None else np.nan
    hinges = np.zeros(len(hinge_dof), HINGE)
    hinges["dof"], hinges["angle"], hinges["share"] = hinge_dof, hinge_angle, hinge_share
    return angles, hinges


class StepKernel:
    """n physics steps of one plant: each step's rotor thrusts and arm forces, then ``mj_step``.

    ``advance(first_is_step2, last_sensors, thrusts_n, ext_n_m)`` runs one physics step per row of
    ``thrusts_n`` (the rotors' thrusts, N) with the external force ``ext_n_m`` on th1..th4 held.
    ``first_is_step2``: the state's position and velocity stages are computed already (a readout's
    forward pass), so the first step runs only ``mj_step2``; ``last_sensors``: MuJoCo's sensor stage
    runs in the last step (in no other: nobody reads it). :meth:`use_drive` binds it to its loop.
    """

    advance: Callable[[bool, bool, np.ndarray, np.ndarray], None]

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        *,
        angles: np.ndarray,
        hinges: np.ndarray,
        rotor_actuators: Sequence[int] | np.ndarray,
        transmission: Cables | None,
        dt_s: float,
        entry_points: EntryPoints | None,
        drive: ArmDrive,
    ) -> None:
        """``angles``, ``hinges``: the layout (:func:`arm_records`); ``entry_points`` None: the Python loop
        for every drive. The plant never replaces ``model`` or ``data``, so the views and C pointers
        taken here stay valid."""
        self.model, self.data, self.dt_s = model, data, dt_s
        self.transmission = transmission
        self.entry_points = entry_points
        self.angles, self.hinges = angles, hinges
        # MjData's arrays keep their memory for the data's lifetime: views taken once for every call.
        self._arrays = (data.qpos, data.qvel, data.qfrc_applied, data.ctrl)
        self._layout = (plain(angles), plain(hinges), np.ascontiguousarray(rotor_actuators, dtype=np.int64))
        self._cables = (transmission.params, transmission.broken_flags) if transmission is not None else None
        self._capstans = (angles["capstan_qpos"].copy(), angles["capstan_dof"].copy())
        self.mujoco: np.ndarray | None = None
        if entry_points is not None:
            c = entry_points
            self.mujoco = np.zeros(1, MUJOCO)
            self.mujoco[0] = (
                c.mj_step,
                c.mj_step2,
                c.mj_checkPos,
                c.mj_checkVel,
                c.mj_forward,
                model._address,
                data._address,
                model._address + c.disableflags_offset,
                _DSBL_SENSOR,
            )
            self._mujoco_bytes = plain(self.mujoco)
        self.use_drive(drive)

    def use_drive(self, drive: ArmDrive) -> None:
        """Step ``drive`` from now on, in the loop it needs (see the module docstring)."""
        self.drive = drive
        if type(drive) is ServoDrive and self.entry_points is not None:
            self._servo_bytes: np.ndarray = plain(drive.shafts)
            # Bound once: the compiled loop's arguments fixed for this drive's lifetime, and no cables
            # (None: numba compiles the serial arm's loop alone) without a transmission.
            fixed = (self._mujoco_bytes, *self._arrays, *self._layout, self._servo_bytes, self.dt_s)
            self.advance = partial(servo_steps, *fixed, *(self._cables or (None, None)))
        else:
            self.advance = self._python_steps

    def _python_steps(self, first_is_step2, last_sensors, thrusts_n, ext_n_m) -> None:
        m, d, dt, drive = self.model, self.data, self.dt_s, self.drive
        tendons = self._cables is not None
        params, broken = self._cables if self._cables is not None else (None, None)
        qpos, qvel, qfrc, ctrl = self._arrays
        angles, hinges, rotors = self._layout
        capstan_qpos, capstan_dof = self._capstans
        n, opt = thrusts_n.shape[0], m.opt
        flags = opt.disableflags
        try:
            for k in range(n):
                opt.disableflags = sensor_stage_flags(flags, k, n, last_sensors, _DSBL_SENSOR)
                set_rotor_thrusts(ctrl, rotors, thrusts_n, k)
                if tendons:
                    shafts, rates = qpos[capstan_qpos], qvel[capstan_dof]
                else:
                    shafts, rates = serial_shafts(qpos, qvel, angles)
                motor = np.asarray(drive.output_torques_n_m(dt, shafts.tolist(), rates.tolist()), dtype=float)
                if tendons:
                    tendon_arm_forces(qpos, qvel, qfrc, angles, hinges, motor, ext_n_m, params, broken)
                else:
                    serial_arm_forces(qfrc, angles, hinges, motor, ext_n_m)
                (mujoco.mj_step2 if k == 0 and first_is_step2 else mujoco.mj_step)(m, d)
        finally:
            opt.disableflags = flags  # the caller's flags, also when a device model raised

    def forward(self) -> None:
        """``mj_step``'s first half on the present state (its checks, then ``mj_forward``): what a
        readout needs, and what lets the next step run only its second half."""
        if self.mujoco is not None:
            checked_forward(self._mujoco_bytes)
        else:
            mujoco.mj_checkPos(self.model, self.data)
            mujoco.mj_checkVel(self.model, self.data)
            mujoco.mj_forward(self.model, self.data)
