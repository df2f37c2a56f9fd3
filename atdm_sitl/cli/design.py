"""``atdm-sitl design``: analytic design tools (tendon transmission, antiparallelogram rolling joint)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import click

from atdm_sitl.cli.types import FINITE, output_dir_option


@click.group()
def design() -> None:
    """Analytic design studies of the ATDM (no simulation)."""


@design.command("tendons")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@click.option(
    "--points",
    default=9,
    show_default=True,
    type=click.IntRange(min=2),
    help="Samples of each joint's range for the stiffness.",
)
@click.pass_obj
def tendons(obj, as_json: bool, points: int) -> None:
    """Tension-amplification tendons: N, torque limit, stiffness, strand tension vs the N = 1 baseline."""
    from atdm_sitl.design.tendons import analyse

    a = analyse(obj.vehicle(), points=points)
    if as_json:
        click.echo(json.dumps(_tendons_json(a)))
        return
    click.echo(
        f"cable: breaking load {a.breaking_load_n:g} N, max working tension {a.max_tension_n:g} N, "
        f"pretension {a.pretension_n:g} N, EA {a.axial_rigidity_n:g} N"
    )
    for j in a.joints:
        click.echo(
            f"\n{j.tat.joint} (motor: {', '.join(j.motors)}; k_cable = EA / L_free = {j.tat.k_cable_n_m:.0f} N/m)"
        )
        click.echo(
            f"  {'':<10}{'N':>4}{'k min..max [N m/rad]':>26}{'rating':>8}{'dT [N]':>9}{'limit':>7}"
            f"{'tau min..max [N m]':>22}{'T ago/ant [N]':>16}{'SF':>6}"
        )
        for label, t in (("TAT", j.tat), ("N=1", j.baseline)):
            for i, lim in enumerate(t.torque_limits):
                k = f"{t.stiffness_min_n_m_rad:.1f}..{t.stiffness_max_n_m_rad:.1f}" if i == 0 else ""
                click.echo(
                    f"  {label if i == 0 else '':<10}{t.amplification if i == 0 else '':>4}{k:>26}"
                    f"{lim.level:>8}{lim.delta_tension_n:>9.1f}{lim.limited_by:>7}"
                    f"{f'{lim.torque_min_n_m:.2f}..{lim.torque_max_n_m:.2f}':>22}"
                    f"{f'{lim.agonist_tension_n:.1f}/{lim.antagonist_tension_n:.1f}':>16}"
                    f"{lim.breaking_safety_factor:>6.2f}"
                )


def _tendons_json(a) -> dict:
    def transmission(t) -> dict:
        d = dataclasses.asdict(t)
        d["stiffness_min_n_m_rad"] = t.stiffness_min_n_m_rad
        d["stiffness_max_n_m_rad"] = t.stiffness_max_n_m_rad
        return d

    return {
        "cable": {
            "breaking_load_n": a.breaking_load_n,
            "max_tension_n": a.max_tension_n,
            "pretension_n": a.pretension_n,
            "axial_rigidity_n": a.axial_rigidity_n,
            "k_cable_n_m": {j.tat.joint: j.tat.k_cable_n_m for j in a.joints},
        },
        "joints": {
            j.tat.joint: {"motors": list(j.motors), "tat": transmission(j.tat), "baseline": transmission(j.baseline)}
            for j in a.joints
        },
    }


@design.command("antiparallelogram")
@click.option(
    "--rc",
    "r_c_mm",
    type=FINITE,
    default=40.0,
    show_default=True,
    metavar="MM",
    help="Radius of the circle the centrode arc must match (mm).",
)
@click.option(
    "--w",
    "w_mm",
    type=FINITE,
    default=12.0,
    show_default=True,
    metavar="MM",
    help="Half the ground/coupler link length, AC = BD = 2w (mm).",
)
@output_dir_option("Write antiparallelogram_error.png to DIR (default: no plot).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
def antiparallelogram(r_c_mm: float, w_mm: float, out_dir: Path | None, as_json: bool) -> None:
    """Fit h and l of the crossed four-bar so its elliptic centrode matches a circle (docs/model.md §9).

    Minimises the integral of |r_e(t) - r_c| over the arc -pi/4 < t < pi/4 and reports the maximum
    error; the minimax fit (least maximum error) is printed beside it for comparison.
    """
    import math

    from atdm_sitl.design.antiparallelogram import fit, plot_error
    from atdm_sitl.extras import require_extra

    require_extra("plots", "matplotlib", "atdm-sitl design antiparallelogram (its error plot)")
    primary = fit(r_c_mm, w_mm, objective="l1")
    minimax = fit(r_c_mm, w_mm, objective="minimax")
    png = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        png = out_dir / "antiparallelogram_error.png"
        plot_error([primary, minimax], png)

    def summary(f) -> dict:
        return {
            "h_mm": f.h_mm,
            "l_mm": f.l_mm,
            "max_error_mm": f.max_error_mm,
            "mean_abs_error_mm": f.mean_abs_error_mm,
        }

    if as_json:
        click.echo(
            json.dumps(
                {
                    **summary(primary),
                    "rc_mm": r_c_mm,
                    "w_mm": w_mm,
                    "objective": "integral |r_e - r_c| dt",
                    "arc_half_angle_rad": primary.arc_half_angle_rad,
                    "arc_at_rolling_limits_rad": list(primary.arc_at_rolling_limits_rad),
                    "max_error_rolling_range_mm": primary.max_error_rolling_range_mm,
                    "minimax": summary(minimax),
                    "png": None if png is None else str(png),
                }
            )
        )
        return
    lo, hi = (math.degrees(a) for a in primary.arc_at_rolling_limits_rad)
    click.echo(
        f"circle r_c = {r_c_mm:g} mm, w = {w_mm:g} mm, arc |t| < {math.degrees(primary.arc_half_angle_rad):g} deg"
    )
    click.echo(f"h_mm = {primary.h_mm:.4f}")
    click.echo(f"l_mm = {primary.l_mm:.4f}")
    click.echo(f"max_error_mm = {primary.max_error_mm:.4f}  (mean |error| {primary.mean_abs_error_mm:.4f} mm)")
    click.echo(
        f"minimax fit: h = {minimax.h_mm:.4f} mm, l = {minimax.l_mm:.4f} mm, max error {minimax.max_error_mm:.4f} mm"
    )
    click.echo(
        f"rolling range [-90, 90] deg covers t from {lo:+.2f} to {hi:+.2f} deg; "
        f"max error there {primary.max_error_rolling_range_mm:.4f} mm"
    )
    if png is not None:
        click.echo(f"wrote {png}")
