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


def effectiveness_matrix(positions_frd_m: np.ndarray, directions: np.ndarray,
                         moment_coefficient_m: float) -> np.ndarray:
    """B (4 x n): [tau_x, tau_y, tau_z, T] = B @ rotor thrusts."""
    p = np.asarray(positions_frd_m, dtype=float)
    return np.vstack([-p[:, 1], p[:, 0], np.asarray(directions, dtype=float) * moment_coefficient_m,
                      np.ones(len(p))])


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
        # Rows of the pseudo-inverse as float tuples: the 6 x 4 product is cheaper in scalar Python
        # than one numpy call per vector (this runs every 4 ms).
        self._rows = tuple(tuple(r) for r in self.allocation.tolist())

    def allocate(self, torque_frd_n_m: np.ndarray, thrust_n: float) -> Allocation:
        thrusts, rp_scale, yaw_scale, shift = self.allocate_scalar(tuple(np.asarray(torque_frd_n_m, dtype=float).tolist()),
                                                                   float(thrust_n))
        return Allocation(np.array(thrusts), rp_scale, yaw_scale, shift)

    def allocate_scalar(self, torque_frd_n_m: tuple, thrust_n: float) -> tuple[list, float, float, float]:
        """:meth:`allocate` on plain floats: (rotor thrusts, roll_pitch_scale, yaw_scale, thrust_shift_n)."""
        t_max = self.max_thrust_n
        tx, ty, tz = torque_frd_n_m
        rows = self._rows
        rp = [r[0] * tx + r[1] * ty for r in rows]
        spread = max(rp) - min(rp)
        rp_scale = 1.0 if spread <= t_max else t_max / spread
        base = [r[3] * thrust_n + rp_scale * v for r, v in zip(rows, rp)]
        lo, hi = min(base), max(base)
        shift = 0.0
        if lo < 0.0:
            shift = -lo
        elif hi > t_max:
            shift = t_max - hi
        # The collective direction of a symmetric rotor set is uniform: a shift moves every rotor equally.
        base = [b + shift for b in base]
        yaw = [r[2] * tz for r in rows]
        # Largest fraction of the yaw demand every rotor can take.
        yaw_scale = 1.0
        for b, y in zip(base, yaw):
            if y > 0.0:
                yaw_scale = min(yaw_scale, (t_max - b) / y)
            elif y < 0.0:
                yaw_scale = min(yaw_scale, -b / y)
        yaw_scale = max(0.0, yaw_scale)
        thrusts = [min(max(b + yaw_scale * y, 0.0), t_max) for b, y in zip(base, yaw)]
        return thrusts, rp_scale, yaw_scale, shift
