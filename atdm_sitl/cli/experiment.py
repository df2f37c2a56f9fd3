"""``atdm-sitl experiment``: the paper's working conditions (reference §8), one subcommand each.

Each subcommand is a thin shell over ``atdm_sitl.studies.wcN`` (which returns typed results and
writes the files); this module only parses options and prints. To add working condition N: write
``atdm_sitl/studies/wcN.py`` and a ``@experiment.command("wcN")`` here.
"""

from __future__ import annotations

import json
from pathlib import Path

import click


@click.group()
def experiment() -> None:
    """The paper's comparison studies of the ATDM against a conventional serial arm."""


def _fmt(x: float) -> str:
    return f"{x:.4g}"


@experiment.command("wc1")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables.")
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              metavar="DIR", help="Write time-series CSV and PNG plots (and the sweep CSV) to DIR.")
@click.option("--sweep", is_flag=True,
              help="Run the study over the choices the paper leaves open and print one table of ratios "
                   "(with --json: {\"cases\": [...], \"assumptions\": {...}}).")
@click.option("--duration", "duration_s", type=click.FloatRange(min=0.0, min_open=True, max=3600.0), default=20.0,
              show_default=True, metavar="S", help="Seconds of motion the metrics cover (after a 1.5 s smooth start).")
@click.option("--gravity", type=click.Choice(["rest", "inertial", "total"]), default="rest", show_default=True,
              help="rest: gravity in, the rest pose's static wrench subtracted; inertial: gravity out; "
                   "total: the raw mount wrench, weight included. (The sweep shows rest and inertial.)")
@click.pass_obj
def wc1(obj, as_json: bool, out_dir: Path | None, sweep: bool, duration_s: float, gravity: str) -> None:
    """Working condition 1: UAV held fixed, elbow (5 s) and wrist (10 s) sinusoids of amplitude pi/2.

    Both arms; the disturbance is the wrench the mount force/torque sensor measures, with the
    complete analytic model beside it. Prints MAV and RMSV of |F_dis| and |tau_dis| per arm and the
    ATDM/serial ratios.
    """
    from atdm_sitl.studies import wc1 as study

    vehicle = obj.vehicle()
    options = study.Wc1Options(duration_s=duration_s, gravity=gravity)  # type: ignore[arg-type]
    if sweep:
        result = study.run_sweep(vehicle, options)
        paths = [study.write_sweep_csv(result, out_dir)] if out_dir is not None else []
        if as_json:
            click.echo(json.dumps(result.to_json()))
            return
        _print_sweep(result)
    else:
        result = study.run_wc1(vehicle, options)
        paths = study.write_outputs(result, out_dir) if out_dir is not None else []
        if as_json:
            click.echo(json.dumps(result.to_json()))
            return
        _print_wc1(result)
    for p in paths:
        click.echo(f"wrote {p}")


def _console():
    from rich.console import Console

    return Console(width=160, highlight=False)


def _print_wc1(result) -> None:
    from rich.table import Table

    t = Table(title=f"Working condition 1, UAV fixed — disturbance on the UAV (gravity: {result.options.gravity}; "
                    f"{result.options.duration_s:g} s)")
    for col in ("arm", "source", "|F| MAV [N]", "|F| RMSV [N]", "|tau| MAV [N m]", "|tau| RMSV [N m]",
                "model err F", "model err tau"):
        t.add_column(col, justify="left" if col in ("arm", "source") else "right")
    for r in (result.atdm, result.serial):
        t.add_row(r.variant, "mount sensor", _fmt(r.force.mav), _fmt(r.force.rmsv), _fmt(r.torque.mav),
                  _fmt(r.torque.rmsv), "", "")
        t.add_row("", "complete model", _fmt(r.model_force.mav), _fmt(r.model_force.rmsv), _fmt(r.model_torque.mav),
                  _fmt(r.model_torque.rmsv), f"{100 * r.model_force_error:.2f} %", f"{100 * r.model_torque_error:.2f} %")
        t.add_row("", "ref. §2 (printed tau, F + m r_oc'')", _fmt(r.reference_force_completed.mav),
                  _fmt(r.reference_force_completed.rmsv), _fmt(r.reference_torque.mav), _fmt(r.reference_torque.rmsv),
                  "", "")
    t.add_row("ATDM/serial", "mount sensor", _fmt(result.force_ratio.mav), _fmt(result.force_ratio.rmsv),
              _fmt(result.torque_ratio.mav), _fmt(result.torque_ratio.rmsv), "", "", style="bold")
    con = _console()
    con.print(t)
    a = result.atdm
    con.print(f"atdm capstan reaction (J_out psi'', part of |tau|): MAV {_fmt(a.capstan_reaction_torque.mav)} N m, "
              f"RMSV {_fmt(a.capstan_reaction_torque.rmsv)} N m")
    for r in (result.atdm, result.serial):
        con.print(f"{r.variant}: coupling error max {r.coupling_error_max_rad:.2e} rad, "
                  f"tracking error max {r.tracking_error_max_rad:.3f} rad")
    s = result.assumptions
    con.print(f"gravity: {s['gravity_meaning']}; link COM: {s['link_com']}; serial actuators at: "
              f"{s['serial_actuator_placement']}; actuators: "
              + ", ".join(f"{k}={v}" for k, v in s["actuator_kinds"].items()))
    con.print(f"motion: {s['motion']['mapping']}; metrics over {s['metrics_window']}")


def _print_sweep(result) -> None:
    from rich.table import Table

    t = Table(title="Working condition 1 sweep — ATDM / serial ratios (published ratios deliberately not used)")
    for col in ("wrist drives", "serial act. at", "link COM", "gravity", "|F| RMSV atdm / serial [N]",
                "|tau| RMSV atdm / serial [N m]", "F MAV", "F RMSV", "tau MAV", "tau RMSV", "model err"):
        t.add_column(col, justify="left" if col in ("wrist drives", "serial act. at", "link COM", "gravity") else "right")
    for i, r in enumerate(result.rows):
        c = r.case
        err = max(r.atdm.model_force_error, r.atdm.model_torque_error, r.serial.model_force_error,
                  r.serial.model_torque_error)
        t.add_row(c.wrist_drive, c.placement, c.link_com, c.gravity,
                  f"{_fmt(r.atdm.force.rmsv)} / {_fmt(r.serial.force.rmsv)}",
                  f"{_fmt(r.atdm.torque.rmsv)} / {_fmt(r.serial.torque.rmsv)}",
                  _fmt(r.force_ratio.mav), _fmt(r.force_ratio.rmsv), _fmt(r.torque_ratio.mav),
                  _fmt(r.torque_ratio.rmsv), f"{100 * err:.2f} %", style="bold" if i == 0 else None,
                  end_section=c.gravity == "inertial" and i % 4 == 3)
    con = _console()
    con.print(t)
    con.print("first row = the packaged vehicle's defaults; model err = worst relative RMS error of the complete "
              "analytic model against the mount sensor over the four series of that row")
