"""``atdm-sitl run``: fly the plant against a flight stack over PX4's HIL link."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from atdm_sitl.cli.types import OUTPUT_DIR, OUTPUT_FILE, SPEED, FiniteFloat
from atdm_sitl.errors import UsageError

if TYPE_CHECKING:
    from atdm_sitl.plant.mjcf import Variant


class _AutopilotChoice(click.ParamType):
    """Validated against the session's registry of flight stacks at parse time, without importing it for --help."""

    name = "autopilot"

    def convert(self, value, param, ctx):
        from atdm_sitl.sim.flight_stacks import AUTOPILOTS

        if value not in AUTOPILOTS:
            self.fail(f"{value!r} is not one of: {', '.join(AUTOPILOTS)}", param, ctx)
        return value


def record_options(f):
    """--record/--spawn/--web, shared by every command that can record a flight."""
    f = click.option("--web", is_flag=True, help="Serve a Rerun web viewer on 127.0.0.1 and print its address.")(f)
    f = click.option("--spawn", is_flag=True, help="Open a native Rerun viewer window (needs a display).")(f)
    f = click.option(
        "--record",
        "record_path",
        type=OUTPUT_FILE,
        metavar="FILE.rrd",
        envvar="ATDM_RECORD",
        help="Record the flight to a Rerun file. Env: ATDM_RECORD.",
    )(f)
    return f


def record_target(record_path: Path | None, spawn: bool, web: bool):
    """The RecordTarget of those options, or None when nothing is to be recorded."""
    from atdm_sitl.extras import require_extra
    from atdm_sitl.recording.recorder import RecordTarget

    if spawn and web:
        raise UsageError("--spawn and --web are exclusive: pick one viewer")
    if record_path is None and not (spawn or web):
        return None
    require_extra("record", "rerun", "recording a flight (--record/--spawn/--web)")
    return RecordTarget(path=record_path, viewer="spawn" if spawn else "web" if web else "none")


@click.command("run")
@click.option(
    "--autopilot",
    type=_AutopilotChoice(),
    default="embedded",
    show_default=True,
    metavar="NAME",
    help="Flight stack: 'embedded' starts ours (MAVSDK on udp 14540+N); 'external' waits for any "
    "stack on 127.0.0.1:4560+N; 'px4' starts --px4-bin.",
)
@click.option(
    "--variant",
    type=click.Choice(["atdm", "serial"]),
    default="atdm",
    show_default=True,
    help="The arm: atdm (tendon-driven, actuators on the base) or the serial comparison arm.",
)
@click.option(
    "--px4-bin",
    type=click.Path(dir_okay=False, path_type=Path),
    envvar="PX4_SITL_BIN",
    metavar="PATH",
    help="PX4 SITL binary (build/px4_sitl_default/bin/px4). Env: PX4_SITL_BIN.",
)
@click.option(
    "--instance",
    type=click.IntRange(0, 99),
    default=0,
    show_default=True,
    help="Vehicle instance: HIL TCP port 4560+N, PX4 MAVLink ports 14540+N.",
)
@click.option(
    "--speed",
    type=SPEED,
    default="1",
    show_default=True,
    metavar="X|max",
    help="Pace at X times real time (1 = real time, as PX4 SITL and Gazebo run); 'max': as fast as lockstep allows.",
)
@click.option(
    "--duration",
    "duration_s",
    type=FiniteFloat(min=0.0, min_open=True),
    default=None,
    metavar="S",
    help="Simulation seconds to run. Default: until Ctrl-C, SIGTERM or the flight stack's end.",
)
@click.option(
    "--out",
    "out_dir",
    type=OUTPUT_DIR,
    default=Path("runs/latest"),
    show_default=True,
    metavar="DIR",
    help="Where summary.json, run.log and PX4's files go.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of every sensor noise source.")
