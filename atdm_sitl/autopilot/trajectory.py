"""Trajectory generation for the navigator: a point moving along a straight segment with a
trapezoidal speed profile, so the position setpoint moves smoothly and carries the matching velocity
feed-forward (the controller never sees a step).
"""

from __future__ import annotations

import math

import numpy as np

#: Horizontal acceleration of the path profile (PX4 MPC_ACC_HOR default 3 m/s^2; ours 2 m/s^2 so a
#: freshly tuned cascade with the arm's coupling is not pushed to its limits).
PATH_ACCEL_M_S2 = 2.0


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class PathSegment:
    """A point moving from ``start`` to ``end`` with a trapezoidal speed profile."""

    def __init__(
        self, start: np.ndarray, end: np.ndarray, speed_xy: float, speed_up: float, speed_down: float, accel: float
    ) -> None:
        self.start = np.asarray(start, dtype=float).copy()
        self.end = np.asarray(end, dtype=float).copy()
        delta = self.end - self.start
        self.length = float(np.linalg.norm(delta))
        self.unit = delta / self.length if self.length > 1e-9 else np.zeros(3)
        # The fastest speed along the segment that respects the horizontal and vertical limits.
        limits = []
        h = math.hypot(self.unit[0], self.unit[1])
        if h > 1e-9:
            limits.append(speed_xy / h)
        if self.unit[2] < -1e-9:
            limits.append(speed_up / -self.unit[2])
        elif self.unit[2] > 1e-9:
            limits.append(speed_down / self.unit[2])
        self.v_max = min(limits) if limits else 0.0
        self.accel = accel
        self.s = 0.0
        self.v = 0.0
        self._at_end: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def done(self) -> bool:
        return self.s >= self.length - 1e-6

    def step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        remaining = self.length - self.s
        if remaining <= 1e-6:
            self.s, self.v = self.length, 0.0
            # At the end the setpoint no longer moves (a Hold sits here for minutes): the same two
            # read-only arrays every step instead of two numpy operations per 4 ms tick.
            if self._at_end is None:
                pos, vel = self.start + self.unit * self.s, self.unit * self.v
                pos.flags.writeable = vel.flags.writeable = False
                self._at_end = (pos, vel)
            return self._at_end
        v_stop = math.sqrt(2.0 * self.accel * remaining)
        self.v = min(self.v + self.accel * dt, self.v_max, v_stop)
        self.s = min(self.length, self.s + self.v * dt)
        if self.s >= self.length:
            self.v = 0.0
        return self.start + self.unit * self.s, self.unit * self.v
