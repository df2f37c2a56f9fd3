"""Working conditions 2 and 3 (reference §8): the UAV hovers under its flight controller while the arm moves.

One full SITL session per arm (``atdm``, then ``serial``; :func:`atdm_sitl.sim.runner.run_session`):
plant + sensors + lockstep HIL server + a flight stack process (our ``embedded`` autopilot, or a real
PX4 SITL binary). A MAVSDK ground station (a thread of its own, every wait with a deadline) waits for
health, sets the take-off altitude, arms, takes off, and tells the plant side once the vehicle holds
at altitude. **The arm is moved on the plant side** (``on_tick``, the simulation thread,
:meth:`Plant.set_arm_targets` following :mod:`atdm_sitl.studies.motions`), so the same study runs
with PX4, which knows nothing of the arm. After the motion the ground station lands the vehicle,
waits for the auto-disarm, and the session ends (``stop_when``).

Phases on the plant side (simulation time)::

    hold reached -> pose (arm to the motion's start pose, pose_s) -> settle (settle_s, arm at rest:
    the hover reference) -> motion: rest + smooth lead-in (motions.py), then duration_s of the pure
    sinusoid (the metrics window) -> stow (arm back to its stowed pose, pose_s) -> land

**Deviations** (TRUE state, the plant's ground truth at the IMU site, NED/FRD, every 4 ms tick):

- position: ``p(t) - p_hover`` with ``p_hover`` the mean true position over the settle window
  (where the controller actually holds the vehicle with the arm at rest; independent of the flight
  stack's estimator frame). Metrics on ``|p(t) - p_hover|``.
- attitude: the rotation ``R_settled^T R(t)`` with ``R_settled`` the mean attitude of the settle
  window (chordal L2 mean); its rotation angle (rad) is the attitude deviation the metrics use; its
  ZYX roll/pitch/yaw are in the CSV and the plots.

MAV and RMSV (:mod:`atdm_sitl.studies.metrics`) are taken over motion time [0, duration_s), i.e. whole
periods of the pure sinusoid after the smooth start.

**Instability** (documented criterion, our choice): the metrics window is cut into segments of the
longest swinging period T (10 s in both conditions), so that every segment sees the same excitation.
An arm is flagged unstable if the vehicle diverged (|position deviation| > ``DIVERGED_M`` or attitude
deviation > ``DIVERGED_DEG``, which also ends the motion) or, in a window of two periods or more
(``Stability.growth_assessed``; shorter windows are checked for divergence only), if the RMS of the last segment exceeds
``GROWTH_FACTOR`` x the first segment's RMS plus a floor (``POSITION_FLOOR_M``, ``ATTITUDE_FLOOR_RAD``)
for the position deviation or for the **tilt** deviation (roll and pitch, not heading), each RMS
taken about its segment's mean: the growth of the *oscillation* the arm excites. A slow drift of the
hover point (PX4 was seen climbing ~0.3 m over 30 s after its take-off, both arms alike) moves the
segment means, not the oscillation; it stays in the metrics and is reported as ``position_drift_m``. A slow steady heading drift (seen with the
embedded autopilot: a linear ramp of a few degrees over 30 s, larger with the ATDM arm) is a
heading-hold matter, not a growing response to the arm: it is reported as ``heading_drift_deg_s``
(slope of the yaw deviation over the window) and stays in the attitude metrics, but does not set the
flag. The exponential growth rates fitted to the segments' RMS (log-linear) are reported beside it.
Why whole periods: the two halves of one period are not the same excitation (the arm passes through
other poses), and stable embedded-autopilot hovers under wc3 measured a second-half position RMS
1.3-2.1x the first half's, which the growth test would read as growth.

**Sensors** (our choice): the default sensor models except the GPS receiver's random walk (0.02
m/sqrt(s) horizontally), which is switched off and its start-up error set to its final value: the
study measures how the flight control rejects the arm's coupling, not how a receiver wanders.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from atdm_sitl.errors import AtdmError, UsageError
from atdm_sitl.missions.common import mavsdk_log_to
from atdm_sitl.studies import motions
from atdm_sitl.studies.metrics import Metrics, metrics
from atdm_sitl.vehicle.config import VehicleConfig

Condition = Literal["wc2", "wc3"]
CONDITIONS: dict[str, Callable[[], motions.ArmMotion]] = {
    "wc2": motions.working_condition_2,
    "wc3": motions.working_condition_3,
}
ARMS = ("atdm", "serial")
AUTOPILOTS = ("embedded", "px4")

#: Instability criterion (see the module docstring). 1.5x: a bounded periodic response repeats its
#: RMS from period to period to a few per cent; half again is growth, not noise.
GROWTH_FACTOR = 1.5
POSITION_FLOOR_M = 0.02
ATTITUDE_FLOOR_RAD = math.radians(0.5)
#: Beyond these the vehicle has left any hover: the motion stops and the arm is flagged.
DIVERGED_M = 5.0
DIVERGED_DEG = 60.0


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
        if not (math.isfinite(self.altitude_m) and 1.0 <= self.altitude_m <= 50.0):
            raise UsageError(f"hover altitude must be in [1, 50] m, got {self.altitude_m}")
        if not (self.settle_s > 0 and self.pose_s >= 0):
            raise UsageError(f"need settle_s > 0 and pose_s >= 0, got {self.settle_s}, {self.pose_s}")

    def motion(self) -> motions.ArmMotion:
        return CONDITIONS[self.condition]()

    def api_url(self) -> str:
        """Where MAVSDK listens: 14540+N. PX4 sends its offboard (API) link there only for instances
        0..9; above 9 every instance sends to 14549 (PX4 ROMFS init.d-posix/px4-rc.mavlink:
        ``[ "$px4_instance" -gt 9 ] && udp_offboard_port_remote=14549``). Ours always uses 14540+N."""
        n = min(self.instance, 9) if self.autopilot == "px4" else self.instance
        return f"udpin://127.0.0.1:{14540 + n}"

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


# ---- the plant side (simulation thread) -----------------------------------------------------------


class _PlantSide:
    """Moves the arm and samples the truth, after every sensor tick (on_tick), on simulation time only."""

    def __init__(
        self,
        arm: str,
        motion: motions.ArmMotion,
        options: HoverOptions,
        hold_reached: threading.Event,
        motion_done: threading.Event,
        progress: Callable[[Progress], None] | None,
    ) -> None:
        self.arm, self.motion, self.options = arm, motion, options
        self.hold_reached, self.motion_done = hold_reached, motion_done
        self.progress = progress
        self.phase = "flight stack"
        self.diverged = False
        self._t_phase_us = 0
        self._t0_us = 0  # plant time of motion time 0
        self._t_session_us: int | None = None
        self._wall0 = time.monotonic()
        self._next_progress_us = 0
        self._end_us = 0
        self.settle: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.samples: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self._p_hover: np.ndarray | None = None
        self.last_truth = None
        self._r_hover_inv: Rotation | None = None
        self._q_hover = np.array([1.0, 0.0, 0.0, 0.0])

    def on_tick(self, plant) -> None:
        t_us = plant.time_us
        if self._t_session_us is None:
            self._t_session_us, self._wall0 = t_us, time.monotonic()
        phase = self.phase
        if phase == "flight stack":
            if self.hold_reached.is_set():
                plant.set_arm_targets(self.motion.start_angles_rad())
                self._enter("pose", t_us)
        elif phase == "pose":
            if t_us - self._t_phase_us >= self.options.pose_s * 1e6:
                self._enter("settle", t_us)
        elif phase == "settle":
            truth = plant.truth()
            self.settle.append((t_us * 1e-6, truth.position_ned_m.copy(), truth.quat_ned_frd.copy()))
            if t_us - self._t_phase_us >= self.options.settle_s * 1e6:
                pos = np.array([s[1] for s in self.settle])
                self._p_hover = pos.mean(axis=0)
                mean = _rotations(np.array([s[2] for s in self.settle])).mean()
                self._r_hover_inv = mean.inv()
                self._q_hover = mean.as_quat()[[3, 0, 1, 2]]  # w, x, y, z
                self._t0_us = t_us - round(self.motion.start_time_s * 1e6)
                self._end_us = self._t0_us + round(self.options.duration_s * 1e6)
                self._enter("motion", t_us)
        elif phase == "motion":
            tm = (t_us - self._t0_us) * 1e-6
            target = self.motion.angles_rad(min(tm, self.options.duration_s))
            plant.set_arm_targets(target)
            truth = plant.truth()
            q = truth.quat_ned_frd
            self.samples.append(
                (tm, truth.position_ned_m.copy(), q.copy(), target, plant.arm_state().angles_rad.copy())
            )
            dev = np.linalg.norm(truth.position_ned_m - self._p_hover)
            # Rotation angle between unit quaternions, 2 acos |<q_hover, q>| (cheap enough per tick).
            tilt = math.degrees(2.0 * math.acos(min(1.0, abs(float(np.dot(self._q_hover, q))))))
            if dev > DIVERGED_M or tilt > DIVERGED_DEG:
                self.diverged = True
            if t_us >= self._end_us or self.diverged:
                # Back to the stow pose before landing: the motion ends near th = 0, the arm hanging
                # straight down, which would touch the ground first and tip the vehicle over.
                plant.set_arm_targets(np.asarray(plant.vehicle.arm.stow_angles_rad, dtype=float))
                self._enter("stow", t_us)
        elif phase == "stow":
            if t_us - self._t_phase_us >= self.options.pose_s * 1e6:
                self._enter("landing", t_us)
                self.motion_done.set()
        elif phase == "landing":
            self.last_truth = plant.truth()  # how the session ended: on the ground, upright?
        if self.progress is not None and t_us >= self._next_progress_us:
            self._next_progress_us = t_us + 1_000_000
            sim_s = (t_us - self._t_session_us) * 1e-6
            wall = time.monotonic() - self._wall0
            self.progress(
                Progress(
                    self.arm,
                    self.phase,
                    sim_s,
                    sim_s / wall if wall > 0 else 0.0,
                    (t_us - self._t0_us) * 1e-6 if self.phase == "motion" else None,
                )
            )

    def _enter(self, phase: str, t_us: int) -> None:
        self.phase, self._t_phase_us = phase, t_us


def _rotations(q_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(np.asarray(q_wxyz)[:, [1, 2, 3, 0]])  # scipy is scalar-last


# ---- the ground station (its own thread and event loop) --------------------------------------------


class _GroundStation:
    """MAVSDK flying the hover: health, take-off altitude, arm, take off, hold, then (after the motion)
    land and wait for the auto-disarm. Runs in a thread; its outcome is read after the session."""

    def __init__(self, options: HoverOptions, hold_reached: threading.Event, motion_done: threading.Event) -> None:
        self.options = options
        self.hold_reached, self.motion_done = hold_reached, motion_done
        self.finished = threading.Event()
        self.error: BaseException | None = None
        self.log: list[str] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None
        self._thread = threading.Thread(target=self._run, name="hover-ground-station", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def cancel_and_join(self, timeout_s: float = 15.0) -> None:
        loop, task = self._loop, self._task
        if self._thread.is_alive() and loop is not None and task is not None:
            loop.call_soon_threadsafe(task.cancel)
        self._thread.join(timeout_s)

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except asyncio.CancelledError:
            self.error = self.error or HoverStudyError("ground station cancelled: the session ended first")
        except Exception as exc:
            self.error = exc
        finally:
            self.finished.set()

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._task = asyncio.current_task()
        await self._fly()

    async def _first(self, gen, predicate, timeout_s: float, what: str):
        async def scan():
            async for value in gen:
                if predicate(value):
                    return value
            raise HoverStudyError(f"telemetry stream ended while waiting for {what}")

        try:
            return await asyncio.wait_for(scan(), timeout_s)
        except TimeoutError:
            raise HoverStudyError(f"timed out after {timeout_s:g} s (wall) waiting for {what}") from None

    def _note(self, text: str) -> None:
        self.log.append(f"{time.strftime('%H:%M:%S')} {text}")

    async def _fly(self) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
        from mavsdk.plugins.telemetry import FlightMode

        o = self.options
        url = o.api_url()
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mav:
            await mav.add_any_connection(url)
            system = await mav.first_autopilot(timeout_s=o.connect_timeout_s)
            if system is None:
                raise HoverStudyError(f"no autopilot on {url} within {o.connect_timeout_s:g} s")
            self._note("autopilot discovered")
            telemetry, action = TelemetryAsync(system), ActionAsync(system)
            await self._first(telemetry.subscribe_health_all_ok(), bool, o.ready_timeout_s, "health all OK")
            await self._first(telemetry.subscribe_health(), lambda h: h.is_armable, o.ready_timeout_s, "armable")
            await asyncio.wait_for(action.set_takeoff_altitude(o.altitude_m), 10.0)
            await asyncio.wait_for(self._arm(action), 30.0)
            self._note("armed")
            await asyncio.wait_for(action.takeoff(), 10.0)
            await self._first(
                telemetry.subscribe_position(),
                lambda p: abs(p.relative_altitude_m - o.altitude_m) < 0.3,
                o.takeoff_timeout_s,
                f"take-off to {o.altitude_m:g} m",
            )
            await self._first(
                telemetry.subscribe_flight_mode(),
                lambda m: m == FlightMode.HOLD,
                o.takeoff_timeout_s,
                "hold after take-off",
            )
            self._note("holding at altitude")
            self.hold_reached.set()
            m = o.motion()
            # The plant side runs pose + settle + motion in simulation time; at >= 1x real time this
            # wall deadline is generous (and a slower machine still gets 3x the sim seconds).
            budget = 3.0 * (2 * o.pose_s + o.settle_s - m.start_time_s + o.duration_s) + 60.0
            deadline = time.monotonic() + budget
            while not self.motion_done.is_set():
                if time.monotonic() > deadline:
                    raise HoverStudyError(f"the arm motion did not finish within {budget:g} s (wall)")
                await asyncio.sleep(0.05)
            self._note("motion done")
            if o.land:
                await asyncio.wait_for(action.land(), 10.0)
                await self._first(
                    telemetry.subscribe_armed(), lambda a: not a, o.land_timeout_s, "landed and auto-disarmed"
                )
                self._note("landed, disarmed")

    async def _arm(self, action) -> None:
        """Arm, retrying while the flight stack says temporarily rejected (pre-arm checks settling)."""
        from mavsdk.plugins.action import ActionError

        for attempt in range(20):
            try:
                await action.arm()
                return
            except ActionError as exc:
                self._note(f"arm refused ({exc}); retrying")
                if attempt == 19:
                    raise HoverStudyError(f"arming refused: {exc}") from exc
                await asyncio.sleep(1.0)


# ---- one arm ------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class HoverRun:
    """One arm's hover session: samples of the motion phase (incl. the smooth start, t < 0)."""

    arm: str
    time_s: np.ndarray  # motion time
    window: np.ndarray  # the metrics window, t in [0, duration)
    position_ned_m: np.ndarray  # (n, 3) truth
    hover_position_ned_m: np.ndarray  # mean of the settle window
    position_deviation_ned_m: np.ndarray
    attitude_deviation_rad: np.ndarray  # rotation angle of R_settled^T R
    attitude_deviation_rpy_rad: np.ndarray  # (n, 3) ZYX roll, pitch, yaw of R_settled^T R
    tilt_deviation_rad: np.ndarray  # angle between the settled and the current body z axes
    commanded_angles_rad: np.ndarray
    angles_rad: np.ndarray
    diverged: bool
    session: dict  # summary figures of the session (JSON-ready)
    recording: Path | None

    @property
    def position_deviation_m(self) -> np.ndarray:
        return np.linalg.norm(self.position_deviation_ned_m, axis=1)


