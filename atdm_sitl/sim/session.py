"""One simulation session: plant + sensors + HIL server + a flight stack, then summary.json and a log.

::

    with Session(options, vehicle, observers=[...]) as session:
        summary = session.run()

Entering the session assembles it, each resource entered once into one :class:`contextlib.ExitStack`:
``run.log``, the HIL port (bound before any flight stack starts, so a taken port fails fast with
:class:`~atdm_sitl.errors.PortInUseError`, exit code 2, and no PX4 is left behind), the flight stack
(:mod:`atdm_sitl.sim.flight_stacks`; started by ``run``), the plant with its scene objects (their
final poses go to ``out_dir/objects.json``), the CAN buses
(``RunOptions.can``), sensors and the lockstep loop, and the Rerun recorder (``RunOptions.record``).
:meth:`Session.run` starts the flight stack, runs the loop, then tears everything down in reverse
order and writes ``summary.json``; leaving the ``with`` block tears down whatever was built when
``run`` never ran or failed, errors and KeyboardInterrupt included. Nothing outlives a session (no
thread, socket, file, log handler or child process; a native Rerun viewer window asked for with
``--spawn`` is the user's and stays open), so one process can run a campaign of them.

A session ends after ``duration_s`` of simulation time (``ended_by`` "duration"), when the flight
stack process exits ("autopilot_exited"), when an observer asks ("done"), when no flight stack
connects within the connect deadline ("no_peer"), or on Ctrl-C ("interrupted", also while starting
up); the summary says which.

Callers watch and steer a session through observers (:class:`SessionObserver`): ``on_start`` once
the plant exists, ``on_tick`` on the simulation thread after every sensor tick (studies that move the
arm on the plant side, the demo's progress), ``should_stop`` every tick, ``on_end`` with the summary.
The recorder's own bookkeeping (arming changes, arm targets, lockstep metrics, the CAN rig's drives
and buses, the flight stack's onboard stream) is one such observer
(:class:`~atdm_sitl.recording.session_observer.RecordingObserver`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from atdm_sitl.errors import AtdmError, DeadlineError, UsageError
from atdm_sitl.mavlink.hil_protocol import port_for_instance
from atdm_sitl.mavlink.hil_server import HilServer
from atdm_sitl.sensors.suite import SensorSuite
from atdm_sitl.sim import affinity
from atdm_sitl.sim.arm_channels import ArmChannelMap
from atdm_sitl.sim.flight_stacks import Autopilot, make_autopilot, pin_flight_stack
from atdm_sitl.sim.lockstep import LinkCounters, LockstepLoop
from atdm_sitl.sim.options import RunOptions
from atdm_sitl.sim.summary import RunSummary
from atdm_sitl.vehicle.config import VehicleConfig

OBJECTS_JSON = "objects.json"
#: The flight stack's process is polled for an exit once per this many stop checks (one per tick):
#: a waitpid per tick would do, but a fifth of a simulated second is soon enough to notice.
AUTOPILOT_POLL_TICKS = 50


class SessionObserver:
    """Watches (and may end) a session. Every hook is optional: subclass and override the ones you
    need, or pass any object with some of these methods; a hook left out costs nothing per tick.

    - ``on_start(session)``: once, on the thread that runs the session, when the plant, the CAN buses
      and the recorder exist (``session.plant``, ``session.recorder``) and before the flight stack
      starts (a ground station may connect as soon as it heartbeats).
    - ``on_tick(plant)``: after every sensor tick, on the simulation thread.
    - ``should_stop() -> bool``: checked every tick; True ends the session (``ended_by`` "done").
    - ``on_end(summary)``: once, after everything is torn down and ``summary.json`` is written.
    """

    def on_start(self, session: Session) -> None:
        pass

    def on_tick(self, plant) -> None:
        pass

    def should_stop(self) -> bool:
        return False

    def on_end(self, summary: RunSummary) -> None:
        pass


def _hooks(observers: Sequence[object], name: str) -> list[Callable]:
    """The observers' ``name`` hooks that do something (not absent, not the base class's no-op)."""
    base = getattr(SessionObserver, name)
    hooks = []
    for observer in observers:
        hook = getattr(observer, name, None)
        if hook is not None and getattr(hook, "__func__", None) is not base:
            hooks.append(hook)
    return hooks


class _StopCheck:
    """``LockstepLoop.run``'s should_stop: an observer asks (asked every check), or the flight stack
    has exited (polled every :data:`AUTOPILOT_POLL_TICKS` checks)."""

    def __init__(self, observer_stops: Sequence[Callable[[], bool]], autopilot: Autopilot) -> None:
        self._stops = tuple(observer_stops)
        self._autopilot = autopilot
        self._checks_to_poll = AUTOPILOT_POLL_TICKS

    def observer_asked(self) -> bool:
        return any(stop() for stop in self._stops)

    def __call__(self) -> bool:
        for stop in self._stops:
            if stop():
                return True
        self._checks_to_poll -= 1
        if self._checks_to_poll > 0:
            return False
        self._checks_to_poll = AUTOPILOT_POLL_TICKS
        return self._autopilot.poll() is not None


def write_object_poses(plant, names: list[str], path: Path) -> None:
    """``{name: {"position_ned_m": [n, e, d], "quat_wxyz_nwu": [...]}}`` of the scene's free objects,
    read from MuJoCo (local NED relative to home, like the scenario's poses)."""
    from atdm_sitl.frames import nwu_to_ned

    out = {}
    for name in names:
        body = plant.data.body(name)
        out[name] = {
            "position_ned_m": [float(v) for v in nwu_to_ned(body.xpos)],
            "quat_wxyz_nwu": [float(v) for v in body.xquat],
        }
    path.write_text(json.dumps({"time_s": plant.time_s, "objects": out}, indent=2) + "\n", encoding="utf-8")


def _session_logger(log_file: Path) -> logging.Logger:
    """The session's own logger, writing ``run.log``. Not registered with :mod:`logging` (nothing
    global to accumulate over a campaign of sessions) and not propagating (a caller's root handlers
    do not see the session's lines twice)."""
    log = logging.Logger(f"atdm_sitl.session.{log_file.parent.name}", logging.INFO)
    log.propagate = False
    handler = logging.FileHandler(log_file, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    log.addHandler(handler)
    return log


class Session:
    """One HIL session (module docstring). ``log_handlers`` also receive ``run.log``'s lines (the CLI
    echoes them to the terminal); the session removes and closes them when it ends."""

    def __init__(
        self,
        options: RunOptions,
        vehicle: VehicleConfig,
        *,
        observers: Sequence[object] = (),
        log_handlers: Sequence[logging.Handler] = (),
    ) -> None:
        if not options.duration_s > 0:
            raise UsageError(f"--duration must be > 0 s, got {options.duration_s}")
        if options.speed is not None and not options.speed > 0:
            raise UsageError(f"--speed must be > 0, got {options.speed}")
        if options.can_log is not None and not options.can:
            raise UsageError("--can-log needs --can")
        self.options, self.vehicle = options, vehicle
        self.out_dir = Path(options.out_dir)
        self.log_file = self.out_dir / "run.log"
        self.port = port_for_instance(options.instance)
        self._observers = tuple(observers)
        self._log_handlers = tuple(log_handlers)
        self.log: logging.Logger | None = None
        self.placement: affinity.LockstepPlacement | None = None
        self.server: HilServer | None = None
        self.autopilot: Autopilot | None = None
        self.plant = None
        self.can = None
        self.loop: LockstepLoop | None = None
        self.recorder = None
        self.summary: RunSummary | None = None
        self._stack: contextlib.ExitStack | None = None
        self._entered = False
        self._interrupted_while_assembling = False
        self._ended_by = "duration"
        self._counters = LinkCounters()
        self._exit_code: int | None = None
        self._sim0_us = 0
        self._wall0 = time.monotonic()
        self._wall_end: float | None = None  # when teardown began: its time is not the session's

    @property
    def wall_start_s(self) -> float:
        """``time.monotonic()`` when the flight stack was started (until then: the session's start)."""
        return self._wall0

    # -- assembly ---------------------------------------------------------------------------------

    def __enter__(self) -> Session:
        if self._entered:
            raise AtdmError("a session is entered once; make a new Session for the next run")
        self._entered = True
        self._wall0 = time.monotonic()
        with contextlib.ExitStack() as stack:
            self._assemble(stack)
            self._stack = stack.pop_all()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _assemble(self, stack: contextlib.ExitStack) -> None:
        options = self.options
        self.out_dir.mkdir(parents=True, exist_ok=True)
        log = _session_logger(self.log_file)
        stack.callback(self._detach_log_handlers, log)
        for handler in self._log_handlers:
            log.addHandler(handler)
        self.log = log
        self.placement = placement = affinity.resolve_placement(options.lockstep_cpu, options.autopilot)
        self.server = stack.enter_context(HilServer(self.port, busy_wait_s=placement.busy_wait_s))
        stack.callback(self._write_summary)  # from here on every end writes summary.json
        try:
            self._assemble_world(stack, log, placement)
        except KeyboardInterrupt:  # Ctrl-C/SIGTERM while starting up (the recorder): the same clean end
            self._interrupted_while_assembling = True
            self._ended_by = "interrupted"
            log.warning("interrupted before the loop started")

    def _assemble_world(
        self, stack: contextlib.ExitStack, log: logging.Logger, placement: affinity.LockstepPlacement
    ) -> None:
        from atdm_sitl.plant.mjcf import SceneOptions
        from atdm_sitl.plant.plant import Plant

        options, vehicle = self.options, self.vehicle
        log.info(
            "lockstep cpu policy %r -> %s (%s on %d usable cores)",
            options.lockstep_cpu,
            placement.name,
            "load not measured" if placement.busy is None else f"{placement.busy:.2f} cores busy",
            len(affinity.thread_cpus()),
        )
        self.autopilot = autopilot = make_autopilot(options, placement)
        scene = SceneOptions(
            variant=options.variant,
            physics_dt_s=options.physics_dt_s,  # type: ignore[arg-type]
            objects=tuple(options.objects),
            fixtures=tuple(options.fixtures),
        )
        self.plant = plant = Plant(vehicle, scene=scene)
        self._sim0_us = plant.time_us
        if options.objects:
            names = [o[0] for o in options.objects]
            stack.callback(lambda: write_object_poses(plant, names, self.out_dir / OBJECTS_JSON))
        if options.can:
            from atdm_sitl.can.session import CanSession

            self.can = stack.enter_context(
                CanSession(plant, vehicle, self.out_dir, can_log=options.can_log, seed=options.seed)
            )
            log.info("CAN: arm driven over the simulated buses; endpoints in %s", self.can.buses_json)
        sensors = SensorSuite(options.sensors, vehicle.environment, np.random.default_rng(options.seed))
        pin_peer = None
        if placement.flight_stack_cpu is not None:
            cpu = placement.flight_stack_cpu
            pin_peer = lambda: pin_flight_stack(autopilot, options.autopilot, cpu, log)
        self.loop = LockstepLoop(
            plant,
            sensors,
            self.server,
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
            self.port,
            options.speed,
            options.duration_s,
        )
        if options.record is not None:
            from atdm_sitl.recording.recorder import FlightRecorder

            self.recorder = FlightRecorder(plant, options.record)
            stack.callback(self._close_recorder)
            if self.recorder.viewer_url:
                log.info("Rerun viewer: %s", self.recorder.viewer_url)
            from atdm_sitl.recording.onboard import OnboardListener
            from atdm_sitl.recording.session_observer import RecordingObserver

            onboard = OnboardListener.open(options.instance, log)
            if onboard is not None:
                stack.callback(onboard.close)
            observer = RecordingObserver(
                self.recorder, self.loop, lambda: self.wall_start_s, can=self.can, onboard=onboard
            )
            self._observers = (observer, *self._observers)

    # -- the run ----------------------------------------------------------------------------------

    def run(self) -> RunSummary:
        """Start the flight stack, run the loop until the session ends, tear everything down and
        write ``summary.json`` and the summary line of ``run.log``; returns the summary. A session
        runs once. Called outside a ``with`` block, it assembles the session first."""
        if self.summary is not None or (self._entered and self._stack is None):
            raise AtdmError("a session runs once; make a new Session for the next run")
        if not self._entered:
            self.__enter__()
        try:
            if not self._interrupted_while_assembling:
                self._run()
        finally:
            self.close()
        assert self.summary is not None
        return self.summary

    def _run(self) -> None:
        assert self.log is not None and self.loop is not None and self.autopilot is not None
        assert self._stack is not None and self.placement is not None
        log, loop, autopilot = self.log, self.loop, self.autopilot
        try:
            for hook in _hooks(self._observers, "on_start"):
                hook(self)
            self._stack.callback(self._stop_flight_stack)  # the first thing torn down
            autopilot.start(log)
        except KeyboardInterrupt:  # Ctrl-C/SIGTERM while the flight stack starts: same clean end
            self._ended_by = "interrupted"
            log.warning("interrupted before the loop started")
            return
        self._wall0 = time.monotonic()
        stop = _StopCheck(_hooks(self._observers, "should_stop"), autopilot)
        tick_hooks = _hooks(self._observers, "on_tick")
        plant = self.plant

        def after_tick() -> None:
            for hook in tick_hooks:
                hook(plant)

        try:
            # Pinned only while the loop runs, after the recorder's and CAN servers' threads exist
            # (they inherit nothing) and after the flight stack was spawned (it inherits nothing).
            with affinity.ThreadPin(self.placement.plant_cpu):
                self._counters = loop.run(self.options.duration_s, stop, after_tick if tick_hooks else None)
            if autopilot.poll() is not None:
                self._ended_by = "autopilot_exited"
            elif stop.observer_asked():
                self._ended_by = "done"
        except DeadlineError as exc:
            self._ended_by = "no_peer"
            self._counters = loop.report()
            log.error("%s", exc)
        except KeyboardInterrupt:
            self._ended_by = "interrupted"
            self._counters = loop.report()
            log.warning("interrupted")

    # -- teardown (ExitStack callbacks, in reverse order of assembly) ------------------------------

    def close(self) -> None:
        """Tear down whatever was built, in reverse order; writes ``summary.json`` if the session got
        as far as its HIL port. Idempotent."""
        stack, self._stack = self._stack, None
        if stack is None:
            return
        self._wall_end = time.monotonic()
        stack.close()
        if self.summary is not None:
            for hook in _hooks(self._observers, "on_end"):
                hook(self.summary)

    def _stop_flight_stack(self) -> None:
        assert self.autopilot is not None
        self._exit_code = self.autopilot.stop(10.0, self.log)

    def _close_recorder(self) -> None:
        recorder, options = self.recorder, self.options
        recorder.log_event(self.plant.time_us, "INFO", f"session ended: {self._ended_by}")
        recorder.close()
        if options.record is not None and options.record.path is not None:
            assert self.log is not None
            self.log.info("recording: %s (open it with: atdm-sitl review %s)", options.record.path, options.record.path)

    def _write_summary(self) -> None:
        assert self.log is not None
        sim_s = ((self.plant.time_us if self.plant is not None else 0) - self._sim0_us) * 1e-6
        wall_end = self._wall_end if self._wall_end is not None else time.monotonic()
        summary = RunSummary.from_counters(
            self._counters,
            autopilot=self.options.autopilot,
            instance=self.options.instance,
            port=self.port,
            speed=self.options.speed,
            requested_duration_s=self.options.duration_s,
            ended_by=self._ended_by,
            sim_time_s=sim_s,
            wall_time_s=wall_end - self._wall0,
            autopilot_exit_code=self._exit_code,
            log_file=self.log_file,
        )
        summary.write(self.out_dir / "summary.json")
        self.log.info(
            "summary: sim %.3f s, wall %.3f s, %.1fx real time, %d lockstep timeouts, %d reconnects, ended by %s",
            summary.sim_time_s,
            summary.wall_time_s,
            summary.real_time_factor,
            summary.lockstep_timeouts,
            summary.reconnects,
            summary.ended_by,
        )
        self.summary = summary

    @staticmethod
    def _detach_log_handlers(log: logging.Logger) -> None:
        for handler in list(log.handlers):  # the file handler and the caller's
            log.removeHandler(handler)
            handler.close()
