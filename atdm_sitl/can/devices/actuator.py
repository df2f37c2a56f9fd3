"""What both actuator models keep the same way (:mod:`.qdd_ne30`, :mod:`.xm430`): the motor current
as a first-order lag of its command, the plant's load-lost report, and the faults a test injects
with ``hold`` (their cause stays present until released)."""

from __future__ import annotations

import math


class ActuatorModel:
    """Base of the device models: the state named above, and :meth:`release_alarm`."""

    def __init__(self, current_time_constant_s: float) -> None:
        self.current_a = 0.0
        self.load_lost = False
        #: Fault bits whose injected cause is still present (the device's clear or reboot keeps them).
        self.held_faults = 0
        self._current_time_constant_s = current_time_constant_s
        # The current lag's factor 1 - exp(-dt/tau), for the step length it was computed for.
        self._lag_dt_s, self._lag_a = 0.0, 0.0

    def _lag_for(self, dt_s: float) -> None:
        """Recompute the current lag's factor for a new step length (the step calls it only then)."""
        self._lag_dt_s, self._lag_a = dt_s, 1.0 - math.exp(-dt_s / self._current_time_constant_s)

    def _remember_held(self, bits: int, hold: bool) -> None:
        if hold:
            self.held_faults |= int(bits)

    def release_alarm(self, bits: int | None = None) -> None:
        """The injected cause of ``bits`` (default: all) has passed; the device's clear or reboot
        clears them from now on."""
        self.held_faults &= 0 if bits is None else ~int(bits)