def fly_arm(
    vehicle: VehicleConfig,
    arm: str,
    options: HoverOptions,
    session_dir: Path,
    *,
    recording: Path | None = None,
    progress: Callable[[Progress], None] | None = None,
) -> HoverRun:
    """One SITL session of ``options.condition`` with ``arm``; raises :class:`HoverStudyError` if the
    flight could not be completed (the session's run.log and autopilot log are in ``session_dir``)."""
    from atdm_sitl.recording.recorder import RecordTarget
    from atdm_sitl.sim.runner import RunOptions, run_session

    if arm not in ARMS:
        raise UsageError(f"arm must be one of {', '.join(ARMS)}; got {arm!r}")
    motion = options.motion()
    hold_reached, motion_done = threading.Event(), threading.Event()
    plant_side = _PlantSide(arm, motion, options, hold_reached, motion_done, progress)
    station = _GroundStation(options, hold_reached, motion_done)
    run_options = RunOptions(
        autopilot=options.autopilot,
        out_dir=session_dir,
        instance=options.instance,
        duration_s=options.session_cap_s(),
        px4_bin=options.px4_bin,
        seed=options.seed,
        variant=arm,
        sensors=sensors_config(),
        record=RecordTarget(path=recording) if recording is not None else None,
    )
    try:
        with mavsdk_log_to(Path(session_dir) / "mavsdk.log"):
            summary = run_session(
                run_options,
                vehicle,
                on_tick=plant_side.on_tick,
                stop_when=station.finished.is_set,
                on_start=lambda plant: station.start(),
            )
    finally:
        station.cancel_and_join()
    notes = "; ".join(station.log[-6:])
    if station.error is not None:
        raise HoverStudyError(
            f"{arm}: the flight failed ({station.error}); session ended by {summary.ended_by}; "
            f"see {session_dir}/run.log [{notes}]"
        ) from station.error
    if not plant_side.samples or not motion_done.is_set():
        raise HoverStudyError(
            f"{arm}: the session ended ({summary.ended_by}) before the arm motion completed; "
            f"see {session_dir}/run.log [{notes}]"
        )
    t = np.array([s[0] for s in plant_side.samples])
    pos = np.array([s[1] for s in plant_side.samples])
    rot = plant_side._r_hover_inv * _rotations(np.array([s[2] for s in plant_side.samples]))
    rpy = rot.as_euler("ZYX")[:, ::-1]  # intrinsic yaw-pitch-roll -> (roll, pitch, yaw)
    p_hover = plant_side._p_hover
    half_tick = 0.5 / run_options.sensors.imu.rate_hz  # samples are one sensor tick apart
    window = (t >= -half_tick) & (t < options.duration_s - half_tick)
    session = {
        "ended_by": summary.ended_by,
        "sim_time_s": summary.sim_time_s,
        "wall_time_s": summary.wall_time_s,
        "real_time_factor": summary.real_time_factor,
        "lockstep_timeouts": summary.lockstep_timeouts,
        "landed": options.land and summary.ended_by == "done",
        "dir": str(session_dir),
    }
    last = plant_side.last_truth
    if last is not None:  # the vehicle's state at the end: the landing left it upright on its feet?
        r = last.rotation_ned_frd
        session.update(
            final_on_ground=bool(last.on_ground),
            final_tilt_deg=math.degrees(math.acos(max(-1.0, min(1.0, float(r[2, 2]))))),
        )
    tilt = np.arccos(np.clip(rot.as_matrix()[:, 2, 2], -1.0, 1.0))
    return HoverRun(
        arm,
        t,
        window,
        pos,
        p_hover,
        pos - p_hover,
        rot.magnitude(),
        rpy,
        tilt,
        np.array([s[3] for s in plant_side.samples]),
        np.array([s[4] for s in plant_side.samples]),
        plant_side.diverged,
        session,
        recording if recording is not None and recording.exists() else None,
    )


