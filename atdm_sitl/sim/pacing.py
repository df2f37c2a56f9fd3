"""Pacing: how simulation time relates to wall time.

``speed=None`` runs as fast as the lockstep allows; ``speed=x`` holds simulation time at ``x`` times
wall time (1.0 = real time). Wall time is used here and nowhere else in the loop. The pacer never
catches up a backlog by racing: if the simulation falls more than ``max_lag_s`` behind (a stalled
peer, a slow machine), it re-anchors instead of running flat out afterwards.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class Pacer:
    def __init__(
        self,
        speed: float | None,
        *,
        max_lag_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if speed is not None and not speed > 0:
            raise ValueError(f"speed must be > 0 or None, got {speed!r}")
        self.speed = speed
        self._max_lag_s = max_lag_s
        self._clock, self._sleep = clock, sleep
        self._wall0: float | None = None
        self._sim0_us = 0

    def reset(self, sim_time_us: int) -> None:
        """Anchor: ``sim_time_us`` corresponds to now."""
        self._wall0, self._sim0_us = self._clock(), sim_time_us

    def wait(self, sim_time_us: int) -> None:
        """Sleep until wall time catches up with ``sim_time_us`` (no-op when unpaced)."""
        if self.speed is None:
            return
        if self._wall0 is None:
            self.reset(sim_time_us)
            return
        target = self._wall0 + (sim_time_us - self._sim0_us) * 1e-6 / self.speed
        delay = target - self._clock()
        if delay > 0:
            self._sleep(delay)
        elif -delay > self._max_lag_s:
            self.reset(sim_time_us)
