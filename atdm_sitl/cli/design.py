"""``atdm-sitl design``: analytic design tools (tendon transmission, antiparallelogram rolling joint)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import click


@click.group()
def design() -> None:
    """Analytic design studies of the ATDM (no simulation)."""


@design.command("tendons")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@click.option("--points", default=9, show_default=True, type=click.IntRange(min=2),
              help="Samples of each joint's range for the stiffness.")
@click.pass_obj
def tendons(obj, as_json: bool, points: int) -> None:
    """Tension-amplification tendons: N, torque limit, stiffness, strand tension vs the N = 1 baseline."""
    from atdm_sitl.design.tendons import analyse

    a = analyse(obj.vehicle(), points=points)
    if as_json:
        click.echo(json.dumps(_tendons_json(a)))
        return
    click.echo(f"cable: breaking load {a.breaking_load_n:g} N, max working tension {a.max_tension_n:g} N, "
               f"pretension {a.pretension_n:g} N, EA {a.axial_rigidity_n:g} N")
    for j in a.joints:
        click.echo(f"\n{j.tat.joint} (motor: {', '.join(j.motors)}; k_cable = EA / L_free = "
                   f"{j.tat.k_cable_n_m:.0f} N/m)")
        click.echo(f"  {'':<10}{'N':>4}{'k min..max [N m/rad]':>26}{'rating':>8}{'dT [N]':>9}{'limit':>7}"
                   f"{'tau min..max [N m]':>22}{'T ago/ant [N]':>16}{'SF':>6}")
        for label, t in (("TAT", j.tat), ("N=1", j.baseline)):
            for i, lim in enumerate(t.torque_limits):
                k = f"{t.stiffness_min_n_m_rad:.1f}..{t.stiffness_max_n_m_rad:.1f}" if i == 0 else ""
                click.echo(f"  {label if i == 0 else '':<10}{t.amplification if i == 0 else '':>4}{k:>26}"
                           f"{lim.level:>8}{lim.delta_tension_n:>9.1f}{lim.limited_by:>7}"
                           f"{f'{lim.torque_min_n_m:.2f}..{lim.torque_max_n_m:.2f}':>22}"
                           f"{f'{lim.agonist_tension_n:.1f}/{lim.antagonist_tension_n:.1f}':>16}"
                           f"{lim.breaking_safety_factor:>6.2f}")


def _tendons_json(a) -> dict:
    def transmission(t) -> dict:
        d = dataclasses.asdict(t)
        d["stiffness_min_n_m_rad"] = t.stiffness_min_n_m_rad
        d["stiffness_max_n_m_rad"] = t.stiffness_max_n_m_rad
        return d

    return {
        "cable": {"breaking_load_n": a.breaking_load_n, "max_tension_n": a.max_tension_n,
                  "pretension_n": a.pretension_n, "axial_rigidity_n": a.axial_rigidity_n,
                  "k_cable_n_m": {j.tat.joint: j.tat.k_cable_n_m for j in a.joints}},
        "joints": {j.tat.joint: {"motors": list(j.motors), "tat": transmission(j.tat),
                                 "baseline": transmission(j.baseline)} for j in a.joints},
    }
