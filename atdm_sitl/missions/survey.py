"""Fly waypoints (local north/east offsets from home, or a file of them) and return to launch.

A waypoint file is CSV with a header ``north_m,east_m,altitude_m`` (relative to home), one row per
waypoint; blank lines and ``#`` comments are skipped. Bad rows are a UsageError naming the line.
"""

from __future__ import annotations

import asyncio
import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from atdm_sitl.errors import UsageError
from atdm_sitl.missions.common import (
    CONNECT_TIMEOUT_S,
    DEFAULT_URL,
    MissionError,
    connected,
    distance_m,
    first_value,
    offset,
    start_mission,
    wait_landed_and_disarmed,
    wait_ready,
)


@dataclass(frozen=True, slots=True)
class Waypoint:
    north_m: float
    east_m: float
    altitude_m: float


@dataclass(frozen=True, slots=True)
class SurveyResult:
    waypoints: int
    reached: int
    landed_distance_from_home_m: float


def square(side_m: float = 20.0, altitude_m: float = 10.0) -> list[Waypoint]:
    """The acceptance square: four corners starting north of home, back over home."""
    return [
        Waypoint(side_m, 0, altitude_m),
        Waypoint(side_m, side_m, altitude_m),
        Waypoint(0, side_m, altitude_m),
        Waypoint(0, 0, altitude_m),
    ]


def read_waypoints(path: Path) -> list[Waypoint]:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{path}: cannot read waypoints: {exc.strerror or exc}") from exc
    rows = [line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    reader = csv.DictReader(rows)
    want = {"north_m", "east_m", "altitude_m"}
    if reader.fieldnames is None or not want <= set(reader.fieldnames):
        raise UsageError(f"{path}: the header must name {', '.join(sorted(want))}")
    out = []
    for i, row in enumerate(reader, start=2):
        try:
            wp = Waypoint(float(row["north_m"]), float(row["east_m"]), float(row["altitude_m"]))
        except (TypeError, ValueError) as exc:
            raise UsageError(f"{path}: row {i}: not three numbers ({exc})") from exc
        if not all(math.isfinite(v) for v in (wp.north_m, wp.east_m, wp.altitude_m)) or wp.altitude_m <= 0:
            raise UsageError(f"{path}: row {i}: need finite values and altitude_m > 0")
        out.append(wp)
    if not out:
        raise UsageError(f"{path}: no waypoints")
    return out


async def fly(
    url: str = DEFAULT_URL,
    waypoints: list[Waypoint] | None = None,
    *,
    speed_m_s: float = 5.0,
    timeout_s: float = 600.0,
    on_event: Callable[[str], None] | None = None,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> SurveyResult:
    """Fly the survey; ``on_event(text)`` (optional, called from this coroutine's loop) hears each phase,
    flight-mode change and reached waypoint, e.g. to log them into a recording."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    waypoints = waypoints or square()
    say = on_event or (lambda text: None)
    async with connected(url, connect_timeout_s) as system:
        telemetry, action, mission = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        watcher = asyncio.ensure_future(watch_flight(system, say)) if on_event else None
        try:
            return await _fly(system, telemetry, action, mission, waypoints, speed_m_s, timeout_s, say)
        finally:
            if watcher is not None:
                watcher.cancel()


async def watch_flight(system, say: Callable[[str], None]) -> None:
    """Report flight-mode changes until cancelled."""
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    last = None
    async for mode in TelemetryAsync(system).subscribe_flight_mode():
        if mode != last:
            say(f"flight mode {mode.name}")
            last = mode


async def _fly(
    system,
    telemetry,
    action,
    mission,
    waypoints: list[Waypoint],
    speed_m_s: float,
    timeout_s: float,
    say: Callable[[str], None],
) -> SurveyResult:
    from mavsdk.asyncio.plugins.mission import MissionItem, MissionPlan

    await wait_ready(system, timeout_s)
    say("estimator converged: ready to arm")
    home = await first_value(telemetry.subscribe_home(), timeout_s=30, what="home position")
    items = []
    for wp in waypoints:
        lat, lon = offset(home.latitude_deg, home.longitude_deg, wp.north_m, wp.east_m)
        items.append(
            MissionItem(
                latitude_deg=lat,
                longitude_deg=lon,
                relative_altitude_m=wp.altitude_m,
                speed_m_s=speed_m_s,
                is_fly_through=False,
                acceptance_radius_m=1.0,
                loiter_time_s=0.0,
                yaw_deg=math.nan,
            )
        )
    await mission.set_return_to_launch_after_mission(True)
    await mission.upload_mission(MissionPlan(items))
    say(f"mission of {len(items)} waypoints uploaded")
    await action.arm()
    say("armed")
    await start_mission(system)  # PX4 takes off first when the mission starts on the ground
    seen = {"current": -1}

    def reached_last(p) -> bool:
        if p.total > 0 and p.current != seen["current"]:
            seen["current"] = p.current
            say(f"mission item {p.current}/{p.total}")
        return p.total > 0 and p.current >= p.total

    progress = await first_value(
        mission.subscribe_mission_progress(), reached_last, timeout_s=timeout_s, what="the last waypoint"
    )
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not await mission.is_mission_finished():
        if asyncio.get_running_loop().time() > deadline:
            raise MissionError("mission not reported finished in time")
        await asyncio.sleep(0.5)
    say("mission finished: returning to launch")
    await wait_landed_and_disarmed(system, timeout_s)
    say("landed and disarmed")
    end = await first_value(telemetry.subscribe_position(), timeout_s=10, what="position")
    return SurveyResult(
        len(items),
        progress.current,
        distance_m(home.latitude_deg, home.longitude_deg, end.latitude_deg, end.longitude_deg),
    )


def run(url: str = DEFAULT_URL, waypoints: list[Waypoint] | None = None, **kwargs) -> SurveyResult:
    return asyncio.run(fly(url, waypoints, **kwargs))
