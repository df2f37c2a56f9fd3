"""Typed values other layers hand to the recorder (they never pass dicts)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ActuatorSample:
    """One actuator's readout at one instant, as its driver (or the simulated device) reports it.

    ``name`` is stable for a run (e.g. the actuator role "elbow" or "gripper"; it becomes the series
    name). ``alarm_bits`` is the device's alarm word (0: none; for INNFOS the ``Alarm`` flags),
    ``alarm_text`` a readable form of it (e.g. ``"OVER_TEMPERATURE|LOCKED_ROTOR"``) used in the event
    log when the word changes.
    """

    name: str
    current_a: float
    temperature_c: float
    alarm_bits: int = 0
    alarm_text: str = ""
