"""What one simulation session is asked to do: :class:`RunOptions`, the ``atdm-sitl run`` options as data."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from atdm_sitl.autopilot.flight_script import FlightScript
from atdm_sitl.plant.mjcf import Variant
from atdm_sitl.recording.recorder import RecordTarget
from atdm_sitl.sensors.suite import SensorsConfig
from atdm_sitl.sim.lockstep import LockstepConfig


@dataclass(frozen=True, slots=True)
class RunOptions:
    autopilot: str
    out_dir: Path
    instance: int = 0
    #: Times real time; None = as fast as lockstep allows (what studies and tests run at).
    speed: float | None = None
    #: Simulation seconds; None = no end (Ctrl-C, SIGTERM, the flight stack exiting or an observer).
    duration_s: float | None = 60.0
    px4_bin: Path | None = None
    seed: int = 0
    variant: Variant = "atdm"
    physics_dt_s: float = 0.001
    sensors: SensorsConfig = field(default_factory=SensorsConfig)
    lockstep: LockstepConfig = field(default_factory=LockstepConfig)
    #: The vehicle file the session was loaded from (handed to a flight stack we start); None = packaged.
    vehicle_path: Path | None = None
    #: Record the flight to Rerun (file, native viewer or web viewer); None = no recording.
    record: RecordTarget | None = None
    #: Objects and fixtures in the world (variant and physics_dt_s come from these options).
    objects: tuple = ()
    fixtures: tuple = ()
    #: Drive the arm through the simulated CAN/TTL devices, served on socketcand + ptys
    #: (:class:`atdm_sitl.can.session.CanSession`; endpoints in ``out_dir/buses.json``).
    can: bool = False
    #: Log every CAN frame to this file (.blf/.asc/.log); needs ``can``.
    can_log: Path | None = None
    #: socketcand's TCP port on 127.0.0.1 (0: any free one, named in ``buses.json``).
    can_port: int = 0
    #: Where the simulation thread and the flight stack's HIL thread run and how they wait for each
    #: other (``--lockstep-cpu``): ``"auto"`` (spread or pair for the embedded autopilot, nothing for
    #: others), ``"spread"``, ``"pair"``, ``"none"``, or a core number for both (for PX4: all its
    #: threads). Why and how: :mod:`atdm_sitl.sim.affinity`.
    lockstep_cpu: str | int = "auto"
    #: Record the embedded autopilot's ground link to this telemetry log (.tlog); None = no log.
    tlog: Path | None = None
    #: The embedded autopilot's scripted take-off, on simulation time (a flight no ground station's
    #: wall-clock timing reaches, :mod:`atdm_sitl.autopilot.flight_script`); None = commands only.
    flight_script: FlightScript | None = None
