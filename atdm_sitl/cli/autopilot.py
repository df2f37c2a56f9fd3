"""``atdm-sitl autopilot``: run the embedded autopilot (our PX4-like flight stack) as a process."""

from __future__ import annotations

from pathlib import Path

import click

from atdm_sitl.cli.types import OUTPUT_FILE, FiniteFloat
from atdm_sitl.errors import UsageError


@click.command("autopilot")
@click.option(
    "--instance",
    type=click.IntRange(0, 99),
    default=0,
    show_default=True,
    help="Vehicle instance: simulator TCP 4560+N, MAVLink UDP 14540+N (API) and 14550+N (GCS), sysid N+1.",
)
@click.option(
    "--duration",
    "duration_s",
    type=FiniteFloat(min=0.0, min_open=True),
    default=None,
    metavar="S",
    help="Stop after S wall seconds. Default: run until interrupted.",
)
@click.option(
    "--busy-wait-us",
    "busy_wait_us",
    type=click.IntRange(0, 100_000),
    default=0,
    show_default=True,
    metavar="US",
    help="Poll up to US microseconds for the next HIL_SENSOR before sleeping: "
    "faster lockstep when the simulator runs on another core (atdm-sitl run sets it under "
    "--lockstep-cpu spread). 0 = always sleep.",
)
@click.option(
    "--ulog",
    "ulog_path",
    type=OUTPUT_FILE,
    default=None,
    metavar="FILE",
    help="Write the flight log to FILE as a PX4 ULog (pyulog, PlotJuggler, Flight Review): PX4 topics "
    "on simulation time (battery_status included), the arm as the simulator reports it, every parameter, "
    "the STATUSTEXTs sent. Default: no log.",
)
@click.option(
    "--tlog",
    "tlog_path",
    type=OUTPUT_FILE,
    default=None,
    metavar="FILE",
    help="Record the ground link (every MAVLink frame sent and received on the API and GCS links) to "
    "FILE as a telemetry log that QGroundControl and pymavlink replay. Default: no log.",
)
@click.option(
    "--takeoff-at",
    "takeoff_at_s",
    type=FiniteFloat(min=0.0),
    default=None,
    metavar="S",
    help="Scripted take-off: arm and take off by itself at simulation time S s, or as soon after it as "
    "the pre-arm checks pass, then hold (no ground station needed; the same flight on every run). "
    "Default: wait for a ground station's commands.",
)
@click.option(
    "--takeoff-alt",
    "takeoff_alt_m",
    type=FiniteFloat(min=0.5, max=80.0),
    default=None,
    metavar="M",
    help="Altitude above home of the scripted take-off (needs --takeoff-at). Default: MIS_TAKEOFF_ALT.",
)
@click.option("-v", "--verbose", is_flag=True, help="Log connection events to stderr.")
@click.pass_obj
def autopilot(
    obj,
    instance: int,
    duration_s: float | None,
    busy_wait_us: int,
    ulog_path: Path | None,
    tlog_path: Path | None,
    takeoff_at_s: float | None,
    takeoff_alt_m: float | None,
    verbose: bool,
) -> None:
    """Fly the simulated vehicle: connect to the simulator like PX4 and serve MAVLink to MAVSDK."""
    import logging
    import signal
    import threading

    from atdm_sitl.autopilot.app import AutopilotApp
    from atdm_sitl.autopilot.flight_script import FlightScript
    from atdm_sitl.errors import AtdmError

    if takeoff_alt_m is not None and takeoff_at_s is None:
        raise UsageError("--takeoff-alt needs --takeoff-at (the scripted take-off)")
    script = None if takeoff_at_s is None else FlightScript(takeoff_at_s, takeoff_alt_m)
    if verbose:
        logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        for output in (ulog_path, tlog_path):
            if output is not None:  # checked creatable when parsed; its directory is made here
                output.parent.mkdir(parents=True, exist_ok=True)
        app = AutopilotApp(
            obj.vehicle(),
            instance,
            busy_wait_s=busy_wait_us * 1e-6,
            ulog_path=ulog_path,
            tlog_path=tlog_path,
            flight_script=script,
        )
    except UsageError:
        raise
    except OSError as exc:  # the --ulog or --tlog file became unwritable after the options were parsed
        option, path = ("--tlog", tlog_path) if str(exc.filename) == str(tlog_path) else ("--ulog", ulog_path)
        raise UsageError(f"{option} {path}: {exc.strerror or exc}") from exc
    except AtdmError as exc:  # e.g. the estimation/control packages are missing: say so, no traceback
        raise click.ClickException(str(exc)) from exc
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stats = app.run(stop, duration_s)
    except KeyboardInterrupt:
        stats = app.stats()
    finally:
        signal.signal(signal.SIGTERM, previous)
    click.echo(
        f"autopilot {instance}: {stats.frames} sensor frames, {stats.replies} replies, "
        f"sim {stats.sim_time_s:.2f} s, {stats.connects} connects, {stats.clock_restarts} clock restarts"
    )
