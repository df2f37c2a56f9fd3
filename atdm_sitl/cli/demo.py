"""``atdm-sitl demo``: fly a mission with the embedded autopilot and write a recording."""

from __future__ import annotations

from contextlib import nullcontext
from pathlib import Path

import click

from atdm_sitl.cli.types import OUTPUT_DIR, SPEED, FiniteFloat

#: Wall seconds between the progress lines when stderr is not a terminal.
PIPED_PROGRESS_S = 3.0


@click.command("demo")
@click.option(
    "--out",
    "out_dir",
    type=OUTPUT_DIR,
    default=Path("runs/demo"),
    show_default=True,
    metavar="DIR",
    envvar="ATDM_OUT",
    help="Where the recording (flight.rrd), summary.json and logs go. Env: ATDM_OUT.",
)
@click.option(
    "--instance",
    type=click.IntRange(0, 99),
    default=0,
    show_default=True,
    help="Vehicle instance: HIL port 4560+N, MAVSDK on udp 14540+N.",
)
@click.option(
    "--speed",
    type=SPEED,
    default="max",
    show_default=True,
    metavar="X|max",
    help="Pace at X times real time; 'max': as fast as lockstep allows.",
)
@click.option(
    "--side",
    "side_m",
    type=FiniteFloat(min=2.0),
    default=20.0,
    show_default=True,
    metavar="M",
    help="Side of the square survey (m).",
)
@click.option(
    "--altitude",
    "altitude_m",
    type=FiniteFloat(min=2.0),
    default=10.0,
    show_default=True,
    metavar="M",
    help="Survey altitude above home (m).",
)
@click.option("--no-record", is_flag=True, help="Fly without writing a Rerun recording.")
@click.pass_obj
def demo(
    obj, out_dir: Path, instance: int, speed: float | None, side_m: float, altitude_m: float, no_record: bool
) -> None:
    """Start the plant and the embedded autopilot, fly a square survey with MAVSDK, return to
    launch, land, and write a Rerun recording of the whole flight."""
    from rich.console import Console

    from atdm_sitl.cli.demo_flow import DemoProgress, run_demo
    from atdm_sitl.cli.progress import compile_status, interactive
    from atdm_sitl.extras import require_extra
    from atdm_sitl.missions.common import mavsdk_log_to
    from atdm_sitl.missions.survey import square
    from atdm_sitl.signals import sigterm_as_interrupt

    require_extra("missions", "mavsdk", "atdm-sitl demo")
    if not no_record:
        require_extra("record", "rerun", "atdm-sitl demo (its recording; --no-record flies without one)")
    console = Console(stderr=True)
    # On a terminal a status line that updates in place; piped (a log, CI) a plain line every
    # PIPED_PROGRESS_S of wall time, so a long flight shows it is alive without flooding the log.
    last_line_at = [-PIPED_PROGRESS_S]
    status_ctx = console.status("starting the plant and the embedded autopilot ...") if interactive() else nullcontext()
    with status_ctx as status:

        def progress(p: DemoProgress) -> None:
            rtf = p.sim_time_s / p.wall_time_s if p.wall_time_s > 0 else 0.0
            line = f"sim {p.sim_time_s:6.1f} s  ({rtf:4.1f}x real time)  {p.last_event}"
            if status is not None:
                status.update(line)
            elif p.wall_time_s - last_line_at[0] >= PIPED_PROGRESS_S:
                last_line_at[0] = p.wall_time_s
                click.echo(f"demo: {line}", err=True)

        show = None if status is None else status.update
        with sigterm_as_interrupt(), mavsdk_log_to(out_dir / "mavsdk.log"), compile_status(show):
            result = run_demo(
                obj.vehicle(),
                out_dir,
                vehicle_path=obj.vehicle_path,
                instance=instance,
                speed=speed,
                record=not no_record,
                waypoints=square(side_m, altitude_m),
                on_progress=progress,
            )
    s = result.summary
    click.echo(
        f"flight: {s.sim_time_s:.1f} s of simulation in {s.wall_time_s:.1f} s ({s.real_time_factor:.1f}x real "
        f"time), {s.lockstep_timeouts} lockstep timeouts"
    )
    if result.mission is not None:
        m = result.mission
        click.echo(
            f"mission: {m.reached}/{m.waypoints} waypoints, landed {m.landed_distance_from_home_m:.2f} m from home"
        )
    click.echo(f"summary: {result.out_dir / 'run' / 'summary.json'}")
    if result.recording is not None:
        click.echo(f"recording: {result.recording}")
        click.echo(f"  open it with: atdm-sitl review {result.recording}   (or --web for a browser viewer)")
    if result.error is not None:
        raise click.ClickException(f"the mission did not complete: {result.error}")
