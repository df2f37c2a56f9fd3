"""One simulation session: plant + sensors + HIL server + a flight stack, then summary.json and a log.

::

    with Session(options, vehicle, observers=[...]) as session:
        summary = session.run()

Entering the session assembles it, each resource entered once into one :class:`contextlib.ExitStack`:
``run.log``, the HIL port (bound before any flight stack starts, so a taken port fails fast with
:class:`~atdm_sitl.errors.PortInUseError`, exit code 2, and no PX4 is left behind), the flight stack
(:mod:`atdm_sitl.sim.flight_stacks`; started by ``run``), the plant with its scene objects (final
poses in ``out_dir/objects.json``), the CAN buses (``RunOptions.can``), sensors and the lockstep
loop, and the Rerun recorder (``RunOptions.record``).
:meth:`Session.run` starts the flight stack, runs the loop, then tears everything down in reverse
order and writes ``summary.json``; leaving the ``with`` block tears down whatever was built when
``run`` never ran or failed, errors and KeyboardInterrupt included. Nothing outlives a session (no
thread, socket, file, log handler or child process; a native Rerun viewer window asked for with
``--spawn`` is the user's and stays open), so one process can run a campaign of them; what such a
process keeps between sessions is its own to pass in (``zygote``, the template process the embedded
autopilot is forked from).

A session ends after ``duration_s`` of simulation time (``ended_by`` "duration"; None: no end), when
the flight stack exits ("autopilot_exited"), when an observer asks ("done"), when no flight stack
connects in time ("no_peer"), or on Ctrl-C ("interrupted", also while starting up).

Callers watch and steer a session through observers (:class:`SessionObserver`): ``on_start`` once
the plant exists, ``on_tick`` on the simulation thread after every sensor tick (studies that move the
arm on the plant side, the demo's progress), ``should_stop`` every tick, ``on_end`` with the summary.
The recorder's own bookkeeping (arming changes, arm targets, lockstep metrics, the CAN rig's drives
and buses, the flight stack's onboard stream) is one such observer
(:class:`~atdm_sitl.sim.recording_observer.RecordingObserver`), and so is
the session's :class:`~atdm_sitl.sim.faults.FaultMonitor` (broken or slack cables, joints past their
limits, drive alarms, lockstep timeouts, a lost peer: run.log, STATUSTEXT, recording, ``faults`` in
summary.json). A flight stack that ends on its own by a signal or a non-zero exit is a crash: an
ERROR in run.log and ``autopilot_crashed`` in the summary (``atdm-sitl run`` then exits with
:data:`EXIT_FLIGHT_STACK_CRASHED`).

``on_lockstep`` marks the moment the flight stack engages lockstep: only from then on does the plant
(and with it every simulated CAN/TTL device, which runs on simulation time) advance, so that is when
the session writes ``buses.json`` (``RunOptions.can``) for clients to connect.

``summary.json`` names the flight stack's log (``flight_log``, relative to ``out_dir``, or null):
the embedded autopilot writes ``flight.ulg`` itself; PX4's newest ``.ulg`` is copied to ``px4.ulg``
once PX4 has stopped; ``arm_log`` is the arm's topics the session logs for a flight stack that does
not (:mod:`atdm_sitl.sim.arm_telemetry`).
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from atdm_sitl.errors import AtdmError, DeadlineError, UsageError
from atdm_sitl.mavlink.hil_protocol import port_for_instance
from atdm_sitl.mavlink.hil_server import HilServer
from atdm_sitl.sensors.suite import SensorSuite
from atdm_sitl.sim import affinity
from atdm_sitl.sim.arm_channels import ArmChannelMap
from atdm_sitl.sim.arm_telemetry import session_arm_telemetry
from atdm_sitl.sim.faults import FAULT_KINDS, FaultMonitor
from atdm_sitl.sim.flight_stacks import (
    Autopilot,
    check_instance,
    collect_flight_log,
    make_autopilot,
    pin_flight_stack,
    shared_port_warning,
)
from atdm_sitl.sim.lockstep import LinkCounters, LockstepLoop
from atdm_sitl.sim.objects import OBJECTS_JSON, write_object_poses
from atdm_sitl.sim.options import RunOptions
from atdm_sitl.sim.status_text import StatusTextSender
from atdm_sitl.sim.summary import RunSummary, signal_name
from atdm_sitl.vehicle.config import VehicleConfig

if TYPE_CHECKING:
    from atdm_sitl.can.session import CanSession
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.process.zygote import Zygote
    from atdm_sitl.recording.recorder import FlightRecorder

#: The flight stack's process is polled for an exit once per this many stop checks (one per tick):
#: a waitpid per tick would do, but a fifth of a simulated second is soon enough to notice.
AUTOPILOT_POLL_TICKS = 50
#: ``atdm-sitl run``'s exit code when the flight stack crashed (1 is click's error, 2 a usage error).
EXIT_FLIGHT_STACK_CRASHED = 3


class SessionObserver:
    """Watches (and may end) a session. Every hook is optional: subclass and override the ones you
    need, or pass any object with some of these methods; a hook left out costs nothing per tick.

    - ``on_start(session)``: once, on the thread that runs the session, when the plant, the CAN buses
      and the recorder exist (``session.plant``, ``session.recorder``) and before the flight stack
      starts (a ground station may connect as soon as it heartbeats).
    - ``on_tick(plant)``: after every sensor tick, on the simulation thread.
    - ``on_lockstep(session)``: on the simulation thread, each time a flight stack engages lockstep.
    - ``should_stop() -> bool``: checked every tick; True ends the session (``ended_by`` "done").
    - ``on_end(summary)``: once, after everything is torn down and ``summary.json`` is written.
    """

    def on_start(self, session: Session) -> None: ...

    def on_tick(self, plant) -> None: ...

    def on_lockstep(self, session: Session) -> None: ...

    def should_stop(self) -> bool:
        return False

    def on_end(self, summary: RunSummary) -> None: ...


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
    echoes them to the terminal); the session removes and closes them when it ends. ``zygote``: the
    embedded autopilot is forked from it (:func:`atdm_sitl.autopilot.process.autopilot_zygote`)."""

    def __init__(
        self,
        options: RunOptions,
        vehicle: VehicleConfig,
        *,
        observers: Sequence[object] = (),
        log_handlers: Sequence[logging.Handler] = (),
        zygote: Zygote | None = None,
    ) -> None:
        if options.duration_s is not None and not 0 < options.duration_s < float("inf"):
            raise UsageError(f"--duration must be a finite number > 0 s (or none), got {options.duration_s}")
        if options.speed is not None and not 0 < options.speed < float("inf"):
            raise UsageError(f"--speed must be a finite number > 0, got {options.speed}")
        check_instance(options.autopilot, options.instance)
        if options.can_log is not None and not options.can:
            raise UsageError("--can-log needs --can")
        self.options, self.vehicle = options, vehicle
        self.out_dir = Path(options.out_dir)
        self.log_file = self.out_dir / "run.log"
        self.port = port_for_instance(options.instance)
        self._observers = tuple(observers)
        self._log_handlers = tuple(log_handlers)
        self._zygote = zygote
        self.log: logging.Logger | None = None
        self.placement: affinity.LockstepPlacement | None = None
        self.server: HilServer | None = None
        self.autopilot: Autopilot | None = None
        self.plant: Plant | None = None
        self.can: CanSession | None = None
        self.loop: LockstepLoop | None = None
        self.recorder: FlightRecorder | None = None
        self.faults: FaultMonitor | None = None
        self.summary: RunSummary | None = None
        self._stack: contextlib.ExitStack | None = None
        self._entered = False
        self._interrupted_while_assembling = False
        self._ended_by = "duration"
        self._counters = LinkCounters()
        self._exit_code: int | None = None
        self._flight_log: str | None = None
        self._arm_log: str | None = None
        self._autopilot_crashed = False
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
        if (warning := shared_port_warning(options.autopilot, options.instance)) is not None:
            log.warning("%s", warning)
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
        self.autopilot = autopilot = make_autopilot(options, placement, self._zygote)
        scene = SceneOptions(
            variant=options.variant,
            physics_dt_s=options.physics_dt_s,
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
                CanSession(
                    plant,
                    vehicle,
                    self.out_dir,
                    can_log=options.can_log,
                    port=options.can_port,
                    seed=options.seed,
                    publish=False,
                )
            )
            log.info(
                "CAN: arm driven over the simulated buses, socketcand on 127.0.0.1:%d; endpoints in %s once "
                "the flight stack engages lockstep (the devices run on simulation time)",
                self.can.port,
                self.can.buses_json,
            )
        sensors = SensorSuite(options.sensors, vehicle.environment, np.random.default_rng(options.seed))
        arm_telemetry, self._arm_log = session_arm_telemetry(stack, plant, self.can, options.autopilot, self.out_dir)
        pin_peer = None
        if placement.flight_stack_cpu is not None:
            cpu = placement.flight_stack_cpu
            pin_peer = lambda: pin_flight_stack(autopilot, options.autopilot, cpu, log)
        self.loop = LockstepLoop(
            plant,
            sensors,
            self.server,  # type: ignore[arg-type]  # bound in the step before this one
            ArmChannelMap(vehicle),
            speed=options.speed,
            config=options.lockstep,
            log=log,
            on_connect=pin_peer,
            on_lockstep=self._on_lockstep,
            arm_telemetry=arm_telemetry,
        )
        log.info(
            "session: autopilot=%s instance=%d port=%d speed=%s duration=%s",
            options.autopilot,
            options.instance,
            self.port,
            "max" if options.speed is None else f"{options.speed:g}",
            "none (until Ctrl-C or the flight stack ends)"
            if options.duration_s is None
            else f"{options.duration_s:g} s",
        )
        if options.record is not None:
            from atdm_sitl.recording.recorder import FlightRecorder

            self.recorder = FlightRecorder(plant, options.record)
            stack.callback(self._close_recorder)
            if self.recorder.viewer_url:
                log.info("Rerun viewer: %s", self.recorder.viewer_url)
            from atdm_sitl.recording.onboard import OnboardListener
            from atdm_sitl.sim.recording_observer import RecordingObserver

            onboard = OnboardListener.open(options.instance, log)
            if onboard is not None:
                stack.callback(onboard.close)
            observer = RecordingObserver(
                self.recorder, self.loop, lambda: self.wall_start_s, can=self.can, onboard=onboard
            )
            self._observers = (observer, *self._observers)
        notices = stack.enter_context(StatusTextSender(options.instance, self.loop.config.component_id))
        self.faults = FaultMonitor(log, notices)
        self._observers = (self.faults, *self._observers)

    def _on_lockstep(self) -> None:
        if self.can is not None and not self.can.published:
            self.can.publish()
            assert self.log is not None
            self.log.info("CAN: lockstep engaged, the devices answer; endpoints in %s", self.can.buses_json)
        for hook in _hooks(self._observers, "on_lockstep"):
            hook(self)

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
        finally:
            if self.faults is not None:
                self.faults.check()  # what the last ticks did, before the recorder closes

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
        assert self.autopilot is not None and self.log is not None
        on_its_own = self.autopilot.poll()  # exited before we stop it
        self._exit_code = self.autopilot.stop(10.0, self.log)
        if on_its_own is not None and on_its_own != 0:
            self._autopilot_crashed = True
            sig = signal_name(on_its_own)
            self.log.error(
                "the flight stack (%s) crashed: %s at sim time %.3f s",
                self.options.autopilot,
                f"killed by {sig}" if sig else f"exit code {on_its_own}",
                (self.plant.time_us if self.plant is not None else 0) * 1e-6,
            )
        assert self.log is not None
        self._flight_log = collect_flight_log(self.autopilot, self.out_dir, self.log)

    def _close_recorder(self) -> None:
        # Registered on the exit stack only once the recorder exists (the plant before it).
        recorder, options = self.recorder, self.options
        recorder.log_event(self.plant.time_us, "INFO", f"session ended: {self._ended_by}")  # type: ignore[union-attr]
        recorder.close()  # type: ignore[union-attr]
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
            flight_log=self._flight_log,
            arm_log=self._arm_log,
            autopilot_crashed=self._autopilot_crashed,
            faults=self.faults.counts if self.faults is not None else dict.fromkeys(FAULT_KINDS, 0),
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
        if any(summary.faults.values()):
            self.log.warning("faults: %s", ", ".join(f"{k} {n}" for k, n in summary.faults.items() if n))
        self.summary = summary

    @staticmethod
    def _detach_log_handlers(log: logging.Logger) -> None:
        for handler in list(log.handlers):  # the file handler and the caller's
            log.removeHandler(handler)
            handler.close()