# ---- metrics and stability ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Stability:
    """The growth check of one arm (module docstring)."""

    unstable: bool
    diverged: bool
    #: Whether the window held the two whole periods the growth test needs (else divergence only).
    growth_assessed: bool
    segment_s: float
    #: RMS of the oscillation about each segment's mean (position: the NED vector; tilt: roll, pitch).
    position_rms_first_m: float
    position_rms_last_m: float
    tilt_rms_first_rad: float
    tilt_rms_last_rad: float
    position_growth_rate_1_s: float  # fitted exponential rate of the segments' RMS; nan with < 2 segments
    tilt_growth_rate_1_s: float
    heading_drift_deg_s: float  # slope of the yaw deviation over the metrics window
    position_drift_m: float  # |mean deviation of the last segment - that of the first|

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def stability(run: HoverRun, motion: motions.ArmMotion, duration_s: float) -> Stability:
    period = max(p for a, p in zip(motion.amplitudes_rad, motion.periods_s) if a != 0)
    assessed = duration_s >= 2 * period - 1e-9
    segment = period if assessed else duration_s
    n_seg = max(1, int(math.floor(duration_s / segment + 1e-9)))
    t = run.time_s

    sels = [(t >= k * segment) & (t < (k + 1) * segment) & run.window for k in range(n_seg)]

    def seg_rms(y: np.ndarray) -> np.ndarray:
        """RMS of |y - segment mean| per segment (y: n x k): the oscillation, not the offset or drift."""
        return np.array(
            [
                float(np.sqrt(np.mean(np.sum((y[sel] - y[sel].mean(axis=0)) ** 2, axis=1)))) if sel.any() else math.nan
                for sel in sels
            ]
        )

    def rate(rms: np.ndarray) -> float:
        ok = np.isfinite(rms) & (rms > 0)
        if ok.sum() < 2:
            return math.nan
        centres = (np.arange(n_seg) + 0.5) * segment
        return float(np.polyfit(centres[ok], np.log(rms[ok]), 1)[0])

    p, a = seg_rms(run.position_deviation_ned_m), seg_rms(run.attitude_deviation_rpy_rad[:, :2])
    drift_m = (
        float(
            np.linalg.norm(
                run.position_deviation_ned_m[sels[-1]].mean(axis=0) - run.position_deviation_ned_m[sels[0]].mean(axis=0)
            )
        )
        if sels[0].any() and sels[-1].any()
        else math.nan
    )
    if not assessed:
        growing = False  # fewer than two whole periods: no two segments of the same excitation
    else:
        growing = bool(
            p[-1] > GROWTH_FACTOR * p[0] + POSITION_FLOOR_M or a[-1] > GROWTH_FACTOR * a[0] + ATTITUDE_FLOOR_RAD
        )
    w = run.window
    drift = float(np.polyfit(t[w], np.degrees(run.attitude_deviation_rpy_rad[w, 2]), 1)[0]) if w.sum() > 1 else math.nan
    return Stability(
        growing or run.diverged,
        run.diverged,
        assessed,
        segment,
        float(p[0]),
        float(p[-1]),
        float(a[0]),
        float(a[-1]),
        rate(p),
        rate(a),
        drift,
        drift_m,
    )


