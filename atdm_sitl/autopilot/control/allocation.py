"""Control allocation for a multirotor: body torques and collective thrust -> rotor thrusts.

Effectiveness (rows roll, pitch, yaw torque in N m about the body FRD axes, and collective thrust in
N; columns rotor thrusts in N), rotor i at r_i (FRD) thrusting along body -z::

    tau_x = -y_i T_i      tau_y = x_i T_i      tau_z = d_i km T_i      T = sum T_i

(r x (0, 0, -T) = (-y T, x T, 0); a CCW rotor, d = +1, reacts with a positive FRD yaw moment, as in
``plant/mjcf.py``). The allocation is the pseudo-inverse (PX4 ``ControlAllocationPseudoInverse``).

Saturation (PX4 ``ControlAllocationSequentialDesaturation`` with airmode off, in spirit): roll and
pitch come first. Their part is scaled down only if its spread alone exceeds a rotor's range; the
collective thrust is then shifted (up or down) so every rotor fits; yaw is added last and scaled so
that no rotor leaves [0, T_max]. So a large yaw demand or a thrust demand at the limits never costs
attitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from atdm_sitl.autopilot.control import kernel as kn


def effectiveness_matrix(
    positions_frd_m: np.ndarray, directions: np.ndarray, moment_coefficient_m: float
) -> np.ndarray:
    """B (4 x n): [tau_x, tau_y, tau_z, T] = B @ rotor thrusts."""
    p = np.asarray(positions_frd_m, dtype=float)
    return np.vstack([-p[:, 1], p[:, 0], np.asarray(directions, dtype=float) * moment_coefficient_m, np.ones(len(p))])


@dataclass(frozen=True, slots=True)
class Allocation:
    """Rotor thrusts (N) and what saturation cost: ``roll_pitch_scale`` and ``yaw_scale`` in [0, 1]
    (1 = delivered in full), ``thrust_shift_n`` the change of collective thrust made to fit."""

    thrusts_n: np.ndarray
    roll_pitch_scale: float
    yaw_scale: float
    thrust_shift_n: float

    @property
    def saturated(self) -> bool:
        return self.roll_pitch_scale < 1.0 or self.yaw_scale < 1.0 or self.thrust_shift_n != 0.0


class Allocator:
    def __init__(self, effectiveness: np.ndarray, max_thrust_n: float) -> None:
        self.effectiveness = np.asarray(effectiveness, dtype=float)
        self.allocation = np.linalg.pinv(self.effectiveness)
        self.max_thrust_n = float(max_thrust_n)
        self._allocation_c = np.ascontiguousarray(self.allocation)

    def allocate(self, torque_frd_n_m: np.ndarray, thrust_n: float) -> Allocation:
        thrusts, rp_scale, yaw_scale, shift = self.allocate_scalar(
            tuple(np.asarray(torque_frd_n_m, dtype=float).tolist()), float(thrust_n)
        )
        return Allocation(np.array(thrusts), rp_scale, yaw_scale, shift)

    def allocate_scalar(self, torque_frd_n_m: tuple, thrust_n: float) -> tuple[list, float, float, float]:
        """:meth:`allocate` on plain floats: (rotor thrusts, roll_pitch_scale, yaw_scale, thrust_shift_n)."""
        # One implementation, compiled (the controller calls it from its per-frame kernel).
        thrusts = np.empty(self.allocation.shape[0])
        tx, ty, tz = (float(v) for v in torque_frd_n_m)
        rp_scale, yaw_scale, shift = kn.allocate(
            self._allocation_c, self.max_thrust_n, tx, ty, tz, float(thrust_n), thrusts
        )
        return thrusts.tolist(), rp_scale, yaw_scale, shift
