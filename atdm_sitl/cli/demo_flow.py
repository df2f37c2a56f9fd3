"""What ``atdm-sitl demo`` does: plant + embedded autopilot + a MAVSDK survey mission + a Rerun recording.

The simulation runs on the calling thread (a :class:`atdm_sitl.sim.session.Session`); the mission, an
asyncio MAVSDK client, runs on a second thread, as a ground station would in its own process. The
session ends when the mission has landed and disarmed (or failed). Mission events (modes, waypoints,
arming) cross to the simulation thread through a queue and land in the recording's event log at the
simulation time they were seen. It lives next to the command because it joins two layers the
simulator keeps apart: the session (``sim/``) and the missions (``missions/``).
"""

from __future__ import annotations

import asyncio
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from atdm_sitl.errors import AtdmError
from atdm_sitl.missions.common import url_for_instance
from atdm_sitl.missions.survey import SurveyResult, Waypoint, square
from atdm_sitl.recording.recorder import RecordTarget
from atdm_sitl.sim.options import RunOptions
from atdm_sitl.sim.session import Session
from atdm_sitl.sim.summary import RunSummary
from atdm_sitl.vehicle.config import VehicleConfig


@dataclass(frozen=True, slots=True)
class DemoResult:
    summary: RunSummary
    mission: SurveyResult | None
    error: str | None
    recording: Path | None
    out_dir: Path


@dataclass(frozen=True, slots=True)
class DemoProgress:
    sim_time_s: float
    wall_time_s: float
    last_event: str


class _MissionThread(threading.Thread):
    def __init__(self, url: str, waypoints: list[Waypoint], timeout_s: float) -> None:
        super().__init__(name="demo-mission", daemon=True)
        self.url, self.waypoints, self.timeout_s = url, waypoints, timeout_s
        self.events: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.result: SurveyResult | None = None
        self.error: str | None = None
        self.done = threading.Event()

    def run(self) -> None:
        from mavsdk.exceptions import MavsdkError

        from atdm_sitl.missions.survey import fly

        try:
            self.result = asyncio.run(fly(self.url, self.waypoints, timeout_s=self.timeout_s, on_event=self.events.put))
        except (AtdmError, MavsdkError, OSError) as exc:  # a refused command, a deadline, a lost link
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.done.set()


class _MissionObserver:
    """The demo's side of the session: starts the mission once the plant exists, carries its events
    into the recording at the simulation time they were seen, reports progress, and ends the session
    when the mission has."""

    def __init__(self, mission: _MissionThread, on_progress: Callable[[DemoProgress], None] | None) -> None:
        self.mission, self.on_progress = mission, on_progress
        self.should_stop = mission.done.is_set
        self.last_event = "starting"
        self._recorder = None
        self._wall0 = time.monotonic()
        self._last_progress_wall = 0.0

    def on_start(self, session) -> None:
        self._recorder = session.recorder
        self.mission.start()  # MAVSDK may connect as soon as the autopilot heartbeats

    def on_tick(self, plant) -> None:
        while True:
            try:
                text = self.mission.events.get_nowait()
            except queue.Empty:
                break
            self.last_event = text
            if self._recorder is not None:
                self._recorder.log_event(plant.time_us, "INFO", text)
        now = time.monotonic()
        if self.on_progress is not None and now - self._last_progress_wall > 0.5:
            self._last_progress_wall = now
            self.on_progress(DemoProgress(plant.time_us * 1e-6, now - self._wall0, self.last_event))


def run_demo(
    vehicle: VehicleConfig,
    out_dir: Path,
    *,
    vehicle_path: Path | None = None,
    instance: int = 0,
    speed: float | None = None,
    record: bool = True,
    waypoints: list[Waypoint] | None = None,
    timeout_s: float = 900.0,
    on_progress: Callable[[DemoProgress], None] | None = None,
) -> DemoResult:
    """Fly the demo mission (a 20 m square at 10 m, then return to launch) and return what happened."""
    out_dir = Path(out_dir)
    rrd = out_dir / "flight.rrd" if record else None
    options = RunOptions(
        autopilot="embedded",
        out_dir=out_dir / "run",
        instance=instance,
        speed=speed,
        duration_s=timeout_s * 50,
        vehicle_path=vehicle_path,
        record=RecordTarget(path=rrd) if rrd else None,
    )
    mission = _MissionThread(url_for_instance(instance), waypoints or square(20.0, 10.0), timeout_s)
    with Session(options, vehicle, observers=[_MissionObserver(mission, on_progress)]) as session:
        summary = session.run()
    mission.done.wait(timeout=5.0)
    error = mission.error
    if error is None and mission.result is None:
        error = f"the session ended ({summary.ended_by}) before the mission did"
    return DemoResult(summary, mission.result, error, rrd, out_dir)
