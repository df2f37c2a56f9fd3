"""The flight recorder: the plant and its surroundings, logged to Rerun on the simulation clock.

Contract for whoever owns the loop (the sim runner, the studies, the demo)::

    target = RecordTarget(path=Path("flight.rrd"))            # --record FILE.rrd
    # RecordTarget(viewer="spawn") / RecordTarget(viewer="web") # --spawn / --web (127.0.0.1 only)
    with sigterm_as_interrupt(), FlightRecorder(plant, target) as rec:
        while running:
            plant.step()
            rec.sample(plant)                 # cheap when not due: one integer compare
            rec.log_arm_targets(plant.time_us, angles_rad)     # whenever the arm is commanded
            rec.log_actuators(time_us, [ActuatorSample(...)])  # the CAN layer, at its own rate
            rec.log_bus(time_us, load_fraction, errors)        # CAN bus load
            rec.log_link(time_us, real_time_factor, timeouts)  # lockstep metrics
            rec.log_estimate(time_us, position_ned_m, quat_ned_frd)  # the flight stack's estimate
            rec.log_setpoint(time_us, position_ned_m, quat_ned_frd)  # ... and its setpoints
            rec.log_event(time_us, "INFO", "armed")            # modes, arming, mission events
    # or poll side channels at recording rate: FlightRecorder(plant, target, sources=[
    #     lambda rec, t: rec.log_bus(t, bus.load_fraction(), bus.error_count())])
    # leaving the block (normally, Ctrl-C, or SIGTERM under sigterm_as_interrupt) flushes and closes:
    # the .rrd is complete and passes `rerun rrd verify`.

* :meth:`FlightRecorder.sample` may be called every physics step: it records only when
  ``options.sample_rate_hz`` of sim time says a sample is due (default 50 Hz, the issue's minimum for
  poses) and otherwise returns at once. A due sample reads the plant (truth, mount wrench, rotors, arm,
  tendons and MuJoCo's body poses) into preallocated buffers; nothing reaches Rerun then.
* Every series is buffered and written with ``send_columns`` in batches (every ``flush_interval_s``
  of sim time or ``flush_rows`` samples; :mod:`.batching`): one call per entity whatever its number
  of rows, where ``rr.log`` would be one call per entity and sample. What is logged where is
  :mod:`.layout`'s. Static geometry is logged once, at construction; events (rare) are logged directly.
* A due sample goes through the plant's readouts, which run ``mj_forward`` for the current state:
  MuJoCo's derived quantities (``qacc``, ``sensordata``, ``cfrc_*``) then describe the state after
  the last step, not the one before it. The trajectory itself is unchanged (bit-identical, tested);
  a loop that reads ``data.qacc``/``data.sensordata`` directly after ``mj_step`` must do so before
  calling ``sample``.
* Times are ``time_us`` of simulation time, logged on the ``sim_time`` duration timeline. Log-time
  and log-tick timelines are off: wall time is not part of a recording.
* Frames: the 3D scene is MuJoCo's NWU world (z up) with FLU bodies; plotted vectors keep the frame in
  their name (``force_frd_n``, ``position_ned_m``), as the plant reports them; the flight stack's
  estimate and setpoints go under the truth's entities, in its frames (:mod:`.blueprint`).

* One recorder per run: sample times must not go back (a ``plant.reset()`` starts a new recorder).
* ``--web``: print ``rec.viewer_url`` for the user; the viewer is ours and stops on close, so record
  to a file as well (``RecordTarget(path=..., viewer="web")``) to look again later with
  ``atdm-sitl review``. ``--spawn``: a native window (needs a display; otherwise a UsageError).

Not thread-safe: call it from the loop's thread.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import mujoco
import numpy as np

from atdm_sitl.errors import UsageError
from atdm_sitl.plant.state import ArmState, MountWrench, RotorState, VehicleTruth
from atdm_sitl.recording import blueprint as bp
from atdm_sitl.recording.batching import ColumnWriter, RowBlock
from atdm_sitl.recording.layout import FlightLayout, euler_zyx
from atdm_sitl.recording.samples import ActuatorSample
from atdm_sitl.recording.scene import SceneTree
from atdm_sitl.recording.viewer import ViewerProcess, WebPorts, grpc_url, start_native_viewer, start_web_viewer
from atdm_sitl.signals import signals_deferred
from atdm_sitl.vehicle.config import VehicleConfig

Viewer = Literal["none", "spawn", "web"]
TEXT_LOG_LEVELS = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")


@dataclass(frozen=True, slots=True)
class RecordTarget:
    """Where the recording goes: a file, a viewer, or both (a file and a live viewer at once).

    ``viewer="spawn"`` starts a native viewer window, its gRPC server on 127.0.0.1:``spawn_port``
    (0: a free port); the window stays open after the run (the user closes it);
    ``viewer="web"`` starts our own ``rerun`` web viewer bound to 127.0.0.1 on ``grpc_port`` /
    ``web_port`` (0: free ports); it lives as long as the recorder (record to a file as well to look at
    the flight afterwards with ``atdm-sitl review``).
    """

    path: Path | None = None
    viewer: Viewer = "none"
    grpc_port: int = 0
    web_port: int = 0
    spawn_port: int = 0
    open_browser: bool = False

    def __post_init__(self) -> None:
        if self.viewer not in ("none", "spawn", "web"):
            raise UsageError(f"viewer must be one of none, spawn, web; got {self.viewer!r}")
        if self.path is None and self.viewer == "none":
            raise UsageError("a recording needs a file (--record FILE.rrd), --spawn or --web")
        if self.path is not None and Path(self.path).suffix != ".rrd":
            raise UsageError(f"recording file must end in .rrd: {self.path}")


@dataclass(frozen=True, slots=True)
class RecorderOptions:
    """Rates and drawing scales. Defaults are our choice, explained per field."""

    #: Samples per second of sim time; the issue asks poses at >= 50 Hz.
    sample_rate_hz: float = 50.0
    #: Batches go out every this much sim time (a viewer attached live lags by at most this) ...
    #: A flush costs about the same whatever its length (one call per entity; bench/bench_recording.py),
    #: so the interval sets the per-sample share: 1 s = 50 rows at 50 Hz.
    flush_interval_s: float = 1.0
    #: ... or after this many samples, whichever comes first (bounds the buffers' memory).
    flush_rows: int = 512
    #: Thrust arrow length per newton; None: max thrust draws 0.3 m, about a rotor-arm length.
    thrust_arrow_m_per_n: float | None = None
    #: The arm's force on the UAV: 0.02 m/N draws the static arm+base weight (~15 N) as ~0.3 m.
    force_arrow_m_per_n: float = 0.02
    #: Its moment about the UAV COM (N m are small: ~1 N m when the arm swings): 0.3 m/(N m).
    torque_arrow_m_per_n_m: float = 0.3
    application_id: str = "atdm_sitl"
    recording_name: str | None = None
    #: Deadline (wall s) for draining the stream into its sinks on close.
    close_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        if not self.sample_rate_hz > 0:
            raise UsageError(f"sample_rate_hz must be > 0, got {self.sample_rate_hz}")
        if not self.flush_interval_s > 0 or self.flush_rows < 1:
            raise UsageError("flush_interval_s must be > 0 and flush_rows >= 1")


class RecordablePlant(Protocol):
    """What the recorder reads (:class:`atdm_sitl.plant.plant.Plant` satisfies it)."""

    model: mujoco.MjModel
    data: mujoco.MjData
    vehicle: VehicleConfig

    @property
    def time_us(self) -> int: ...
    def truth(self) -> VehicleTruth: ...
    def mount_wrench(self) -> MountWrench: ...
    def rotor_state(self) -> RotorState: ...
    def arm_state(self) -> ArmState: ...
    def tendon_state(self): ...  # TendonState | None (None: serial arm)
    def shaft_state(self) -> tuple[np.ndarray, np.ndarray]: ...


#: An extra source polled on every due sample: ``source(recorder, time_us)`` logs through the
#: recorder's ``log_*`` methods (e.g. the CAN layer's bus load, read at recording rate).
Source = Callable[["FlightRecorder", int], None]


class FlightRecorder:
    """Owns one explicit :class:`rerun.RecordingStream` (never the global ``rr.init`` one)."""

    def __init__(
        self,
        plant: RecordablePlant,
        target: RecordTarget,
        options: RecorderOptions = RecorderOptions(),
        *,
        sources: Sequence[Source] = (),
    ) -> None:
        import rerun as rr

        self._rr = rr
        self._sources = tuple(sources)
        self.target = target
        self.options = options
        self._period_us = max(1, round(1e6 / options.sample_rate_hz))
        self._flush_us = round(options.flush_interval_s * 1e6)
        self._next_sample_us = 0
        self._last_flush_us = 0
        self._closed = False
        self.samples = 0
        self.viewer: ViewerProcess | None = None  # our web viewer, stopped on close
        self.viewer_pid: int | None = None  # the spawned native window (left open on close)
        self._window: ViewerProcess | None = None
        self.viewer_url: str | None = None

        tendons = plant.tendon_state()
        layout = self._layout = FlightLayout(
            plant.model, plant.vehicle, options, tuple(tendons.names) if tendons is not None else ()
        )
        self.tree: SceneTree = layout.tree
        self._broken = tuple(tendons.broken) if tendons is not None else ()
        cap = options.flush_rows
        self._xpos = np.empty((cap, layout.nbody, 3))
        self._xquat = np.empty((cap, layout.nbody, 4))
        self._main = RowBlock(layout.row_width, cap)  # one row per sample, in the order of layout.cols
        self._targets = RowBlock(len(layout.joint_names), 64)
        self._actuators: dict[str, RowBlock] = {}
        self._alarm_bits: dict[str, int] = {}
        self._buses: dict[str, RowBlock] = {}
        self._link = RowBlock(2, 64)
        self._stack = {
            path: RowBlock(3, 64) for path in (bp.EST_POSITION, bp.EST_ATTITUDE, bp.SP_POSITION, bp.SP_ATTITUDE)
        }

        self.stream = rr.RecordingStream(options.application_id, recording_id=uuid.uuid4())
        try:
            self._connect(target)
            self.stream.set_log_time_enabled(False)
            self.stream.set_log_tick_enabled(False)
            self._columns = ColumnWriter(rr, self.stream)
            if options.recording_name:
                self.stream.send_recording_name(options.recording_name)
            self._log_static(plant)
        except BaseException:
            self._shutdown_sinks()
            raise

    # ---- set-up --------------------------------------------------------------------------------

    def _connect(self, target: RecordTarget) -> None:
        rr = self._rr
        sinks = []
        if target.path is not None:
            path = Path(target.path)
            if not path.parent.is_dir():
                raise UsageError(f"recording directory does not exist: {path.parent}")
            sinks.append(rr.FileSink(str(path)))
        if target.viewer == "web":
            ports = WebPorts.pick(target.grpc_port, target.web_port)
            self.viewer = start_web_viewer(ports, open_browser=target.open_browser)
            self.viewer_url = ports.url
            sinks.append(rr.GrpcSink(grpc_url(ports.grpc_port)))
        elif target.viewer == "spawn":
            # Not rr.spawn: its viewer's gRPC server binds 0.0.0.0. The window belongs to the user, so it
            # is left open on close (its PID stays in self.viewer_pid); only a failed start stops it.
            viewer = start_native_viewer(port=target.spawn_port, expect_data=True)
            self._window = viewer  # held, never stopped by us
            self.viewer_pid = viewer.pid
            self.viewer_url = grpc_url(viewer.grpc_port)  # type: ignore[arg-type]  # set once the viewer started
            sinks.append(rr.GrpcSink(self.viewer_url))
        self.stream.set_sinks(*sinks, default_blueprint=bp.build_blueprint(self._layout.joint_names))

    def _log_static(self, plant) -> None:
        self._layout.log_static(self._rr, self.stream, plant.model)
        self._next_sample_us = self._last_flush_us = self._latest_us = plant.time_us

    # ---- sampling ------------------------------------------------------------------------------

    def sample(self, plant: RecordablePlant) -> bool:
        """Record the plant now if a sample is due (see the module docstring). Returns whether it did."""
        t = plant.time_us
        if t < self._next_sample_us or self._closed:
            return False
        # Next due time on the fixed grid (robust to callers that skip steps).
        self._next_sample_us = t - (t - self._next_sample_us) % self._period_us + self._period_us
        truth = plant.truth()  # refreshes MuJoCo's kinematics for the current state (see Plant._forward)
        wrench = plant.mount_wrench()
        rotors = plant.rotor_state()
        arm = plant.arm_state()
        tendons = plant.tendon_state()
        d = plant.data
        self._latest_us = max(self._latest_us, t)
        i = self._main.n
        if i == len(self._xpos):  # the flush below keeps this from happening; guard anyway
            self._flush_all()
            i = 0
        self._xpos[i] = d.xpos
        self._xquat[i] = d.xquat
        tensions = ()
        if tendons is not None:
            tensions = tendons.tensions_n
            if tendons.broken != self._broken:
                self._tendon_events(t, tendons.broken)
        # In the order of the layout's cols.
        self._main.append(
            t,
            np.concatenate(
                [
                    rotors.thrust_n,
                    rotors.omega_rad_s,
                    wrench.force_frd_n,
                    wrench.torque_frd_n_m,
                    arm.angles_rad,
                    (arm.gripper_opening,),
                    tensions,
                    truth.position_ned_m,
                    truth.quat_ned_frd,
                    plant.shaft_state()[0],
                ]
            ),
        )
        self.samples += 1
        for source in self._sources:
            source(self, t)
        if self._main.n >= len(self._xpos) or t - self._last_flush_us >= self._flush_us:
            self._flush_all(t)
        return True

    def _tendon_events(self, time_us: int, broken: tuple[bool, ...]) -> None:
        for name, was, now in zip(self._layout.cable_names, self._broken, broken):
            if now != was:
                self.log_event(time_us, "ERROR" if now else "INFO", f"tendon {name} {'broke' if now else 'restored'}")
        self._broken = broken

    def log_arm_targets(self, time_us: int, angles_rad: Sequence[float] | np.ndarray) -> None:
        """The joint targets (rad, th1..th4 in the vehicle's joint order) commanded at ``time_us``."""
        angles = np.asarray(angles_rad, dtype=float)
        n_joints = len(self._layout.joint_names)
        if angles.shape != (n_joints,):
            raise ValueError(f"expected {n_joints} joint targets, got shape {angles.shape}")
        self._targets.append(time_us, angles)
        self._maybe_flush(time_us)

    def log_actuators(self, time_us: int, samples: Sequence[ActuatorSample]) -> None:
        """Currents, temperatures and alarm words of the arm's actuators; an alarm change is also an event."""
        for s in samples:
            block = self._actuators.get(s.name)
            if block is None:
                block = self._actuators[s.name] = RowBlock(3, 64)
                self._alarm_bits[s.name] = 0
            block.append(time_us, (s.current_a, s.temperature_c, s.alarm_bits))
            if s.alarm_bits != self._alarm_bits[s.name]:
                text = s.alarm_text or f"0x{s.alarm_bits:04x}"
                if s.alarm_bits:
                    self.log_event(time_us, "WARN", f"actuator {s.name}: alarm {text}")
                else:
                    self.log_event(time_us, "INFO", f"actuator {s.name}: alarms cleared")
                self._alarm_bits[s.name] = s.alarm_bits
        self._maybe_flush(time_us)

    def log_bus(self, time_us: int, load_fraction: float, errors: int, bus: str = "can0") -> None:
        """A CAN bus's load (0..1 of its bit rate) and cumulative error-frame count."""
        block = self._buses.get(bus)
        if block is None:
            if self._closed:
                return
            block = self._buses[bus] = RowBlock(2, 64)
            self._layout.log_bus_static(self._rr, self.stream, bus)
        block.append(time_us, (load_fraction, errors))
        self._maybe_flush(time_us)

    def log_link(self, time_us: int, real_time_factor: float, timeouts: int) -> None:
        """Lockstep metrics: sim time over wall time, and the cumulative count of reply timeouts."""
        self._link.append(time_us, (real_time_factor, timeouts))
        self._maybe_flush(time_us)

    def log_estimate(self, time_us: int, position_ned_m=None, quat_ned_frd=None) -> None:
        """The flight stack's estimate at ``time_us``: position (NED, m) and/or attitude (w x y z, NED
        to FRD), plotted with the truth in its views (the same frames)."""
        self._log_stack(time_us, bp.EST_POSITION, position_ned_m, bp.EST_ATTITUDE, quat_ned_frd)

    def log_setpoint(self, time_us: int, position_ned_m=None, quat_ned_frd=None) -> None:
        """The flight stack's setpoints at ``time_us``: position (NED, m; NaN on axes it does not
        control by position) and/or attitude (w x y z, NED to FRD)."""
        self._log_stack(time_us, bp.SP_POSITION, position_ned_m, bp.SP_ATTITUDE, quat_ned_frd)

    def _log_stack(self, time_us: int, position_path: str, position, attitude_path: str, quat) -> None:
        if position is not None:
            self._stack[position_path].append(time_us, position)
        if quat is not None:
            self._stack[attitude_path].append(time_us, np.degrees(euler_zyx(np.asarray(quat, dtype=float))))
        self._maybe_flush(time_us)

    def log_event(self, time_us: int, level: str, text: str) -> None:
        """A flight-mode change, arming, a mission event ...: one line in the text log, at once."""
        level = level.upper()
        if level not in TEXT_LOG_LEVELS:
            raise UsageError(f"event level must be one of {', '.join(TEXT_LOG_LEVELS)}, got {level!r}")
        if self._closed:
            return
        self.stream.set_time(bp.TIMELINE, duration=np.timedelta64(int(time_us), "us"))
        self.stream.log(bp.EVENTS, self._rr.TextLog(text, level=level))

    def _maybe_flush(self, time_us: int) -> None:
        if self._closed:  # the stream is released: what comes after close() has nowhere to go
            return
        self._latest_us = max(self._latest_us, time_us)
        if time_us - self._last_flush_us >= self._flush_us:
            self._flush_all(time_us)

    # ---- batching ------------------------------------------------------------------------------

    def _flush_all(self, time_us: int | None = None) -> None:
        """Every pending block, one ``send_columns`` per entity whatever the number of rows."""
        w, layout = self._columns, self._layout
        if time_us is not None:
            self._last_flush_us = time_us
        if self._main.n:
            n = self._main.n
            xpos, xquat = self._xpos[:n], self._xquat[:n]
            index, v = w.take(self._main)
            layout.send_samples(w, index, v, xpos, xquat)
        if self._targets.n:
            layout.send_targets(w, *w.take(self._targets))
        for name, block in self._actuators.items():
            if block.n:
                layout.send_actuator(w, name, *w.take(block))
        for bus, block in self._buses.items():
            if block.n:
                layout.send_bus(w, bus, *w.take(block))
        if self._link.n:
            layout.send_link(w, *w.take(self._link))
        for path, block in self._stack.items():
            if block.n:
                w.scalars(path, *w.take(block))

    # ---- shutdown ------------------------------------------------------------------------------

    def flush(self) -> None:
        """Write every pending batch now (the stream still batches internally; close() drains it)."""
        if not self._closed:
            self._flush_all()

    def close(self, time_us: int | None = None) -> None:
        """Write pending batches, drain the stream into its sinks (deadline ``close_timeout_s``), finish
        the file (footer) and stop our web viewer. Idempotent; SIGINT/SIGTERM are held back meanwhile
        so a second Ctrl-C cannot leave a truncated file."""
        if self._closed:
            return
        with signals_deferred():
            try:
                self._flush_all()
                last = time_us if time_us is not None else self._latest_us
                self.log_event(last, "INFO", f"recording closed after {self.samples} samples")
                self._closed = True
            finally:
                self._closed = True
                self._shutdown_sinks()

    def _shutdown_sinks(self) -> None:
        try:
            self.stream.flush(timeout_sec=self.options.close_timeout_s)
        finally:
            try:
                self.stream.disconnect()  # closes the file sink: writes the footer
            finally:
                # rerun keeps a dropped stream, with its batcher and sender threads (and those of the
                # blueprint stream set_sinks made), until a sweep of orphaned recordings: without one,
                # every recorder of a long study would leave four threads behind.
                del self.stream
                self._rr.bindings.flush_and_cleanup_orphaned_recordings()
                if self.viewer is not None:
                    self.viewer.stop()

    def __enter__(self) -> FlightRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