@dataclass(frozen=True, slots=True)
class ArmHoverResult:
    arm: str
    position: Metrics  # of |p - p_hover| (m)
    attitude: Metrics  # of the rotation angle of R_settled^T R (rad)
    position_max_m: float
    attitude_max_rad: float
    stability: Stability
    #: The attitude deviation split: tilt (roll/pitch: angle between the body z axes) and heading
    #: (|yaw| of R_settled^T R). The heading part carries the flight stack's heading hold and drift.
    tilt: Metrics
    heading: Metrics


@dataclass(frozen=True, slots=True)
class HoverResult:
    options: HoverOptions
    atdm: ArmHoverResult
    serial: ArmHoverResult
    position_ratio: Metrics  # ATDM / serial
    attitude_ratio: Metrics
    tilt_ratio: Metrics
    heading_ratio: Metrics
    assumptions: dict
    runs: tuple[HoverRun, HoverRun]

    def to_json(self) -> dict:
        """``{"atdm": {"position": {"mav", "rmsv"}, "attitude": ..}, "serial": .., "ratio": ..,
        "assumptions": .., "instability": {"atdm": bool, "serial": bool, "criterion": str, "details": ..},
        "sessions": {arm: ..}}``."""
        arm = lambda r: {
            "position": r.position.as_dict(),
            "attitude": r.attitude.as_dict(),
            "tilt": r.tilt.as_dict(),
            "heading": r.heading.as_dict(),
            "position_max_m": r.position_max_m,
            "attitude_max_rad": r.attitude_max_rad,
        }
        return {
            "condition": self.options.condition,
            "atdm": arm(self.atdm),
            "serial": arm(self.serial),
            "ratio": {
                "position": self.position_ratio.as_dict(),
                "attitude": self.attitude_ratio.as_dict(),
                "tilt": self.tilt_ratio.as_dict(),
                "heading": self.heading_ratio.as_dict(),
            },
            "assumptions": self.assumptions,
            "instability": {
                "atdm": self.atdm.stability.unstable,
                "serial": self.serial.stability.unstable,
                "criterion": self.assumptions["instability"],
                "details": {r.arm: r.stability.as_dict() for r in (self.atdm, self.serial)},
            },
            "sessions": {
                r.arm: {**r.session, "recording": str(r.recording) if r.recording else None} for r in self.runs
            },
        }


