"""The autopilot process: the flight core loop (simulation time) plus the ground link (its own thread).

The step order, written once (see :mod:`atdm_sitl.autopilot.interfaces`)::

    for frame in hil.receive(...):                    # HIL_SENSOR (+ HIL_GPS), the clock
        est = estimator.update(frame, defer_filter)   # the output predictor; the fusion step waits
        out = controller.update_attitude(est, dt) if armed else zeros   # toward the held setpoint
        hil.reply(frame.time_us, out, armed)          # exactly one HIL_ACTUATOR_CONTROLS
    # then, while the simulator steps its physics (AutopilotApp.after_reply):
    estimator.complete()                              # the deferred fusion step
    setpoint = commander.step(est)                    # navigator inside
    takeoff.step(commander, est.time_us)              # the scripted take-off, when given one
    controller.update_position(est, setpoint, dt)     # position/velocity loops: for the next frame
    battery.update(frame.time_us, armed)              # the battery simulator (100 Hz of sim time)
    flight_log.record(frame, est, out, setpoint, ...) # the ULog file, when asked for

The reply waits only for what it needs, as in PX4, whose motor outputs come from the rate loop on
the gyro sample while EKF2, the position controller and the commander/navigator run beside it:
here the fusion step's correction, the commander's setpoint and the outer loops' attitude setpoint
reach the motors one IMU period (4 ms) later, against EKF2_TAU_VEL/POS output tracking of 0.25 s,
outer loops that run at 125 Hz and setpoints that change at 50-125 Hz. On the first armed frame the
whole cascade runs before the reply (the outer loops have no setpoint yet after the reset). With
the simulator on another core (the runner's ``spread`` placement) that work overlaps the physics.

The estimator and controller come from ``atdm_sitl.autopilot.estimation`` / ``.control`` (imported
when the app is built; each package exports its class and ``PARAMS``), or are passed in. The
ground link reads the commander's snapshot and a :class:`FlightTelemetry` the loop publishes by
plain attribute assignment (atomic in CPython), so a stalled simulation never stalls MAVLink.
The scripted take-off (:mod:`atdm_sitl.autopilot.flight_script`) arms and takes off on the flight
core's simulation time, so a flight that needs no ground station before its landing comes out the
same on every run. A simulator that goes away is reconnected; a simulator clock that jumps
backwards (a new plant) restarts the estimator, controller and the commander's timers, as a PX4
reboot would (and the scripted take-off flies again).
"""

from __future__ import annotations

import importlib
import logging
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from atdm_sitl.autopilot.battery import BATTERY_PARAMS, BatterySimulator
from atdm_sitl.autopilot.commander import Commander
from atdm_sitl.autopilot.flight_log import FlightLog
from atdm_sitl.autopilot.flight_script import FlightScript, ScriptedTakeoff
from atdm_sitl.autopilot.ground_link import GroundLink
from atdm_sitl.autopilot.hil_client import HilClient
from atdm_sitl.autopilot.interfaces import (
    MOTOR_COUNT,
    Controller,
    ControlOutput,
    Estimator,
    EstimatorOutput,
    GpsSample,
    ParamSpec,
    SensorFrame,
    Setpoint,
)
from atdm_sitl.autopilot.mavlink_streams import FlightTelemetry
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore
from atdm_sitl.errors import AtdmError
from atdm_sitl.mavlink.tlog import TlogWriter

log = logging.getLogger(__name__)

EstimatorFactory = Callable[[object, ParamStore], Estimator]
ControllerFactory = Callable[[object, ParamStore], Controller]


@dataclass(frozen=True, slots=True)
class AppStats:
    frames: int
    replies: int
    connects: int
    disconnects: int
    clock_restarts: int
    sim_time_s: float


def _component(module: str, cls: str) -> tuple[Callable, tuple[ParamSpec, ...]]:
    try:
        mod = importlib.import_module(module)
        return getattr(mod, cls), tuple(getattr(mod, "PARAMS", ()))
    except (ImportError, AttributeError) as exc:
        raise AtdmError(f"the embedded autopilot needs {module}.{cls} (and {module}.PARAMS): {exc}") from exc


