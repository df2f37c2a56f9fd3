"""What every mission script needs: connect, wait for a condition with a deadline, a few geodesy
helpers. MAVSDK's own timeouts run on wall clock; so do these."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from atdm_sitl.errors import AtdmError

T = TypeVar("T")

#: MAVSDK's usual connection URL for instance N of a SITL (PX4 sends to 14540 + N).
DEFAULT_URL = "udpin://127.0.0.1:14540"
#: How long a script waits for an autopilot to heartbeat on its URL (wall seconds).
CONNECT_TIMEOUT_S = 20.0


class MissionError(AtdmError):
    """A mission script could not complete a step (refused command, deadline, lost vehicle)."""


def url_for_instance(instance: int) -> str:
    return f"udpin://127.0.0.1:{14540 + instance}"


async def first_value(
    gen: AsyncIterator[T], predicate: Callable[[T], bool] = lambda v: True, *, timeout_s: float, what: str
) -> T:
    """The first item of an async stream that satisfies predicate, or MissionError after timeout_s."""

    async def scan() -> T:
        async for value in gen:
            if predicate(value):
                return value
        raise MissionError(f"stream ended while waiting for {what}")

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    except TimeoutError as exc:
        raise MissionError(f"timed out after {timeout_s:g} s waiting for {what}") from exc


@contextlib.asynccontextmanager
async def connected(url: str, timeout_s: float = CONNECT_TIMEOUT_S) -> AsyncIterator[Any]:
    """A MAVSDK ground-station instance connected to the first autopilot on ``url``."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mav:
        await mav.add_any_connection(url)
        system = await mav.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise MissionError(
                f"no autopilot on {url} within {timeout_s:g} s (is `atdm-sitl run` running, with this instance?)"
            )
        yield system


def script_parser(doc: str) -> argparse.ArgumentParser:
    """A mission script's command line: described by the first line of its docstring, with --url."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--url", default=DEFAULT_URL, help="MAVSDK connection URL (default %(default)s)")
    return ap


def add_deadlines(ap: argparse.ArgumentParser, timeout_s: float, of: str) -> None:
    """--timeout, the deadline ``of`` the mission's steps or of all of it, and --connect-timeout."""
    ap.add_argument("--timeout", type=float, default=timeout_s, help=f"deadline of {of} in s (default %(default)s)")
    ap.add_argument(
        "--connect-timeout",
        type=float,
        default=CONNECT_TIMEOUT_S,
        help="how long to wait for an autopilot on --url, in s (default %(default)s)",
    )


def landed_from_home(distance_m: float) -> str:
    """The end of a mission script's result line: where the vehicle landed."""
    return f"landed {distance_m:.2f} m from home"


def script_main(prog: str, fly: Callable[[], str]) -> int:
    """A mission script's end: ``fly()``'s one-line result on stdout and exit code 0, or one line on
    stderr and exit code 1 when the mission failed (a :class:`MissionError`, a refused MAVSDK command,
    a deadline, a lost link), 2 for a bad input of ours (:class:`~atdm_sitl.errors.UsageError`), 130
    on Ctrl-C. Never a traceback: these are the outcomes a person flying by hand has to read."""
    from mavsdk.exceptions import MavsdkError
    from mavsdk.logging import LogLevel, log_subscribe, log_unsubscribe

    from atdm_sitl.errors import UsageError

    # MAVSDK's core logs its version and every connection at INFO on stderr: kept off the terminal,
    # its warnings and errors still reach it.
    log_subscribe(lambda level, message, file, line: level < LogLevel.WARN)
    try:
        line = fly()
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except UsageError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except (AtdmError, MavsdkError, TimeoutError, OSError) as exc:
        text = " ".join(str(exc).split()) or type(exc).__name__
        print(f"{prog}: mission failed: {text}", file=sys.stderr)
        return 1
    finally:
        log_unsubscribe()
    print(line)
    return 0


@dataclass(frozen=True, slots=True)
class GeoPoint:
    lat_deg: float
    lon_deg: float
    relative_alt_m: float


def offset(home_lat_deg: float, home_lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """(lat, lon) of a local offset, with PX4's projection (so distances match what PX4 reports)."""
    from atdm_sitl.autopilot.geo import ned_to_geo

    return ned_to_geo(home_lat_deg, home_lon_deg, north_m, east_m)


def distance_m(home_lat_deg: float, home_lon_deg: float, lat_deg: float, lon_deg: float) -> float:
    from atdm_sitl.autopilot.geo import geo_to_ned

    north, east = geo_to_ned(home_lat_deg, home_lon_deg, lat_deg, lon_deg)
    return math.hypot(north, east)


async def wait_ready(system: Any, timeout_s: float) -> None:
    """Until MAVSDK reports health all OK and the vehicle armable (estimator converged)."""
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    telemetry = TelemetryAsync(system)
    await first_value(telemetry.subscribe_health_all_ok(), bool, timeout_s=timeout_s, what="health all OK")
    await first_value(telemetry.subscribe_health(), lambda h: h.is_armable, timeout_s=timeout_s, what="armable")


async def wait_landed_and_disarmed(system: Any, timeout_s: float) -> None:
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    telemetry = TelemetryAsync(system)
    await first_value(telemetry.subscribe_armed(), lambda a: not a, timeout_s=timeout_s, what="auto-disarm")


@contextlib.contextmanager
def mavsdk_log_to(path: Path):
    """Send MAVSDK's console log (debug chatter from its C++ core) to a file instead of the terminal.

    MAVSDK's log subscription is process-wide, so only command-line entry points use this, around
    their whole run; warnings and errors still reach the file, with their level."""
    import threading

    from mavsdk.logging import log_subscribe, log_unsubscribe

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = threading.Lock()
    with open(path, "a", encoding="utf-8") as out:

        def handler(level, message, file, line) -> bool:
            with lock:  # called from MAVSDK's own threads
                out.write(f"{level.name} {message}\n")
            return True  # handled: keep it off the terminal

        log_subscribe(handler)
        try:
            yield path
        finally:
            log_unsubscribe()


async def start_mission(system: Any, timeout_s: float = 30.0) -> None:
    """Start the uploaded mission and wait until the autopilot is in Mission mode, retrying.

    PX4's navigator validates an uploaded mission asynchronously (feasibility checks on its own loop)
    and its commander refuses Mission mode until it has ("Switching to Mission is currently not
    available"), sometimes after ACKing the mode command. A script that starts right after the upload
    can beat it, most easily in lockstep SITL faster than real time; a ground station simply tries
    again once the mode did not change."""
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionError as MavsdkMissionError
    from mavsdk.plugins.telemetry import FlightMode

    mission, telemetry = MissionAsync(system), TelemetryAsync(system)
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    last_error = "the flight mode did not change to MISSION"
    while loop.time() < deadline:
        try:
            await mission.start_mission()
        except MavsdkMissionError as exc:
            last_error = str(exc)
            await asyncio.sleep(0.5)
            continue
        try:
            await first_value(
                telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION, timeout_s=2.0, what="Mission mode"
            )
            return
        except MissionError:
            continue
    raise MissionError(f"the autopilot did not start the mission within {timeout_s:g} s: {last_error}")
