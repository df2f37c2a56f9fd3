"""``atdm-sitl run``: fly the plant against a flight stack over PX4's HIL link."""

from __future__ import annotations

from pathlib import Path

import click

from atdm_sitl.errors import UsageError


class _AutopilotChoice(click.ParamType):
    """Validated against the runner's registry at parse time, without importing it for --help."""

    name = "autopilot"

    def convert(self, value, param, ctx):
        from atdm_sitl.sim.runner import AUTOPILOTS

        if value not in AUTOPILOTS:
            self.fail(f"{value!r} is not one of: {', '.join(AUTOPILOTS)}", param, ctx)
        return value


@click.command("run")
@click.option("--autopilot", type=_AutopilotChoice(), required=True, metavar="NAME",
              help="Flight stack: 'external' waits for any stack on 127.0.0.1:4560+N; 'px4' starts --px4-bin.")
@click.option("--px4-bin", type=click.Path(dir_okay=False, path_type=Path), envvar="PX4_SITL_BIN",
              metavar="PATH", help="PX4 SITL binary (build/px4_sitl_default/bin/px4). Env: PX4_SITL_BIN.")
@click.option("--instance", type=click.IntRange(0, 99), default=0, show_default=True,
              help="Vehicle instance: HIL TCP port 4560+N, PX4 MAVLink ports 14540+N.")
@click.option("--speed", type=float, default=None, metavar="X",
              help="Pace at X times real time (1 = real time). Default: as fast as lockstep allows.")
@click.option("--duration", "duration_s", type=float, default=60.0, show_default=True, metavar="S",
              help="Simulation seconds to run.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("runs/latest"),
              show_default=True, metavar="DIR", help="Where summary.json, run.log and PX4's files go.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of every sensor noise source.")
@click.option("--peer-timeout", "peer_timeout_s", type=float, default=120.0, show_default=True, metavar="S",
              help="Wall seconds to wait for the flight stack to connect (and to reconnect).")
@click.pass_obj
def run(obj, autopilot: str, px4_bin: Path | None, instance: int, speed: float | None, duration_s: float,
        out_dir: Path, seed: int, peer_timeout_s: float) -> None:
    """Run a HIL session and write DIR/summary.json and DIR/run.log."""
    import logging

    from atdm_sitl.sim.lockstep import LockstepConfig
    from atdm_sitl.sim.runner import RunOptions, run_session

    if speed is not None and not speed > 0:
        raise UsageError(f"--speed must be > 0, got {speed}")
    if not duration_s > 0:
        raise UsageError(f"--duration must be > 0, got {duration_s}")
    if autopilot != "px4" and px4_bin is not None and click.get_current_context().get_parameter_source(
            "px4_bin") == click.core.ParameterSource.COMMANDLINE:
        raise UsageError("--px4-bin only applies to --autopilot px4")
    options = RunOptions(autopilot=autopilot, out_dir=out_dir, instance=instance, speed=speed,
                         duration_s=duration_s, px4_bin=px4_bin, seed=seed,
                         lockstep=LockstepConfig(connect_timeout_s=peer_timeout_s))

    def echo_to_terminal(log: logging.Logger) -> None:
        h = logging.StreamHandler()
        h.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
        log.addHandler(h)

    summary = run_session(options, obj.vehicle(), on_log=echo_to_terminal)
    if summary.ended_by == "no_peer":
        raise click.ClickException(f"no flight stack connected to 127.0.0.1:{summary.port} within "
                                   f"{peer_timeout_s:g} s (summary in {out_dir / 'summary.json'})")
    click.echo(f"{out_dir / 'summary.json'}: sim {summary.sim_time_s:.2f} s in {summary.wall_time_s:.2f} s "
               f"({summary.real_time_factor:.1f}x), {summary.lockstep_timeouts} lockstep timeouts, "
               f"{summary.reconnects} reconnects, ended by {summary.ended_by}")
