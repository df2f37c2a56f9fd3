"""``atdm-sitl workspace``: the end-effector's reachable set for the three cases of docs/model.md §3.5."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import click

from atdm_sitl.cli.types import FiniteFloat, output_dir_option

if TYPE_CHECKING:
    from atdm_sitl.design.workspace import Case


@click.command()
@click.option(
    "--case",
    type=click.Choice(["hover", "yaw", "yaw-vertical"]),
    required=True,
    help="hover: UAV still; yaw: plus free yaw; yaw-vertical: plus vertical motion.",
)
@output_dir_option("Directory for workspace_<case>.npz/.ply/.png.", required=True)
@click.option(
    "--samples",
    type=click.IntRange(min=16),
    default=2**17,
    show_default=True,
    help="Joint-space samples (rounded up to a power of two for the Sobol' sequence).",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the sampling Generator.")
@click.option(
    "--vertical-m",
    "vertical_m",
    type=FiniteFloat(min=0),
    default=0.5,
    show_default=True,
    help="Vertical half range of the UAV for case yaw-vertical (m).",
)
@click.option(
    "--alpha-m",
    "alpha_m",
    type=FiniteFloat(min=0, min_open=True),
    default=0.02,
    show_default=True,
    help="Alpha-shape resolution for the volume (m).",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
@click.pass_obj
def workspace(
    obj, case: Case, out_dir: Path, samples: int, seed: int, vertical_m: float, alpha_m: float, as_json: bool
) -> None:
    """Sample the reachable end-effector set, write the cloud (NPZ, PLY) and a plot, print its size.

    Positions are in the frame of the UAV's initial hover pose (body FLU, origin at the UAV COM).
    """
    import numpy as np

    from atdm_sitl.cli.progress import status_line
    from atdm_sitl.design.workspace import WorkspaceSpec, plot, study, write_npz, write_ply
    from atdm_sitl.extras import require_extra

    require_extra("plots", "matplotlib", "atdm-sitl workspace (its plot)")
    vehicle = obj.vehicle()
    spec = WorkspaceSpec(case=case, samples=samples, vertical_half_range_m=vertical_m, alpha_m=alpha_m)
    rng = np.random.default_rng(seed)
    with status_line(f"workspace {case}: {samples} joint-space samples, alpha-shape volume ...") as status:
        ws = study(vehicle.arm, spec, rng)
        out_dir.mkdir(parents=True, exist_ok=True)
        stem = out_dir / f"workspace_{case}"
        files = {"npz": stem.with_suffix(".npz"), "ply": stem.with_suffix(".ply"), "png": stem.with_suffix(".png")}
        status(f"workspace {case}: writing the point cloud ...")
        write_npz(ws, files["npz"])
        write_ply(ws.points_m, files["ply"], f"ATDM workspace case {case}, frame H (hover pose, FLU), seed {seed}")
        status(f"workspace {case}: plotting ...")
        plot(ws, files["png"], rng)
    if as_json:
        click.echo(
            json.dumps(
                {
                    "case": case,
                    "points": int(len(ws.points_m)),
                    "volume_m3": ws.volume_m3,
                    "bbox_m": {"min": list(ws.bbox_min_m), "max": list(ws.bbox_max_m)},
                    "method": ws.method,
                    "seed": seed,
                    "files": {k: str(v) for k, v in files.items()},
                }
            )
        )
        return
    click.echo(f"case {case}: {len(ws.points_m)} points")
    click.echo(
        "bbox_m: min "
        + " ".join(f"{v:+.3f}" for v in ws.bbox_min_m)
        + "  max "
        + " ".join(f"{v:+.3f}" for v in ws.bbox_max_m)
    )
    click.echo(f"volume_m3: {ws.volume_m3:.5f}  ({ws.method})")
    for v in files.values():
        click.echo(f"wrote {v}")