def summarize(run: HoverRun, motion: motions.ArmMotion, duration_s: float) -> ArmHoverResult:
    w = run.window
    pos, att = run.position_deviation_m[w], run.attitude_deviation_rad[w]
    return ArmHoverResult(
        run.arm,
        metrics(pos),
        metrics(att),
        float(pos.max()),
        float(att.max()),
        stability(run, motion, duration_s),
        metrics(run.tilt_deviation_rad[w]),
        metrics(np.abs(run.attitude_deviation_rpy_rad[w, 2])),
    )


def assumptions(options: HoverOptions, motion: motions.ArmMotion) -> dict:
    """Every choice behind the numbers (JSON-ready)."""
    return {
        "condition": options.condition,
        "autopilot": options.autopilot,
        "hover_altitude_m": options.altitude_m,
        "pose_s": options.pose_s,
        "settle_s": options.settle_s,
        "duration_s": options.duration_s,
        "metrics_window": f"motion time [0, {options.duration_s:g}) s of the pure sinusoid, after the smooth start "
        f"({-motion.start_time_s:g} s: rest at the start pose, then a C2 lead-in)",
        "position_deviation": "|p_true(t) - p_hover|, p_hover = mean true position (IMU site, NED) over the settle "
        "window with the arm at rest at the motion's start pose",
        "attitude_deviation": "rotation angle of R_settled^T R_true(t) (rad), R_settled = chordal mean attitude of "
        "the settle window; per-axis ZYX roll/pitch/yaw in the CSV; split into 'tilt' (angle "
        "between the settled and current body z axes) and 'heading' (|yaw| of R_settled^T R), "
        "the latter carrying the flight stack's heading hold and drift",
        "instability": f"diverged (|dp| > {DIVERGED_M:g} m or attitude > {DIVERGED_DEG:g} deg), or, in a window of "
        f"two longest periods or more (growth_assessed), the RMS over the last period > "
        f"{GROWTH_FACTOR:g} x the first period's RMS + {POSITION_FLOOR_M:g} m for the position, or "
        f"+ {math.degrees(ATTITUDE_FLOOR_RAD):g} deg for the tilt (roll/pitch), each RMS about its "
        f"period's mean (the oscillation; slow drifts are reported as position_drift_m and "
        f"heading_drift_deg_s, not flagged)",
        "sensors": "default models; GPS without random walk, start-up error at its final value",
        "arm_motion": "moved on the plant side (servo targets from atdm_sitl.studies.motions every 4 ms tick); "
        "the flight stack is not told",
        "motion": {
            "name": motion.name,
            "independent_amplitudes_rad": list(motion.amplitudes_rad),
            "physical_amplitudes_rad": list(motion.physical_amplitudes_rad()),
            "periods_s": list(motion.periods_s),
            "start_angles_rad": motion.start_angles_rad().tolist(),
        },
    }


