"""Record the plant on its own (no autopilot): open-loop rotor commands and a scripted arm motion.

This is what tests, the benchmark and anyone wanting a recording before the flight stack is attached
use; the flight runner wires :class:`~atdm_sitl.recording.recorder.FlightRecorder` into its own loop
the same way (see that module's docstring for the contract).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from atdm_sitl.recording.recorder import FlightRecorder, RecorderOptions, RecordTarget, Source

#: (sim time s) -> the four joint targets (rad).
ArmMotion = Callable[[float], np.ndarray]
#: (sim time s) -> rotor commands in [0, 1], PX4 motor order.
RotorCommands = Callable[[float], np.ndarray]


@dataclass(frozen=True, slots=True)
class RecordedRun:
    path: Path | None
    samples: int
    sim_time_us: int


def sine_sweep(amplitude_rad: float = 0.5, period_s: float = 2.0) -> ArmMotion:
    """Every joint swings around zero (the roll joint twice as far): excites the mount wrench."""
    scale = np.array([1.0, 0.8, 0.8, 2.0])

    def motion(t_s: float) -> np.ndarray:
        return amplitude_rad * scale * np.sin(2 * np.pi * t_s / period_s)

    return motion


def record_plant_run(
    plant,
    duration_s: float,
    target: RecordTarget | Path,
    *,
    arm_motion: ArmMotion | None = None,
    rotor_commands: RotorCommands | None = None,
    options: RecorderOptions = RecorderOptions(),
    sources: Sequence[Source] = (),
) -> RecordedRun:
    """Step ``plant`` for ``duration_s`` of sim time and record it.

    Controls are updated once per recorder sample period (arm targets are logged as they are set).
    ``rotor_commands`` defaults to the plant's level-hover command on every rotor (open loop: the
    vehicle lifts off its gear and hangs there until the arm's motion tips it). ``sources`` are passed
    to the recorder (polled on every sample; tests use them to log side channels). The recording is closed, complete,
    on return and on any exception (KeyboardInterrupt included).
    """
    if isinstance(target, Path):
        target = RecordTarget(path=target)
    hover = plant.hover_command()
    n_rotors = plant.vehicle.rotors.count
    if rotor_commands is None:

        def rotor_commands(t_s: float) -> np.ndarray:
            return np.full(n_rotors, hover)

    end_us = plant.time_us + round(duration_s * 1e6)
    with FlightRecorder(plant, target, options, sources=sources) as rec:
        steps = max(1, round(1.0 / (options.sample_rate_hz * plant.physics_dt_s)))
        while plant.time_us < end_us:
            t_s = plant.time_s
            plant.set_rotor_commands(rotor_commands(t_s))
            if arm_motion is not None:
                angles = np.asarray(arm_motion(t_s), dtype=float)
                plant.set_arm_targets(angles)
                rec.log_arm_targets(plant.time_us, angles)
            rec.sample(plant)
            plant.step(steps)
        rec.sample(plant)  # the end instant
        return RecordedRun(target.path, rec.samples, plant.time_us)