class AutopilotApp:
    """One embedded autopilot instance (see the module docstring)."""

    def __init__(
        self,
        vehicle,
        instance: int = 0,
        *,
        estimator_factory: EstimatorFactory | None = None,
        controller_factory: ControllerFactory | None = None,
        extra_params: Sequence[ParamSpec] = (),
        host: str = "127.0.0.1",
        busy_wait_s: float = 0.0,
        ulog_path: str | os.PathLike | None = None,
        tlog_path: str | os.PathLike | None = None,
        flight_script: FlightScript | None = None,
    ) -> None:
        specs: list[ParamSpec] = [*NAVIGATION_PARAMS, *BATTERY_PARAMS]
        if estimator_factory is None:
            estimator_factory, est_params = _component("atdm_sitl.autopilot.estimation", "Estimator")
            specs += est_params
        if controller_factory is None:
            controller_factory, ctl_params = _component("atdm_sitl.autopilot.control", "Controller")
            specs += ctl_params
        specs += list(extra_params)
        self.vehicle = vehicle
        self.instance = instance
        self.params = ParamStore(specs)
        self.commander = Commander(self.params)
        self.battery = BatterySimulator(self.params)
        self._estimator_factory = estimator_factory
        self._controller_factory = controller_factory
        self.estimator = estimator_factory(vehicle, self.params)
        self.controller = controller_factory(vehicle, self.params)
        # The simulator's arm telemetry only goes into the flight log: without one it is dropped unread.
        self.hil = HilClient(instance, host, busy_wait_s=busy_wait_s, arm_telemetry=ulog_path is not None)
        self.telemetry = FlightTelemetry()
        # The flight log (ULog) when asked for; the ground link's STATUSTEXTs go into it too.
        self.flight_log = None if ulog_path is None else FlightLog(ulog_path, self.params, instance=instance)
        link_commander = self.commander
        if self.flight_log is not None:
            # The tap forwards every attribute to the commander: the same interface.
            link_commander = cast(Commander, self.flight_log.tap(self.commander))
        # The ground link's own telemetry log (.tlog) when asked for: every frame it sends and parses.
        self.tlog = None if tlog_path is None else TlogWriter(Path(tlog_path))
        self.link = GroundLink(
            instance,
            link_commander,
            self.params,
            telemetry=lambda: self.telemetry,
            attitude_setpoint=self._attitude_setpoint,
            host=host,
            tlog=self.tlog,
        )
        # The scripted take-off (flight_script.py) while it is still to fly; None without a script.
        self._flight_script = flight_script
        self._takeoff = None if flight_script is None else ScriptedTakeoff(flight_script)
        self._last_time_us: int | None = None
        # What step() leaves for after_reply(), and the setpoint of the last commander step.
        self._pending: tuple[SensorFrame, EstimatorOutput, ControlOutput, float | None] | None = None
        self._setpoint: Setpoint | None = None
        self._was_armed = False
        self._outer_primed = False  # the controller's position loops ran since its last reset
        self._last_gps: GpsSample | None = None
        self._clock_restarts = 0
        self._zeros = ControlOutput(np.zeros(MOTOR_COUNT))
        self._aux_key: tuple | None = None
        self._aux = np.zeros(0)

    # ---- one step ----------------------------------------------------------------------------------
    def step(self, frame: SensorFrame) -> tuple[ControlOutput, bool]:
        """The actuator command for one sensor frame, and whether armed: what the reply needs. The
        rest of the frame's work waits for :meth:`after_reply` (run here first if still pending)."""
        self.after_reply()
        if self._last_time_us is not None and frame.time_us <= self._last_time_us:
            self._restart(frame)
        dt_s = 0.0 if self._last_time_us is None else (frame.time_us - self._last_time_us) * 1e-6
        self._last_time_us = frame.time_us
        est = self.estimator.update(frame, defer_filter=True)
        # Arming acts at once (the commander's own state); the setpoint is the last step's.
        armed, setpoint = self.commander.armed, self._setpoint
        if armed and not self._was_armed:
            self.controller.reset()
            self._outer_primed = False
        self._was_armed = armed
        outer_after = False  # whether after_reply runs this frame's position loops
        if armed and setpoint is not None:
            # The controller flies the motors; the arm/gripper channels are DO_SET_ACTUATOR's.
            aux = self.commander.aux
            if aux != self._aux_key:  # the array is rebuilt only when DO_SET_ACTUATOR changed it
                self._aux_key, self._aux = aux, np.asarray(aux, dtype=float)
            if self._outer_primed:
                motors = self.controller.update_attitude(est, dt_s).motors
                outer_after = True
            else:  # the first armed frame: no attitude setpoint since the reset, the whole cascade
                motors = self.controller.update(est, setpoint, dt_s).motors
                self._outer_primed = True
            out = ControlOutput(motors, self._aux)
        else:
            out = self._zeros
        if frame.gps is not None:
            self._last_gps = frame.gps
        self._pending = (frame, est, out, dt_s if outer_after else None)
        return out, armed

    def after_reply(self) -> None:
        """The last frame's work its reply did not wait for: the estimator's deferred fusion step, the
        commander and the controller's position loops (their setpoints are for the next frame) and
        the telemetry and the flight log."""
        if self._pending is None:
            return
        (frame, est, out, outer_dt_s), self._pending = self._pending, None
        self.estimator.complete()
        self._setpoint = setpoint = self.commander.step(est)
        if self._takeoff is not None:
            self._step_script(est.time_us)
        if outer_dt_s is not None and setpoint is not None:
            self.controller.update_position(est, setpoint, outer_dt_s)
        self.battery.update(frame.time_us, self.commander.armed)
        battery = self.battery.status
        self.telemetry = FlightTelemetry(gps=self._last_gps, control=out, battery=battery)
        arm = self.hil.drain_arm() if self.hil.arm_arrays else ()
        if self.flight_log is not None:
            self.flight_log.record(frame, est, out, setpoint, self.commander, self.controller, battery, arm)

    def _step_script(self, time_us: int) -> None:
        takeoff = self._takeoff
        assert takeoff is not None
        if takeoff.step(self.commander, time_us):
            log.info("scripted take-off: armed and taking off at sim time %.3f s", time_us * 1e-6)
        if not takeoff.pending:
            if takeoff.stood_down:
                log.info("scripted take-off stood down: the vehicle was armed by command first")
            self._takeoff = None

    def _restart(self, frame: SensorFrame) -> None:
        log.warning("simulator clock went back to %d us: restarting estimator, controller and timers", frame.time_us)
        self._clock_restarts += 1
        self.estimator = self._estimator_factory(self.vehicle, self.params)
        self.controller = self._controller_factory(self.vehicle, self.params)
        self.battery = BatterySimulator(self.params)
        self.commander.restart_clock()
        if self._flight_script is not None:  # a reboot flies its script again
            self._takeoff = ScriptedTakeoff(self._flight_script)
        self._last_time_us = None
        self._setpoint = None
        self._was_armed = False
        self._outer_primed = False

    def _attitude_setpoint(self):
        """The controller's attitude setpoint for the ground link's onboard stream (its thread): None
        until the position loops ran since arming, or for a controller that does not expose one."""
        if not (self._outer_primed and self.commander.armed):
            return None
        return getattr(self.controller, "last_attitude_setpoint", None)

    # ---- the process loop --------------------------------------------------------------------------
    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> AppStats:
        """Run until ``stop`` is set or ``duration_s`` of wall time passed. Starts the ground link."""
        stop = stop or threading.Event()
        end = None if duration_s is None else time.monotonic() + duration_s
        self.link.start()
        try:
            while not stop.is_set() and (end is None or time.monotonic() < end):
                if not self.hil.connected:
                    deadline = time.monotonic() + 1.0 if end is None else min(end, time.monotonic() + 1.0)
                    if self.hil.connect(deadline):
                        log.info("connected to the simulator at %s:%d", *self.hil.address)
                    continue
                for frame in self.hil.receive(timeout_s=0.05):
                    out, armed = self.step(frame)
                    self.hil.queue_reply(frame.time_us, out, armed)
                self.hil.flush()  # one write for the frames of one read
                self.after_reply()  # while the simulator steps
        finally:
            self.hil.close()
            self.link.close()
            if self.flight_log is not None:
                self.flight_log.close()
            if self.tlog is not None:
                self.tlog.close()  # after the link's thread, its only writer, stopped
        return self.stats()

    def stats(self) -> AppStats:
        return AppStats(
            self.hil.frames_in,
            self.hil.replies_out,
            self.hil.connects,
            self.hil.disconnects,
            self._clock_restarts,
            (self._last_time_us or 0) * 1e-6,
        )
