"""The filter's past positions and velocities, for measurements that arrive late (GPS).

A fix arrives EKF2_GPS_DELAY after it was true: its innovation compares it with the state buffered
at the measurement time, and every correction is carried into the buffered states too, so the next
fix is not compared with a state that lacks the previous correction (see :mod:`.estimator`).
"""

from __future__ import annotations

import numpy as np

#: The past filter states kept: 1 s at the 125 Hz filter rate (covers EKF2_GPS_DELAY max, 300 ms).
BUFFER_LENGTH = 128


class DelayedStateBuffer:
    """A ring of (time, position, velocity). Each row is stored minus the corrections made before
    it was pushed; a read adds the corrections made so far, so a correction costs six additions."""

    __slots__ = ("_corr", "_i", "_t_us", "_x")

    def __init__(self, length: int = BUFFER_LENGTH) -> None:
        self._t_us = np.full(length, -1, dtype=np.int64)
        self._x = np.zeros((length, 6))
        self._i = 0
        self._corr = [0.0] * 6  # the corrections made since the start

    def push(self, t_us: int, pos: list, vel: list) -> None:
        i = self._i
        self._t_us[i] = t_us
        x, c = pos + vel, self._corr
        self._x[i] = [x[k] - c[k] for k in range(6)]
        self._i = (i + 1) % len(self._t_us)

    def at(self, t_us: int) -> np.ndarray:
        """Position/velocity (6) at the buffered time closest to ``t_us`` (the oldest if older), with
        the corrections made since it was pushed."""
        valid = self._t_us >= 0
        idx = int(np.argmin(np.where(valid, np.abs(self._t_us - t_us), np.iinfo(np.int64).max)))
        return self._x[idx] + self._corr

    def carry(self, p0: list, v0: list, pos: list, vel: list) -> None:
        """Carry the correction that moved the state from (p0, v0) to (pos, vel) into the past states."""
        c = self._corr
        self._corr = [
            c[0] + pos[0] - p0[0],
            c[1] + pos[1] - p0[1],
            c[2] + pos[2] - p0[2],
            c[3] + vel[0] - v0[0],
            c[4] + vel[1] - v0[1],
            c[5] + vel[2] - v0[2],
        ]

    def carry_horizontal(self, n0: float, e0: float, north: float, east: float) -> None:
        """Carry a horizontal position reset (the origin's) from (n0, e0) to (north, east) into the past states."""
        c = self._corr
        self._corr = [c[0] + north - n0, c[1] + east - e0, *c[2:]]