@click.option(
    "--peer-timeout",
    "peer_timeout_s",
    type=FiniteFloat(min=0.0, min_open=True),
    default=120.0,
    show_default=True,
    metavar="S",
    help="Wall seconds to wait for the flight stack to connect (and to reconnect).",
)
@click.option(
    "--scenario",
    metavar="FILE|NAME",
    envvar="ATDM_SCENARIO",
    help="Objects, fixtures and sensor overrides from a scenario TOML file, or a packaged one "
    "('grasp'). Env: ATDM_SCENARIO.",
)
@click.option(
    "--can",
    "can",
    is_flag=True,
    help="Drive the arm through the simulated CAN/TTL devices, served on socketcand (127.0.0.1) "
    "and ptys; endpoints in DIR/buses.json, written once the flight stack engages lockstep.",
)
@click.option(
    "--can-port",
    type=click.IntRange(0, 65535),
    default=0,
    show_default=True,
    metavar="PORT",
    help="socketcand's port with --can (0: any free one; buses.json names it).",
)
@click.option(
    "--can-log",
    type=OUTPUT_FILE,
    metavar="FILE",
    help="Log every CAN frame to FILE (.blf, .asc or .log); needs --can.",
)
@click.option(
    "--lockstep-cpu",
    "lockstep_cpu",
    default="auto",
    show_default=True,
    metavar="auto|spread|pair|none|N",
    envvar="ATDM_LOCKSTEP_CPU",
    help="Where the simulation thread and the flight stack's HIL thread run. 'spread': each on its "
    "own core, each polling for the other's next message before it sleeps (fastest; busy "
    "while the simulation runs flat out). 'pair': both on one core, sleeping in turn. "
    "'auto': spread or pair for the embedded autopilot, by how idle the machine is; "
    "nothing for other autopilots. 'none': never pin. N: pair on core N, for any autopilot "
    "(PX4: all its threads). Env: ATDM_LOCKSTEP_CPU.",
)
@click.option(
    "--tlog",
    type=OUTPUT_FILE,
    metavar="FILE",
    help="Record the embedded autopilot's ground link (every MAVLink frame on its API and GCS links) to "
    "FILE as a telemetry log that QGroundControl and pymavlink replay. Embedded autopilot only.",
)
@record_options
@click.pass_obj
def run(
    obj,
    autopilot: str,
    variant: Variant,
    px4_bin: Path | None,
    instance: int,
    speed: float | None,
    duration_s: float | None,
    out_dir: Path,
    seed: int,
    peer_timeout_s: float,
    scenario: str | None,
    can: bool,
    can_port: int,
    can_log: Path | None,
    lockstep_cpu: str,
    tlog: Path | None,
    record_path: Path | None,
    spawn: bool,
    web: bool,
) -> None:
    """Run a HIL session and write DIR/summary.json and DIR/run.log.

    Without --duration it runs in real time until Ctrl-C (or SIGTERM, or the flight stack's end), so
    a mission script or a ground station can fly it from another terminal.

    Exit code 0 when the session ran (faults it met are in run.log and summary.json), 1 when no
    flight stack connected, 2 for a usage error, 3 when the flight stack crashed (killed by a
    signal or a non-zero exit; summary.json has autopilot_exit_code and autopilot_signal).
    """
    import logging

    from atdm_sitl.sim.affinity import parse_lockstep_cpu, resolve_placement
    from atdm_sitl.sim.lockstep import LockstepConfig
    from atdm_sitl.sim.options import RunOptions
    from atdm_sitl.sim.session import EXIT_FLIGHT_STACK_CRASHED, Session

    if (
        autopilot != "px4"
        and px4_bin is not None
        and click.get_current_context().get_parameter_source("px4_bin") == click.core.ParameterSource.COMMANDLINE
    ):
        raise UsageError("--px4-bin only applies to --autopilot px4")
    if tlog is not None and autopilot != "embedded":
        from atdm_sitl.sim.flight_stacks import TLOG_NEEDS_EMBEDDED

        raise UsageError(TLOG_NEEDS_EMBEDDED)
    if can_log is not None and not can:
        raise UsageError("--can-log needs --can")
    if can_port and not can:
        raise UsageError("--can-port needs --can")
    if can:
        from atdm_sitl.extras import require_extra

        require_extra("can", "can", "atdm-sitl run --can")
    cpu_policy = parse_lockstep_cpu(lockstep_cpu)
    resolve_placement(cpu_policy, autopilot, busy=0.0)  # a core this process may not use: exit 2 before anything starts
    world: dict[str, Any] = {}
    vehicle = obj.vehicle()
    if scenario is not None:
        from atdm_sitl.scenarios.scenario import load_scenario

        sc = load_scenario(scenario)
        world = {"objects": sc.scene_objects(), "fixtures": sc.scene_fixtures(), "sensors": sc.sensors}
        vehicle = sc.apply_to(vehicle)  # the plant's gripper (the flight stack needs none of it)
    options = RunOptions(
        autopilot=autopilot,
        out_dir=out_dir,
        instance=instance,
        speed=speed,
        duration_s=duration_s,
        px4_bin=px4_bin,
        seed=seed,
        variant=variant,
        lockstep=LockstepConfig(connect_timeout_s=peer_timeout_s),
        vehicle_path=obj.vehicle_path,
        record=record_target(record_path, spawn, web),
        can=can,
        can_log=can_log,
        can_port=can_port,
        lockstep_cpu=cpu_policy,
        tlog=tlog,
        **world,
    )

    echo_to_terminal = logging.StreamHandler()
    echo_to_terminal.setFormatter(logging.Formatter("%(levelname)s %(message)s"))

    from atdm_sitl.cli.progress import compile_status
    from atdm_sitl.signals import sigterm_as_interrupt

    # SIGTERM ends the run like Ctrl-C: summary and recording complete.
    with (
        sigterm_as_interrupt(),
        compile_status(),
        Session(options, vehicle, log_handlers=[echo_to_terminal]) as session,
    ):
        summary = session.run()
    if summary.ended_by == "no_peer":
        raise click.ClickException(
            f"no flight stack connected to 127.0.0.1:{summary.port} within "
            f"{peer_timeout_s:g} s (summary in {out_dir / 'summary.json'})"
        )
    click.echo(
        f"{out_dir / 'summary.json'}: sim {summary.sim_time_s:.2f} s in {summary.wall_time_s:.2f} s "
        f"({summary.real_time_factor:.1f}x), {summary.lockstep_timeouts} lockstep timeouts, "
        f"{summary.reconnects} reconnects, ended by {summary.ended_by}"
    )
    if summary.autopilot_crashed:
        how = (
            f"killed by {summary.autopilot_signal}"
            if summary.autopilot_signal
            else f"exit code {summary.autopilot_exit_code}"
        )
        click.echo(
            f"error: the flight stack ({summary.autopilot}) crashed: {how} (see {out_dir / 'run.log'})", err=True
        )
        click.get_current_context().exit(EXIT_FLIGHT_STACK_CRASHED)
