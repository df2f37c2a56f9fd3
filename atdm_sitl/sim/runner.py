"""One simulation session: plant + sensors + HIL server + a flight stack, then summary.json and a log.

The flight stack is chosen from :data:`AUTOPILOTS`, a small registry of factories; every entry
speaks the same contract (:class:`Autopilot`) and reaches the plant the same way, as a TCP client of
the HIL server on 127.0.0.1:4560+instance:

- ``embedded``: our own flight stack (:mod:`atdm_sitl.autopilot`), started as a separate process
  that connects like PX4 does; MAVSDK reaches it on UDP 14540+N. The default.
- ``external``: start nothing; wait for any flight stack (a PX4 started by hand, a test peer).
- ``px4``: start the given PX4 SITL binary with the ATDM airframe (:mod:`atdm_sitl.sim.px4_process`).

A session may also record the flight to Rerun (``RunOptions.record``) and place objects in the
scene (``RunOptions.objects``/``fixtures``; their final poses go to ``out_dir/objects.json``), and
drive the arm over the simulated CAN buses (``RunOptions.can``); callers that need the simulation thread (studies that move the arm on
the plant side, the demo's progress) pass ``on_tick``, which runs after every sensor tick.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Protocol

import numpy as np

from atdm_sitl.errors import DeadlineError, UsageError
from atdm_sitl.mavlink.hil_server import HilServer, port_for_instance
from atdm_sitl.recording.recorder import RecordTarget
from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
from atdm_sitl.sim import affinity
from atdm_sitl.sim.arm_channels import ArmChannelMap
from atdm_sitl.sim.lockstep import LinkCounters, LockstepConfig, LockstepLoop
from atdm_sitl.sim.summary import RunSummary
from atdm_sitl.vehicle.config import VehicleConfig


@dataclass(frozen=True, slots=True)
class RunOptions:
    autopilot: str
    out_dir: Path
    instance: int = 0
    speed: float | None = None
    duration_s: float = 60.0
    px4_bin: Path | None = None
    seed: int = 0
    variant: str = "atdm"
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
    #: Where the simulation thread and the flight stack's HIL thread run and how they wait for each
    #: other (``--lockstep-cpu``): ``"auto"`` (spread or pair for the embedded autopilot, nothing for
    #: others), ``"spread"``, ``"pair"``, ``"none"``, or a core number for both (for PX4: all its
    #: threads). Why and how: :mod:`atdm_sitl.sim.affinity`.
    lockstep_cpu: str | int = "auto"


class Autopilot(Protocol):
    """A flight stack the runner starts before the loop and stops after it."""

    name: str

    def start(self, log: logging.Logger) -> None: ...
    def poll(self) -> int | None: ...  # exit code once it has exited
    def stop(self, timeout_s: float = 10.0, log: logging.Logger | None = None) -> int | None: ...


class ExternalAutopilot:
    """Nothing to start: any flight stack may connect to the HIL port."""

    name = "external"

    def start(self, log: logging.Logger) -> None:
        log.info("autopilot 'external': start your flight stack; it must connect to the HIL port")

    def poll(self) -> int | None:
        return None

    def stop(self, timeout_s: float = 10.0, log: logging.Logger | None = None) -> int | None:
        return None


def _px4(options: RunOptions, placement: affinity.LockstepPlacement) -> Autopilot:
    from atdm_sitl.sim.px4_process import Px4Process

    if options.px4_bin is None:
        raise UsageError("--autopilot px4 needs --px4-bin PATH (build/px4_sitl_default/bin/px4)")
    return Px4Process(options.px4_bin, options.instance, options.out_dir / "px4")


def _embedded(options: RunOptions, placement: affinity.LockstepPlacement) -> Autopilot:
    from atdm_sitl.autopilot.process import EmbeddedAutopilotProcess

    # It polls for HIL_SENSOR exactly when the plant polls for its replies (spread placement).
    return EmbeddedAutopilotProcess(
        options.instance,
        options.out_dir / "autopilot.log",
        vehicle_path=options.vehicle_path,
        busy_wait_s=placement.busy_wait_s,
    )


#: name -> factory. Immutable at run time; a new flight stack is one more line here.
AUTOPILOTS: Mapping[str, Callable[[RunOptions, affinity.LockstepPlacement], Autopilot]] = MappingProxyType(
    {
        "embedded": _embedded,
        "external": lambda options, placement: ExternalAutopilot(),
        "px4": _px4,
    }
)
DEFAULT_AUTOPILOT = "embedded"


def make_autopilot(options: RunOptions, placement: affinity.LockstepPlacement) -> Autopilot:
    try:
        factory = AUTOPILOTS[options.autopilot]
    except KeyError:
        raise UsageError(f"unknown autopilot {options.autopilot!r}; choose one of {', '.join(AUTOPILOTS)}") from None
    return factory(options, placement)


def _session_logger(log_file: Path) -> logging.Logger:
    log = logging.getLogger(f"atdm_sitl.run.{id(log_file):x}")
    log.setLevel(logging.INFO)
    log.propagate = False
    handler = logging.FileHandler(log_file, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    return log


def _close_log(log: logging.Logger) -> None:
    for h in list(log.handlers):  # the file handler and whatever on_log added
        log.removeHandler(h)
        h.close()


class _SessionRecording:
    """The recorder of a session and what it learns from the link: arming changes and lockstep metrics."""

    def __init__(self, recorder, loop: LockstepLoop, wall0: Callable[[], float]) -> None:
        self.rec, self.loop, self._wall0 = recorder, loop, wall0
        self._armed: bool | None = None
        self._next_link_us = 0

    def after_tick(self, plant) -> None:
        rec, t = self.rec, plant.time_us
        rec.sample(plant)
        controls = self.loop.latest_controls
        armed = None if controls is None else controls.armed
        if armed != self._armed:
            if armed is not None:
                rec.log_event(t, "INFO", "armed" if armed else "disarmed")
            self._armed = armed
        if t >= self._next_link_us:  # lockstep metrics once per sim second
            wall = time.monotonic() - self._wall0()
            c = self.loop.counters
            rec.log_link(t, (t * 1e-6) / wall if wall > 0 else 0.0, c.lockstep_timeouts)
            self._next_link_us = t + 1_000_000


OBJECTS_JSON = "objects.json"


def write_object_poses(plant, names: list[str], path: Path) -> None:
    """``{name: {"position_ned_m": [n, e, d], "quat_wxyz_nwu": [...]}}`` of the scene's free objects,
    read from MuJoCo (local NED relative to home, like the scenario's poses)."""
    import json

    from atdm_sitl.frames import nwu_to_ned

    out = {}
    for name in names:
        body = plant.data.body(name)
        out[name] = {
            "position_ned_m": [float(v) for v in nwu_to_ned(body.xpos)],
            "quat_wxyz_nwu": [float(v) for v in body.xquat],
        }
    path.write_text(json.dumps({"time_s": plant.time_s, "objects": out}, indent=2) + "\n", encoding="utf-8")


def _pin_flight_stack(autopilot: Autopilot, name: str, cpu: int, log: logging.Logger) -> None:
    """Put the flight stack's HIL end on ``cpu`` (called when it connects, so its helper threads,
    started before, keep every core). Ours runs its HIL loop on its main thread (tid == pid); of
    PX4 we pin every thread; an external stack we did not start cannot be pinned from here."""
    pid = getattr(autopilot, "pid", None)
    if pid is None:
        log.info("lockstep: the flight stack is not ours to pin (core %d asked for)", cpu)
        return
    if name == "embedded":
        pinned = int(affinity.pin_thread(pid, cpu))
    else:
        pinned = affinity.pin_process(pid, cpu)
    log.info("lockstep: %d thread(s) of the %s flight stack (pid %d) pinned to core %d", pinned, name, pid, cpu)


def run_session(
    options: RunOptions,
    vehicle: VehicleConfig,
    *,
    on_log: Callable[[logging.Logger], None] | None = None,
    on_tick: Callable[[object], None] | None = None,
    stop_when: Callable[[], bool] | None = None,
    on_start: Callable[[object], None] | None = None,
    on_recorder: Callable[[object], None] | None = None,
) -> RunSummary:
    """Run one session and write ``out_dir/summary.json`` and ``out_dir/run.log``.

    The HIL port is bound before the flight stack starts, so a taken port fails fast
    (:class:`PortInUseError`, exit code 2) without a PX4 left behind. Ends after ``duration_s`` of
    simulation time, on Ctrl-C, when the flight stack process exits, when ``stop_when()`` says so
    (checked every tick), or when no flight stack connects within the connect deadline; the summary
    says which. ``on_start(plant)`` runs once the plant exists (and its recorder, if any), ``on_tick(plant)``
    after every sensor tick, ``on_recorder(recorder)`` once when the session records (to log events
    from the caller's side on the simulation thread).
    """
    if not options.duration_s > 0:
        raise UsageError(f"--duration must be > 0 s, got {options.duration_s}")
    if options.speed is not None and not options.speed > 0:
        raise UsageError(f"--speed must be > 0, got {options.speed}")
    from atdm_sitl.plant.mjcf import SceneOptions
    from atdm_sitl.plant.plant import Plant

    out = Path(options.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    log_file = out / "run.log"
    log = _session_logger(log_file)
    try:
        if on_log is not None:
            on_log(log)
        port = port_for_instance(options.instance)
        placement = affinity.resolve_placement(options.lockstep_cpu, options.autopilot)
        server = HilServer(port, busy_wait_s=placement.busy_wait_s)
    except BaseException:  # a taken port, a bad placement: the log file is closed all the same
        _close_log(log)
        raise
    autopilot: Autopilot | None = None
    counters = LinkCounters()
    ended_by = "duration"
    exit_code: int | None = None
    wall0 = time.monotonic()
    sim0_us = 0
    plant = None
    recording = None
    recorder = None
    can_session = None
    if options.can_log is not None and not options.can:
        server.close()
        _close_log(log)
        raise UsageError("--can-log needs --can")
    try:
        log.info(
            "lockstep cpu policy %r -> %s (%s on %d usable cores)",
            options.lockstep_cpu,
            placement.name,
            "load not measured" if placement.busy is None else f"{placement.busy:.2f} cores busy",
            len(affinity.thread_cpus()),
        )
        autopilot = make_autopilot(options, placement)
        scene = SceneOptions(
            variant=options.variant,
            physics_dt_s=options.physics_dt_s,  # type: ignore[arg-type]
            objects=tuple(options.objects),
            fixtures=tuple(options.fixtures),
        )
        plant = Plant(vehicle, scene=scene)
        sim0_us = plant.time_us
        if options.can:
            from atdm_sitl.can.session import CanSession

            can_session = CanSession(plant, vehicle, out, can_log=options.can_log, seed=options.seed)
            log.info("CAN: arm driven over the simulated buses; endpoints in %s", can_session.buses_json)
        sensors = SensorSuite(options.sensors, vehicle.environment, np.random.default_rng(options.seed))
        pin_peer = None
        if placement.flight_stack_cpu is not None:
            cpu = placement.flight_stack_cpu
            pin_peer = lambda: _pin_flight_stack(autopilot, options.autopilot, cpu, log)
        loop = LockstepLoop(
            plant,
            sensors,
            server,
            ArmChannelMap(vehicle),
            speed=options.speed,
            config=options.lockstep,
            log=log,
            on_connect=pin_peer,
        )
        log.info(
            "session: autopilot=%s instance=%d port=%d speed=%s duration=%g s",
            options.autopilot,
            options.instance,
            port,
            options.speed,
            options.duration_s,
        )
        if options.record is not None:
            from atdm_sitl.recording.recorder import FlightRecorder

            recorder = FlightRecorder(plant, options.record)
            if recorder.viewer_url:
                log.info("Rerun viewer: %s", recorder.viewer_url)
            recording = _SessionRecording(recorder, loop, lambda: wall0)
            if on_recorder is not None:
                on_recorder(recorder)
        if on_start is not None:
            on_start(plant)
        autopilot.start(log)
        wall0 = time.monotonic()
        ap = autopilot
        checks = {"n": 0}

        def should_stop() -> bool:
            checks["n"] += 1  # a waitpid per tick is cheap, but once per 50 ticks is plenty
            if stop_when is not None and stop_when():
                return True
            return checks["n"] % 50 == 0 and ap.poll() is not None

        hooks = [h for h in ((recording.after_tick if recording else None), on_tick) if h is not None]
        live_plant = plant

        def after_tick() -> None:
            for hook in hooks:
                hook(live_plant)

        try:
            # Pinned only while the loop runs, after the recorder's and CAN servers' threads exist
            # (they inherit nothing) and after the flight stack was spawned (it inherits nothing).
            with affinity.ThreadPin(placement.plant_cpu):
                counters = loop.run(options.duration_s, should_stop, after_tick if hooks else None)
            if ap.poll() is not None:
                ended_by = "autopilot_exited"
            elif stop_when is not None and stop_when():
                ended_by = "done"
        except DeadlineError as exc:
            ended_by = "no_peer"
            counters = loop.report()
            log.error("%s", exc)
        except KeyboardInterrupt:
            ended_by = "interrupted"
            counters = loop.report()
            log.warning("interrupted")
    except KeyboardInterrupt:  # Ctrl-C/SIGTERM while starting up (recorder, flight stack): same clean end
        ended_by = "interrupted"
        log.warning("interrupted before the loop started")
    finally:
        wall_s = time.monotonic() - wall0
        if autopilot is not None:
            exit_code = autopilot.stop(10.0, log)
        server.close()
        if can_session is not None:
            can_session.close()
        if plant is not None and options.objects:
            write_object_poses(plant, [o[0] for o in options.objects], out / OBJECTS_JSON)
        if recorder is not None:
            recorder.log_event(plant.time_us, "INFO", f"session ended: {ended_by}")
            recorder.close()
            if options.record is not None and options.record.path is not None:
                log.info("recording: %s (open it with: atdm-sitl review %s)", options.record.path, options.record.path)
        sim_s = ((plant.time_us if plant is not None else 0) - sim0_us) * 1e-6
        summary = RunSummary.from_counters(
            counters,
            autopilot=options.autopilot,
            instance=options.instance,
            port=port,
            speed=options.speed,
            requested_duration_s=options.duration_s,
            ended_by=ended_by,
            sim_time_s=sim_s,
            wall_time_s=wall_s,
            autopilot_exit_code=exit_code,
            log_file=log_file,
        )
        summary.write(out / "summary.json")
        log.info(
            "summary: sim %.3f s, wall %.3f s, %.1fx real time, %d lockstep timeouts, %d reconnects, ended by %s",
            summary.sim_time_s,
            summary.wall_time_s,
            summary.real_time_factor,
            summary.lockstep_timeouts,
            summary.reconnects,
            summary.ended_by,
        )
        _close_log(log)
    return summary
