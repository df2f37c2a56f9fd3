"""When a sensor is due, in integer microseconds of simulation time.

Sensors are polled once per simulation tick (the IMU period). A sensor whose period is not a multiple
of the tick (e.g. a 100 Hz magnetometer polled every 4 ms) keeps its phase: the next due time advances
by exactly one period each time it fires, so the long-run rate equals the nominal rate and the
intervals alternate between the neighbouring multiples of the tick (8 and 12 ms for 10 ms at 4 ms).
"""

from __future__ import annotations

from atdm_sitl.errors import UsageError


def period_us_from_rate(rate_hz: float) -> int:
    """The sample period in whole microseconds; rates must be positive and at most 1 MHz."""
    if not rate_hz > 0 or rate_hz > 1e6:
        raise UsageError(f"sensor rate must be in (0, 1e6] Hz, got {rate_hz!r}")
    return int(round(1e6 / rate_hz))


class Cadence:
    """Fires at ``first_us``, ``first_us + period_us``, ... for monotonic query times."""

    __slots__ = ("_next_us", "period_us")

    def __init__(self, period_us: int, first_us: int = 0) -> None:
        if period_us <= 0:
            raise UsageError(f"sensor period must be > 0 us, got {period_us}")
        self.period_us = int(period_us)
        self._next_us = int(first_us)

    @property
    def next_due_us(self) -> int:
        return self._next_us

    def due(self, time_us: int) -> bool:
        """True once per period: the first query at or after each due time.

        If several periods were skipped (the caller polled late), it fires once and realigns to the
        grid after ``time_us`` instead of firing a burst of stale samples.
        """
        if time_us < self._next_us:
            return False
        missed = (time_us - self._next_us) // self.period_us
        self._next_us += (missed + 1) * self.period_us
        return True


class PeriodicSensor:
    """Base of the sensor models: ``period_us`` from the rate, the cadence ``sample`` asks whether it
    is due, and ``period_s``, the step its noise processes are drawn for."""

    def __init__(self, rate_hz: float) -> None:
        self.period_us = period_us_from_rate(rate_hz)
        self._cadence = Cadence(self.period_us)

    @property
    def period_s(self) -> float:
        return self.period_us * 1e-6
