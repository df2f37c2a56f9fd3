"""Working conditions 2 and 3 (docs/model.md §8.3, §8.4): the UAV hovers under its flight controller while the arm moves.

One full SITL session per arm (``atdm``, then ``serial``; :class:`atdm_sitl.sim.session.Session`):
plant + sensors + lockstep HIL server + a flight stack process (our ``embedded`` autopilot, or a real
PX4 SITL binary). **The arm is moved on the plant side** (an observer's ``on_tick``, the simulation
thread, :meth:`Plant.set_arm_targets` following :mod:`atdm_sitl.studies.motions`), so the same study
runs with PX4, which knows nothing of the arm. A MAVSDK ground station (a thread of its own, every
wait with a deadline) lands the vehicle after the motion, waits for the auto-disarm, and the session
ends (the ground station's ``should_stop``).

**The take-off, and so the whole measured flight, runs on simulation time with the embedded
autopilot**: the autopilot takes off by itself (its scripted take-off,
:mod:`atdm_sitl.autopilot.flight_script`: at the first simulation time the pre-arm checks pass, to
``altitude_m``), the plant side decides from the truth that the vehicle holds at altitude (within
:data:`HOLD_TOLERANCE_M` of it, slower than :data:`HOLD_SPEED_M_S`, for :data:`HOLD_TIME_S`), and the
lockstep is strict (the plant never advances without the autopilot's reply). Every phase up to the
landing starts at the same simulation time on every run, and the same options give bit-identical
truth, metrics and ratios; only the landing (MAVSDK's command, after the measured window) is on wall
time. **With PX4** the ground station flies the take-off as before (health, take-off altitude, arm,
take off, Hold seen in telemetry, all on wall time) and tells the plant side when it holds: the
simulation time at which the motion starts, and the state then, vary from run to run.

Phases on the plant side (simulation time)::

    hold reached -> pose (arm to the motion's start pose, pose_s) -> settle (settle_s, arm at rest:
    the hover reference) -> motion: rest + smooth lead-in (motions.py), then duration_s of the pure
    sinusoid (the metrics window) -> stow (arm back to its stowed pose, pose_s) -> land

The study in three modules: this one (the options, the driver :func:`run_hover` and the names callers
use), :mod:`atdm_sitl.studies.hover_flight` (one arm's session: the plant side, the ground station)
and :mod:`atdm_sitl.studies.hover_report` (the deviations, the metrics, the instability criterion and
the CSV/PNG outputs; how each number is taken is written down there).

**Sensors** (our choice): the default sensor models except the GPS receiver's random walk (0.02
m/sqrt(s) horizontally), which is switched off and its start-up error set to its final value: the
study measures how the flight control rejects the arm's coupling, not how a receiver wanders.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from atdm_sitl.errors import AtdmError, UsageError
from atdm_sitl.sim.flight_stacks import API_PORT_BASE, check_instance
from atdm_sitl.studies import motions
from atdm_sitl.studies.hover_report import (
    ATTITUDE_FLOOR_RAD,
    DIVERGED_DEG,
    DIVERGED_M,
    GROWTH_FACTOR,
    POSITION_FLOOR_M,
    ArmHoverResult,
    HoverResult,
    HoverRun,
    Stability,
    assumptions,
    stability,
    summarize,
    write_outputs,
)
from atdm_sitl.vehicle.config import VehicleConfig

if TYPE_CHECKING:
    from atdm_sitl.plant.mjcf import Variant
    from atdm_sitl.process.zygote import Zygote

Condition = Literal["wc2", "wc3"]
CONDITIONS: dict[str, Callable[[], motions.ArmMotion]] = {
    "wc2": motions.working_condition_2,
    "wc3": motions.working_condition_3,
}
ARMS: tuple[Variant, Variant] = ("atdm", "serial")
AUTOPILOTS = ("embedded", "px4")
#: The embedded autopilot's scripted take-off: at the first simulation time the pre-arm checks pass.
TAKEOFF_AT_S = 0.0
#: "Holding at altitude" on the plant side (embedded autopilot): the truth's height above where the
#: session started within HOLD_TOLERANCE_M of ``altitude_m`` (the 0.3 m the ground station allowed
#: the estimate's relative altitude) and its speed below HOLD_SPEED_M_S, for HOLD_TIME_S without a break.
HOLD_TOLERANCE_M = 0.3
HOLD_SPEED_M_S = 0.1
HOLD_TIME_S = 2.0


class HoverStudyError(AtdmError):
    """The hover study could not complete a session (no autopilot, refused command, deadline)."""


@dataclass(frozen=True, slots=True)
class HoverOptions:
    """One hover study (both arms). Times are simulation seconds; deadlines are wall seconds."""

    condition: Condition = "wc2"
    duration_s: float = 30.0  # the metrics window: seconds of the pure sinusoid
    autopilot: str = "embedded"
    px4_bin: Path | None = None
    instance: int = 0
    altitude_m: float = 5.0
    pose_s: float = 3.0  # arm from its stowed pose to the motion's start pose, and back after it (not measured)
    settle_s: float = 10.0  # hover with the arm at rest: the reference position and attitude
    land: bool = True
    seed: int = 0
    #: Wall-clock deadlines of the ground station.
    connect_timeout_s: float = 60.0
    ready_timeout_s: float = 180.0
    takeoff_timeout_s: float = 180.0
    land_timeout_s: float = 180.0

    def __post_init__(self) -> None:
        if self.condition not in CONDITIONS:
            raise UsageError(f"condition must be one of {', '.join(CONDITIONS)}; got {self.condition!r}")
        if not (math.isfinite(self.duration_s) and 0 < self.duration_s <= 3600):
            raise UsageError(f"--duration must be in (0, 3600] s, got {self.duration_s}")
        if self.autopilot not in AUTOPILOTS:
            raise UsageError(f"--autopilot must be one of {', '.join(AUTOPILOTS)}; got {self.autopilot!r}")
        if self.autopilot == "px4":
            if self.px4_bin is None:
                raise UsageError("--autopilot px4 needs --px4-bin PATH (or PX4_SITL_BIN)")
            if not Path(self.px4_bin).is_file():
                raise UsageError(f"PX4 binary not found: {self.px4_bin}")
        if not 0 <= self.instance <= 99:
            raise UsageError(f"--instance must be in 0..99, got {self.instance}")
        check_instance(self.autopilot, self.instance)  # the session's rule, before either arm's session starts
        if not (math.isfinite(self.altitude_m) and 1.0 <= self.altitude_m <= 50.0):
            raise UsageError(f"hover altitude must be in [1, 50] m, got {self.altitude_m}")
        if not (self.settle_s > 0 and self.pose_s >= 0):
            raise UsageError(f"need settle_s > 0 and pose_s >= 0, got {self.settle_s}, {self.pose_s}")

    @property
    def scripted_takeoff(self) -> bool:
        """The autopilot takes off by itself, on simulation time (module docstring)."""
        return self.autopilot == "embedded"

    def motion(self) -> motions.ArmMotion:
        return CONDITIONS[self.condition]()

    def api_url(self) -> str:
        """Where MAVSDK listens: 14540+N, the API link of both flight stacks (PX4 only for the
        instances 0..9 the options accept with it, :func:`atdm_sitl.sim.flight_stacks.check_instance`)."""
        return f"udpin://127.0.0.1:{API_PORT_BASE + self.instance}"

    def session_cap_s(self) -> float:
        """Simulation seconds after which a session is given up (start-up, take-off and landing
        allowance of 300 s on top of the study's own phases)."""
        m = self.motion()
        return 300.0 + 2 * self.pose_s + self.settle_s - m.start_time_s + self.duration_s


def sensors_config():
    """The study's sensors: defaults, GPS without random walk (module docstring)."""
    from atdm_sitl.sensors.gps import GpsConfig
    from atdm_sitl.sensors.suite import SensorsConfig

    g = GpsConfig()
    return SensorsConfig(
        gps=dataclasses.replace(
            g,
            eph_initial_m=g.eph_final_m,
            epv_initial_m=g.epv_final_m,
            horizontal_random_walk_m_rt_s=0.0,
            vertical_random_walk_m_rt_s=0.0,
        )
    )


# ---- progress ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Progress:
    """What a progress display gets about once per simulated second (from the simulation thread)."""

    arm: str
    phase: str  # "flight stack" | "pose" | "settle" | "motion" | "stow" | "landing"
    sim_time_s: float  # since the session started
    real_time_factor: float
    motion_time_s: float | None  # motion time (the metrics window is [0, duration)), in phase motion


def run_hover(
    vehicle: VehicleConfig,
    options: HoverOptions,
    out_dir: Path,
    *,
    record: bool = True,
    progress: Callable[[Progress], None] | None = None,
    zygote: Zygote | None = None,
    lockstep_cpu: str | int = "auto",
) -> HoverResult:
    """Both arms, one session each (``out_dir/<arm>/`` holds its run.log, summary.json and the flight
    stack's log; ``out_dir/<arm>.rrd`` its recording unless ``record`` is False). ``zygote`` and
    ``lockstep_cpu``: how each session starts the embedded autopilot and places its lockstep ends
    (:class:`atdm_sitl.sim.session.Session`, ``RunOptions.lockstep_cpu``; a campaign worker's)."""
    from atdm_sitl.studies.hover_flight import fly_arm

    motion = options.motion()
    out_dir = Path(out_dir)
    runs = tuple(
        fly_arm(
            vehicle,
            arm,
            options,
            out_dir / arm,
            recording=out_dir / f"{arm}.rrd" if record else None,
            progress=progress,
            zygote=zygote,
            lockstep_cpu=lockstep_cpu,
        )
        for arm in ARMS
    )
    a, s = (summarize(r, motion, options.duration_s) for r in runs)
    return HoverResult(
        options,
        a,
        s,
        a.position.ratio_to(s.position),
        a.attitude.ratio_to(s.attitude),
        a.tilt.ratio_to(s.tilt),
        a.heading.ratio_to(s.heading),
        assumptions(options, motion),
        (runs[0], runs[1]),
    )


__all__ = [
    "ARMS",
    "ATTITUDE_FLOOR_RAD",
    "AUTOPILOTS",
    "CONDITIONS",
    "DIVERGED_DEG",
    "DIVERGED_M",
    "GROWTH_FACTOR",
    "HOLD_SPEED_M_S",
    "HOLD_TIME_S",
    "HOLD_TOLERANCE_M",
    "POSITION_FLOOR_M",
    "TAKEOFF_AT_S",
    "ArmHoverResult",
    "HoverOptions",
    "HoverResult",
    "HoverRun",
    "HoverStudyError",
    "Progress",
    "Stability",
    "assumptions",
    "run_hover",
    "sensors_config",
    "stability",
    "summarize",
    "write_outputs",
]
