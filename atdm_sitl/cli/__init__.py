"""The ``atdm-sitl`` command line: one root group, one module per command (group).

Commands are imported lazily, so ``atdm-sitl --help`` stays fast and a heavy dependency (MuJoCo,
Rerun, MAVSDK) loads only for the command that needs it. Errors derived from
:class:`atdm_sitl.errors.UsageError` become a one-line message and exit code 2, never a traceback; so does
an import of an optional extra's module that is not installed (the message names the extra).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path

import click

from atdm_sitl.errors import UsageError
from atdm_sitl.extras import missing_extra

#: command name -> "module:attribute" of its click command, relative to this package.
COMMANDS: dict[str, str] = {
    "model": "model:model",
    "kinematics": "kinematics:kinematics",
    "design": "design:design",
    "workspace": "workspace:workspace",
    "run": "run:run",
    "autopilot": "autopilot:autopilot",
    "review": "review:review",
    "experiment": "experiment:experiment",
    "can": "can:can",
    "demo": "demo:demo",
    "bench": "bench:bench",
    "campaign": "campaign:campaign",
}


@dataclass(slots=True)
class CliContext:
    """What every command receives through ``click.pass_obj``."""

    vehicle_path: Path | None

    def vehicle(self):
        from atdm_sitl.vehicle.loader import load_vehicle

        return load_vehicle(self.vehicle_path)


class LazyGroup(click.Group):
    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        target = COMMANDS.get(cmd_name)
        if target is None:
            return None
        module_name, attr = target.split(":")
        module = importlib.import_module(f"{__name__}.{module_name}")
        return getattr(module, attr)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except UsageError as exc:
            raise CliUsageError(str(exc)) from exc
        except ImportError as exc:
            # An extra's module that is not installed, found only where the command imports it.
            missing = missing_extra(exc, f"atdm-sitl {ctx.invoked_subcommand or ''}".rstrip())
            if missing is None:
                raise
            raise CliUsageError(str(missing)) from exc


class CliUsageError(click.ClickException):
    """A bad value, file or port: the user's to fix. Printed as one line, exit code 2."""

    exit_code = 2


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.option(
    "--vehicle",
    "vehicle_path",
    type=click.Path(dir_okay=False, path_type=Path),
    envvar="ATDM_VEHICLE",
    metavar="FILE",
    help="Vehicle parameter file (TOML). Default: the packaged ATDM description. Env: ATDM_VEHICLE.",
)
@click.version_option(package_name="atdm-sitl")
@click.pass_context
def main(ctx: click.Context, vehicle_path: Path | None) -> None:
    """atdm-sitl: fly the ATDM aerial tendon-driven manipulator in software.

    A MuJoCo plant of the hexrotor and its arm, a PX4 HIL bridge, an embedded autopilot that
    MAVSDK flies, the arm's CAN actuators, Rerun recordings and the paper's studies.
    """
    ctx.obj = CliContext(vehicle_path=vehicle_path)
