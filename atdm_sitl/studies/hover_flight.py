"""One arm's hover session (:mod:`atdm_sitl.studies.hover`): the plant side moves the arm and samples
the truth on the simulation thread, the MAVSDK ground station lands the vehicle (and with PX4 also
takes off) on a thread of its own, both observers of one :class:`atdm_sitl.sim.session.Session`.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from atdm_sitl.errors import UsageError
from atdm_sitl.missions.common import mavsdk_log_to
from atdm_sitl.plant.mjcf import Variant
from atdm_sitl.studies import hover, motions
from atdm_sitl.studies.hover import ARMS, HoverOptions, HoverStudyError, Progress, sensors_config
from atdm_sitl.studies.hover_report import DIVERGED_DEG, DIVERGED_M, HoverRun
from atdm_sitl.vehicle.config import VehicleConfig

if TYPE_CHECKING:
    from atdm_sitl.process.zygote import Zygote

# ---- the plant side (simulation thread) -----------------------------------------------------------


class _PlantSide:
    """The session observer that moves the arm and samples the truth after every sensor tick
    (``on_tick``, the simulation thread), on simulation time only. ``hold_reached`` is the ground
    station's word that the vehicle holds at altitude (PX4); None: the plant side tells it from the
    truth (the embedded autopilot's scripted take-off, :meth:`_holding`)."""

    def __init__(
        self,
        arm: str,
        motion: motions.ArmMotion,
        options: HoverOptions,
        hold_reached: threading.Event | None,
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
        self._z_start_m: float | None = None  # the truth's down position when the session started
        self._steady_since_us: int | None = None

    def _holding(self, plant, t_us: int) -> bool:
        """The ground station says so (PX4), or the truth has held the take-off altitude for
        HOLD_TIME_S (the thresholds in :mod:`atdm_sitl.studies.hover`)."""
        if self.hold_reached is not None:
            return self.hold_reached.is_set()
        truth = plant.truth()
        z = float(truth.position_ned_m[2])
        if self._z_start_m is None:
            self._z_start_m = z
        height_m = self._z_start_m - z
        speed = float(np.linalg.norm(truth.velocity_ned_m_s))
        if abs(height_m - self.options.altitude_m) > hover.HOLD_TOLERANCE_M or speed > hover.HOLD_SPEED_M_S:
            self._steady_since_us = None
            return False
        if self._steady_since_us is None:
            self._steady_since_us = t_us
        return t_us - self._steady_since_us >= round(hover.HOLD_TIME_S * 1e6)

    def on_tick(self, plant) -> None:
        t_us = plant.time_us
        if self._t_session_us is None:
            self._t_session_us, self._wall0 = t_us, time.monotonic()
        phase = self.phase
        if phase == "flight stack":
            if self._holding(plant, t_us):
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
            # Rotation angle between unit quaternions, 2 acos |<q_hover, q>|.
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
    """MAVSDK flying the hover: with PX4 health, take-off altitude, arm, take off, hold; then (after
    the motion) land and wait for the auto-disarm. With the embedded autopilot, which takes off by
    itself, it only connects, waits for the motion and lands: nothing it does on wall time reaches
    the measured window. Runs in a thread; its outcome is read after the session."""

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

    # The session observer: it flies once the plant exists and ends the session when it is done.
    def on_start(self, session) -> None:
        self.start()

    def should_stop(self) -> bool:
        return self.finished.is_set()

    def cancel_and_join(self, timeout_s: float = 15.0) -> None:
        loop, task = self._loop, self._task
        if self._thread.is_alive() and loop is not None and task is not None:
            loop.call_soon_threadsafe(task.cancel)
        if self._thread.ident is not None:  # a session that failed to assemble never started it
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
            if o.scripted_takeoff:
                self._note("the autopilot takes off by itself (scripted, simulation time)")
                await self._motion_done(o.ready_timeout_s + o.takeoff_timeout_s)
            else:
                await self._take_off(telemetry, action)
                self.hold_reached.set()
                await self._motion_done(0.0)
            if o.land:
                await asyncio.wait_for(action.land(), 10.0)
                await self._first(
                    telemetry.subscribe_armed(), lambda a: not a, o.land_timeout_s, "landed and auto-disarmed"
                )
                self._note("landed, disarmed")

    async def _take_off(self, telemetry, action) -> None:
        """Health, take-off altitude, arm, take off, Hold in telemetry (PX4; all on wall time)."""
        from mavsdk.plugins.telemetry import FlightMode

        o = self.options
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

    async def _motion_done(self, extra_s: float) -> None:
        """Wait for the plant side's motion (and the take-off, ``extra_s`` of it, when that is not ours)."""
        o = self.options
        m = o.motion()
        # The plant side runs pose + settle + motion in simulation time; at >= 1x real time this
        # wall deadline is generous (and a slower machine still gets 3x the sim seconds).
        budget = 3.0 * (2 * o.pose_s + o.settle_s - m.start_time_s + o.duration_s) + 60.0 + extra_s
        deadline = time.monotonic() + budget
        while not self.motion_done.is_set():
            if time.monotonic() > deadline:
                raise HoverStudyError(f"the arm motion did not finish within {budget:g} s (wall)")
            await asyncio.sleep(0.05)
        self._note("motion done")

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


def fly_arm(
    vehicle: VehicleConfig,
    arm: Variant,
    options: HoverOptions,
    session_dir: Path,
    *,
    recording: Path | None = None,
    progress: Callable[[Progress], None] | None = None,
    zygote: Zygote | None = None,
    lockstep_cpu: str | int = "auto",
) -> HoverRun:
    """One SITL session of ``options.condition`` with ``arm``; raises :class:`HoverStudyError` if the
    flight could not be completed (the session's run.log and autopilot log are in ``session_dir``).
    ``zygote``, ``lockstep_cpu``: as :func:`atdm_sitl.studies.hover.run_hover`'s."""
    from atdm_sitl.autopilot.flight_script import FlightScript
    from atdm_sitl.recording.recorder import RecordTarget
    from atdm_sitl.sim.lockstep import LockstepConfig
    from atdm_sitl.sim.options import RunOptions
    from atdm_sitl.sim.session import Session

    if arm not in ARMS:
        raise UsageError(f"arm must be one of {', '.join(ARMS)}; got {arm!r}")
    motion = options.motion()
    hold_reached, motion_done = threading.Event(), threading.Event()
    scripted = options.scripted_takeoff
    plant_side = _PlantSide(arm, motion, options, None if scripted else hold_reached, motion_done, progress)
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
        # The embedded autopilot's flight on simulation time, step for step (studies/hover.py).
        flight_script=FlightScript(hover.TAKEOFF_AT_S, options.altitude_m) if scripted else None,
        lockstep=LockstepConfig(strict=True) if scripted else LockstepConfig(),
        lockstep_cpu=lockstep_cpu,
    )
    try:
        with (
            mavsdk_log_to(Path(session_dir) / "mavsdk.log"),
            Session(run_options, vehicle, observers=[plant_side, station], zygote=zygote) as session,
        ):
            summary = session.run()
    finally:
        station.cancel_and_join()
    notes = "; ".join(station.log[-6:])
    if station.error is not None:
        raise HoverStudyError(
            f"{arm}: the flight failed ({station.error}); session ended by {summary.ended_by}; "
            f"see {session_dir}/run.log [{notes}]"
        ) from station.error
    if scripted and summary.lockstep_timeouts:
        raise HoverStudyError(
            f"{arm}: the autopilot missed a lockstep reply (strict lockstep: the session lost it), "
            f"so this is not the flight the options define; see {session_dir}/run.log [{notes}]"
        )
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
    assert p_hover is not None  # set when the settle phase ended, before the motion that completed
    half_tick = 0.5 / run_options.sensors.imu.rate_hz  # samples are one sensor tick apart
    window = (t >= -half_tick) & (t < options.duration_s - half_tick)
    session_info = {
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
        session_info.update(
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
        session_info,
        recording if recording is not None and recording.exists() else None,
    )