def run_hover(
    vehicle: VehicleConfig,
    options: HoverOptions,
    out_dir: Path,
    *,
    record: bool = True,
    progress: Callable[[Progress], None] | None = None,
) -> HoverResult:
    """Both arms, one session each (``out_dir/<arm>/`` holds its run.log, summary.json and the flight
    stack's log; ``out_dir/<arm>.rrd`` its recording unless ``record`` is False)."""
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
        runs,
    )  # type: ignore[arg-type]


# ---- files -------------------------------------------------------------------------------------------


def write_outputs(result: HoverResult, out_dir: Path) -> list[Path]:
    """``<wc>_<arm>.csv`` per arm, ``<wc>_deviation.png`` and ``<wc>_components.png``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    wc = result.options.condition
    paths = []
    for run in result.runs:
        path = out_dir / f"{wc}_{run.arm}.csv"
        cols = (
            ["time_s"]
            + [f"th{k}_cmd_rad" for k in range(1, 5)]
            + [f"th{k}_rad" for k in range(1, 5)]
            + [f"p{a}_ned_m" for a in "xyz"]
            + [f"dp{a}_ned_m" for a in "xyz"]
            + ["dp_abs_m"]
            + ["droll_rad", "dpitch_rad", "dyaw_rad", "dattitude_rad", "dtilt_rad", "in_metrics_window"]
        )
        data = np.column_stack(
            [
                run.time_s,
                run.commanded_angles_rad,
                run.angles_rad,
                run.position_ned_m,
                run.position_deviation_ned_m,
                run.position_deviation_m,
                run.attitude_deviation_rpy_rad,
                run.attitude_deviation_rad,
                run.tilt_deviation_rad,
                run.window.astype(float),
            ]
        )
        np.savetxt(path, data, fmt="%.9g", delimiter=",", header=",".join(cols), comments="")
        paths.append(path)
    paths.extend(_plots(result, out_dir))
    return paths


def _plots(result: HoverResult, out_dir: Path) -> list[Path]:
    from matplotlib.figure import Figure  # no pyplot: no global state, Agg canvas on savefig

    wc = result.options.condition
    colors = {"atdm": "tab:blue", "serial": "tab:red"}
    fig = Figure(figsize=(11, 6.5), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for run in result.runs:
        axes[0].plot(run.time_s, 100 * run.position_deviation_m, color=colors[run.arm], lw=1.1, label=run.arm)
        axes[1].plot(run.time_s, np.degrees(run.attitude_deviation_rad), color=colors[run.arm], lw=1.1, label=run.arm)
    axes[0].set_ylabel("|position deviation| [cm]")
    axes[1].set_ylabel("attitude deviation [deg]")
    axes[1].set_xlabel("motion time [s] (shaded: smooth start, outside the metrics)")
    for ax in axes:
        ax.axvspan(result.runs[0].time_s[0], 0.0, color="0.9")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(
        f"Working condition {wc[-1]}, hovering ({result.options.autopilot} autopilot): ATDM/serial RMSV "
        f"position {result.position_ratio.rmsv:.3f}, attitude {result.attitude_ratio.rmsv:.3f}"
    )
    p1 = out_dir / f"{wc}_deviation.png"
    fig.savefig(p1, dpi=110)

    fig = Figure(figsize=(11, 8), layout="constrained")
    axes = fig.subplots(3, 2, sharex=True)
    for col, run in enumerate(result.runs):
        for a, name in enumerate(("north", "east", "down")):
            axes[0, col].plot(run.time_s, 100 * run.position_deviation_ned_m[:, a], lw=1, label=name)
        for a, name in enumerate(("roll", "pitch", "yaw")):
            axes[1, col].plot(run.time_s, np.degrees(run.attitude_deviation_rpy_rad[:, a]), lw=1, label=name)
        for k in range(4):
            axes[2, col].plot(run.time_s, run.angles_rad[:, k], lw=1, label=f"th{k + 1}")
        axes[0, col].set_title(run.arm)
        axes[0, col].set_ylabel("position deviation NED [cm]")
        axes[1, col].set_ylabel("attitude deviation [deg]")
        axes[2, col].set_ylabel("joint angle [rad]")
        axes[2, col].set_xlabel("motion time [s]")
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, ncols=4)
    p2 = out_dir / f"{wc}_components.png"
    fig.savefig(p2, dpi=100)
    return [p1, p2]


__all__ = [
    "ARMS",
    "AUTOPILOTS",
    "CONDITIONS",
    "ArmHoverResult",
    "HoverOptions",
    "HoverResult",
    "HoverRun",
    "HoverStudyError",
    "Progress",
    "Stability",
    "assumptions",
    "fly_arm",
    "run_hover",
    "sensors_config",
    "stability",
    "summarize",
    "write_outputs",
]
