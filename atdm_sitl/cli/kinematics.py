"""``atdm-sitl kinematics``: the arm's MD-H forward kinematics on the command line."""

from __future__ import annotations

import json
import math

import click

from atdm_sitl.errors import UsageError


@click.group()
def kinematics() -> None:
    """Forward kinematics of the ATDM arm (modified D-H, Craig convention)."""


# ignore_unknown_options lets a negative angle such as -0.1 through as an argument instead of being
# parsed as an (unknown) short option; "--" works too.
@kinematics.command("fk", context_settings={"ignore_unknown_options": True})
@click.argument("angles", nargs=4, metavar="TH1 TH2 TH3 TH4")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
@click.pass_obj
def fk(obj, angles: tuple[str, str, str, str], as_json: bool) -> None:
    """Pose of frame 7 (end-effector) relative to MD-H frame 0 (the arm mount).

    TH1..TH4 are the four independent angles in radians: elbow (half the elbow angle, on each of
    its two virtual joints), wrist bending direction, half the wrist bending angle, forearm roll.
    Each must lie within the vehicle file's joint limits.
    """
    import numpy as np

    from atdm_sitl.arm.kinematics import forward

    vehicle = obj.vehicle()
    th = parse_joint_angles(angles, vehicle.arm.joints)
    t = forward(vehicle.arm, np.array(th))
    position = [float(v) for v in t[:3, 3]]
    rotation = [[float(v) for v in row] for row in t[:3, :3]]
    if as_json:
        click.echo(json.dumps({"position_m": position, "rotation": rotation}))
        return
    click.echo("frame 7 in MD-H frame 0")
    click.echo("position_m: " + "  ".join(f"{v:+.6f}" for v in position))
    click.echo("rotation:")
    for row in rotation:
        click.echo("  " + "  ".join(f"{v:+.6f}" for v in row))


def parse_joint_angles(texts: tuple[str, ...], joints) -> tuple[float, ...]:
    """Parse the four angles and check them against ``joints`` (a JointsConfig); UsageError if not."""
    out = []
    for name, text, lo, hi in zip(joints.names, texts, joints.lower_rad, joints.upper_rad):
        try:
            value = float(text)
        except ValueError:
            raise UsageError(f"{name}: {text!r} is not a number (angles are in radians)") from None
        if not math.isfinite(value) or not lo <= value <= hi:
            raise UsageError(f"{name} = {text} rad is outside the joint limits [{lo:.6g}, {hi:.6g}]")
        out.append(value)
    return tuple(out)
