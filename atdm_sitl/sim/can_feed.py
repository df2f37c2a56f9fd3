"""The arm's drives and buses, read for the recorder: currents, temperatures, alarm words, bus load.

:class:`CanFeed` reads a :class:`~atdm_sitl.can.session.CanSession`'s device models (what a host
would read over the bus, without the bus traffic) and its media's wire counters, at a fixed rate of
simulation time, and logs them through :meth:`FlightRecorder.log_actuators` (one series per actuator
role) and :meth:`FlightRecorder.log_bus` (one per CAN channel; the load is the busy fraction of the
wire over the interval since the last reading).
"""

from __future__ import annotations

import enum

from atdm_sitl.can.devices.qdd_ne30 import QddNe30
from atdm_sitl.can.dynamixel_codec import HardwareError
from atdm_sitl.can.innfos_commands import Alarm
from atdm_sitl.recording.samples import ActuatorSample

#: Readings per second of simulation time. Our choice: the drives' currents follow their position
#: loops within tens of milliseconds and their temperatures over seconds; 20 Hz shows both, and a
#: 50 ms window holds some 50 frames of a 1 Mbit/s bus, enough for a steady load figure.
CAN_FEED_RATE_HZ = 20.0


def _flag_names(flags: type[enum.IntFlag], word: int) -> str:
    if not word:  # the usual reading: no alarm, and no pass over the flag class's members
        return ""
    return "|".join(f.name for f in flags if f & word and f.name)


def actuator_sample(role: str, device) -> ActuatorSample:
    """One drive's readout: an INNFOS QDD (motor temperature, alarm word) or an XM430 (its
    temperature, hardware error status)."""
    if isinstance(device, QddNe30):
        word = int(device.alarm_word)
        return ActuatorSample(role, float(device.current_a), float(device.motor_temp_c), word, _flag_names(Alarm, word))
    word = int(device.hardware_error)
    return ActuatorSample(role, float(device.current_a), float(device.temp_c), word, _flag_names(HardwareError, word))


class BusLoads:
    """Each CAN channel's load (the wire's busy fraction since the last reading) and error frames."""

    def __init__(self, can_session) -> None:
        self._can = can_session
        self._last = can_session.stats()

    def read(self) -> list[tuple[str, float, int]]:
        """(channel, load, cumulative error frames) per channel, in the bus layout's order."""
        stats = self._can.stats()
        out = []
        for channel, now in stats.items():
            before = self._last.get(channel)
            out.append((channel, now.load_since(before) if before is not None else 0.0, now.error_frames))
        self._last = stats
        return out


class CanFeed:
    """Polled every tick (cheap when not due); reads and logs every ``1 / rate_hz`` of sim time."""

    def __init__(self, can_session, rate_hz: float = CAN_FEED_RATE_HZ) -> None:
        self._can = can_session
        self._devices = tuple(can_session.rig.devices.items())
        self._period_us = max(1, round(1e6 / rate_hz))
        self._next_us = 0
        self._loads = BusLoads(can_session)

    def poll(self, recorder, time_us: int) -> bool:
        if time_us < self._next_us:
            return False
        self._next_us = time_us + self._period_us
        recorder.log_actuators(time_us, [actuator_sample(role, dev) for role, dev in self._devices])
        for channel, load, errors in self._loads.read():
            recorder.log_bus(time_us, load, errors, bus=channel)
        return True
