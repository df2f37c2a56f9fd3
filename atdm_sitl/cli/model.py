"""``atdm-sitl model``: the generated MuJoCo model."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from atdm_sitl.cli.types import OUTPUT_FILE

if TYPE_CHECKING:
    from atdm_sitl.plant.mjcf import Variant


@click.group()
def model() -> None:
    """The MuJoCo model generated from the vehicle file."""


@model.command("export")
@click.option(
    "--variant",
    type=click.Choice(["atdm", "serial"]),
    default="atdm",
    show_default=True,
    help="atdm: every actuator on the base, tendon-driven; serial: actuators in the arm.",
)
@click.option(
    "-o",
    "--output",
    type=OUTPUT_FILE,
    required=True,
    metavar="FILE",
    help="Where to write the MJCF (open it with `python -m mujoco.viewer --mjcf FILE`).",
)
@click.option("--fix-uav", is_flag=True, help="Weld the UAV to the world (as in working condition 1).")
@click.pass_obj
def export(obj, variant: Variant, output: Path, fix_uav: bool) -> None:
    """Write the MJCF scene of one variant and check that MuJoCo loads it.

    The viewer opens it resting on its landing gear with the arm stowed (the start of every session);
    keyframes `stow` and `hover` are included. The arm is passive in this file: its drives, cables
    and rotor lag are the simulator's, so in the viewer the arm sags from its stow pose."""
    import mujoco

    from atdm_sitl.plant.mjcf import SceneOptions
    from atdm_sitl.plant.viewer_model import viewer_mjcf

    vehicle = obj.vehicle()
    xml = viewer_mjcf(vehicle, SceneOptions(variant=variant, fix_uav=fix_uav))
    m = mujoco.MjModel.from_xml_string(xml)  # fail here, not in the user's viewer
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(xml, encoding="utf-8")
    keys = ", ".join(m.keyframe(i).name for i in range(m.nkey))
    click.echo(
        f"wrote {output} ({variant}: {m.nbody} bodies, {m.nv} dofs, total mass {float(m.body_mass.sum()):.3f} kg;"
        f" keyframes {keys}; the arm is passive here, its drives are the simulator's)"
    )
