"""``atdm-sitl experiment``: the paper's working conditions (docs/model.md §8), one subcommand each.

Each subcommand is a thin shell over ``atdm_sitl.studies.wcN`` (which returns typed results and
writes the files); this module only parses options and prints. To add working condition N: write
``atdm_sitl/studies/wcN.py`` and a ``@experiment.command("wcN")`` here.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import TYPE_CHECKING

import click

from atdm_sitl.cli.types import FINITE, FiniteFloat, output_dir_option

if TYPE_CHECKING:
    from atdm_sitl.studies.hover import Condition


@click.group()
def experiment() -> None:
    """The paper's comparison studies of the ATDM against a conventional serial arm."""


def _fmt(x: float) -> str:
    return f"{x:.4g}"


@experiment.command("wc1")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables.")
@output_dir_option("Write time-series CSV, PNG plots and one Rerun recording per arm (or the sweep CSV) to DIR.")
@click.option(
    "--sweep",
    is_flag=True,
    help="Run the study over the choices the paper leaves open and print one table of ratios "
    '(with --json: {"cases": [...], "assumptions": {...}}).',
)
@click.option(
    "--duration",
    "duration_s",
    type=FiniteFloat(min=0.0, min_open=True, max=3600.0),
    default=20.0,
    show_default=True,
    metavar="S",
    help="Seconds of motion the metrics cover (after a 1.5 s smooth start).",
)
@click.option(
    "--gravity",
    type=click.Choice(["rest", "inertial", "total"]),
    default="rest",
    show_default=True,
    help="rest: gravity in, the rest pose's static wrench subtracted; inertial: gravity out; "
    "total: the raw mount wrench, weight included. (The sweep shows rest and inertial.)",
)
@click.option("--no-record", is_flag=True, help="With -o DIR: skip the Rerun recordings (DIR/wc1_<arm>.rrd).")
@click.pass_obj
def wc1(
    obj, as_json: bool, out_dir: Path | None, sweep: bool, duration_s: float, gravity: str, no_record: bool
) -> None:
    """Working condition 1: UAV held fixed, elbow (5 s) and wrist (10 s) sinusoids of amplitude pi/2.

    Both arms; the disturbance is the wrench the mount force/torque sensor measures, with the
    complete analytic model beside it. Prints MAV and RMSV of |F_dis| and |tau_dis| per arm and the
    ATDM/serial ratios.
    """
    from atdm_sitl.studies import wc1 as study
    from atdm_sitl.studies import wc1_report

    vehicle = obj.vehicle()
    record_dir = None if (out_dir is None or no_record or sweep) else out_dir
    _require_output_extras(out_dir is not None and not sweep, record_dir is not None)
    options = study.Wc1Options(duration_s=duration_s, gravity=gravity, record_dir=record_dir)  # type: ignore[arg-type]
    if sweep:
        with _study_progress("wc1 sweep") as progress:
            sweep_result = study.run_sweep(vehicle, options, progress=progress)
        paths = [wc1_report.write_sweep_csv(sweep_result, out_dir)] if out_dir is not None else []
        if as_json:
            click.echo(json.dumps(sweep_result.to_json()))
            return
        _print_sweep(sweep_result)
    else:
        with _study_progress("wc1") as progress:
            result = study.run_wc1(vehicle, options, progress=progress)
        paths = wc1_report.write_outputs(result, out_dir) if out_dir is not None else []
        if record_dir is not None:
            paths += [record_dir / f"wc1_{v}.rrd" for v in ("atdm", "serial")]
        if as_json:
            click.echo(json.dumps(result.to_json()))
            return
        _print_wc1(result)
    for p in paths:
        click.echo(f"wrote {p}")


@contextlib.contextmanager
def _study_progress(title: str):
    """The study's progress bar (on a terminal; None piped), which also tells of a first numba compile."""
    from atdm_sitl.cli.progress import compile_status, progress_bar

    with progress_bar(title) as progress:
        show = None if progress is None else (lambda text: progress(text, None))
        with compile_status(show):
            yield progress


def _mav_rmsv_row(arm: str, source: str, force, torque, force_error: str = "", torque_error: str = "") -> tuple:
    """One row of the WC1 table: the force's and torque's MAV and RMSV, then the model errors (if any)."""
    return (
        arm,
        source,
        _fmt(force.mav),
        _fmt(force.rmsv),
        _fmt(torque.mav),
        _fmt(torque.rmsv),
        force_error,
        torque_error,
    )


def _require_output_extras(plots: bool, record: bool) -> None:
    """Fail before a study runs, not after, when its -o DIR outputs need an extra that is missing."""
    from atdm_sitl.extras import require_extra

    if plots:
        require_extra("plots", "matplotlib", "atdm-sitl experiment -o DIR (its plots)")
    if record:
        require_extra("record", "rerun", "atdm-sitl experiment -o DIR (its recordings; --no-record skips them)")


def _console():
    from rich.console import Console

    return Console(width=160, highlight=False)


def _print_wc1(result) -> None:
    from rich.table import Table

    t = Table(
        title=f"Working condition 1, UAV fixed — disturbance on the UAV (gravity: {result.options.gravity}; "
        f"{result.options.duration_s:g} s)"
    )
    for col in (
        "arm",
        "source",
        "|F| MAV [N]",
        "|F| RMSV [N]",
        "|tau| MAV [N m]",
        "|tau| RMSV [N m]",
        "model err F",
        "model err tau",
    ):
        t.add_column(col, justify="left" if col in ("arm", "source") else "right")
    for r in (result.atdm, result.serial):
        t.add_row(*_mav_rmsv_row(r.variant, "mount sensor", r.force, r.torque))
        t.add_row(
            *_mav_rmsv_row(
                "",
                "complete model",
                r.model_force,
                r.model_torque,
                f"{100 * r.model_force_error:.2f} %",
                f"{100 * r.model_torque_error:.2f} %",
            )
        )
        # The paper's formula (docs/model.md §7.1), completed with the -m r_oc'' force.
        t.add_row(
            *_mav_rmsv_row("", "paper (printed tau, F + m r_oc'')", r.reference_force_completed, r.reference_torque)
        )
    t.add_row(*_mav_rmsv_row("ATDM/serial", "mount sensor", result.force_ratio, result.torque_ratio), style="bold")
    con = _console()
    con.print(t)
    a = result.atdm
    con.print(
        f"atdm capstan reaction (J_out psi'', part of |tau|): MAV {_fmt(a.capstan_reaction_torque.mav)} N m, "
        f"RMSV {_fmt(a.capstan_reaction_torque.rmsv)} N m"
    )
    for r in (result.atdm, result.serial):
        con.print(
            f"{r.variant}: coupling error max {r.coupling_error_max_rad:.2e} rad, "
            f"tracking error max {r.tracking_error_max_rad:.3f} rad"
        )
    s = result.assumptions
    con.print(
        f"gravity: {s['gravity_meaning']}; link COM: {s['link_com']}; serial actuators at: "
        f"{s['serial_actuator_placement']}; actuators: " + ", ".join(f"{k}={v}" for k, v in s["actuator_kinds"].items())
    )
    con.print(f"motion: {s['motion']['mapping']}; metrics over {s['metrics_window']}")


def _print_sweep(result) -> None:
    from rich.table import Table

    t = Table(title="Working condition 1 sweep — ATDM / serial ratios (published ratios deliberately not used)")
    for col in (
        "wrist drives",
        "serial act. at",
        "link COM",
        "gravity",
        "|F| RMSV atdm / serial [N]",
        "|tau| RMSV atdm / serial [N m]",
        "F MAV",
        "F RMSV",
        "tau MAV",
        "tau RMSV",
        "model err",
    ):
        t.add_column(
            col, justify="left" if col in ("wrist drives", "serial act. at", "link COM", "gravity") else "right"
        )
    for i, r in enumerate(result.rows):
        c = r.case
        err = max(
            r.atdm.model_force_error, r.atdm.model_torque_error, r.serial.model_force_error, r.serial.model_torque_error
        )
        t.add_row(
            c.wrist_drive,
            c.placement,
            c.link_com,
            c.gravity,
            f"{_fmt(r.atdm.force.rmsv)} / {_fmt(r.serial.force.rmsv)}",
            f"{_fmt(r.atdm.torque.rmsv)} / {_fmt(r.serial.torque.rmsv)}",
            _fmt(r.force_ratio.mav),
            _fmt(r.force_ratio.rmsv),
            _fmt(r.torque_ratio.mav),
            _fmt(r.torque_ratio.rmsv),
            f"{100 * err:.2f} %",
            style="bold" if i == 0 else None,
            end_section=c.gravity == "inertial" and i % 4 == 3,
        )
    con = _console()
    con.print(t)
    con.print(
        "first row = the packaged vehicle's defaults; model err = worst relative RMS error of the complete "
        "analytic model against the mount sensor over the four series of that row"
    )


# ---- working conditions 2 and 3: hovering under a flight stack (atdm_sitl.studies.hover) --------------


def _hover_options(f):
    """The options wc2 and wc3 share."""
    options = [
        click.option("--json", "as_json", is_flag=True, help="Print one JSON object (stdout) instead of tables."),
        output_dir_option(
            "Write CSV, PNG plots, one Rerun recording per arm (DIR/<arm>.rrd) and "
            "the sessions' logs (DIR/<arm>/) to DIR."
        ),
        click.option(
            "--autopilot",
            type=click.Choice(["embedded", "px4"]),
            default="embedded",
            show_default=True,
            help="Flight stack: our embedded autopilot, or a real PX4 SITL binary (--px4-bin).",
        ),
        click.option(
            "--px4-bin",
            type=click.Path(dir_okay=False, path_type=Path),
            envvar="PX4_SITL_BIN",
            default=None,
            metavar="PATH",
            help="PX4 SITL binary (build/px4_sitl_default/bin/px4) [env PX4_SITL_BIN].",
        ),
        click.option(
            "--duration",
            "duration_s",
            type=FINITE,
            default=30.0,
            show_default=True,
            metavar="S",
            help="Seconds of arm motion the metrics cover (whole 10 s periods recommended), after "
            "a 10 s settle with the arm at rest and a 1.5 s smooth start.",
        ),
        click.option(
            "--instance",
            type=int,
            default=0,
            show_default=True,
            metavar="N",
            help="SITL instance: HIL port 4560+N, MAVSDK on UDP 14540+N.",
        ),
        click.option("--no-record", is_flag=True, help="Do not write the Rerun recordings."),
    ]
    for option in reversed(options):
        f = option(f)
    return f


def _run_hover(
    obj,
    condition: Condition,
    as_json: bool,
    out_dir: Path | None,
    autopilot: str,
    px4_bin: Path | None,
    duration_s: float,
    instance: int,
    no_record: bool,
) -> None:
    import tempfile

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

    from atdm_sitl.extras import require_extra
    from atdm_sitl.studies import hover as study

    require_extra("missions", "mavsdk", f"atdm-sitl experiment {condition} (MAVSDK flies the hover)")
    _require_output_extras(out_dir is not None, out_dir is not None and not no_record)
    options = study.HoverOptions(
        condition=condition,
        duration_s=duration_s,
        autopilot=autopilot,
        px4_bin=px4_bin if autopilot == "px4" else None,
        instance=instance,
    )
    vehicle = obj.vehicle()
    err = Console(stderr=True, highlight=False)
    with contextlib.ExitStack() as stack:
        work = out_dir if out_dir is not None else Path(stack.enter_context(tempfile.TemporaryDirectory()))
        progress = stack.enter_context(
            Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                TextColumn("{task.fields[info]}"),
                TimeElapsedColumn(),
                console=err,
                transient=False,
            )
        )
        tasks: dict[str, TaskID] = {}

        def on_progress(p) -> None:
            if p.arm not in tasks:
                tasks[p.arm] = progress.add_task(f"{condition} {p.arm}", total=options.duration_s, info="")
            info = f"{p.phase}  sim {p.sim_time_s:6.1f} s  {p.real_time_factor:4.1f}x real time"
            if p.motion_time_s is not None:
                info += f"  motion t {p.motion_time_s:5.1f} s"
            done = options.duration_s if p.phase in ("stow", "landing") else max(0.0, p.motion_time_s or 0.0)
            progress.update(tasks[p.arm], completed=min(done, options.duration_s), info=info)

        result = study.run_hover(
            vehicle, options, work, record=out_dir is not None and not no_record, progress=on_progress
        )
        paths = study.write_outputs(result, out_dir) if out_dir is not None else []
    if as_json:
        click.echo(json.dumps(result.to_json()))
        return
    _print_hover(result)
    for p in paths + [r.recording for r in result.runs if r.recording is not None]:
        click.echo(f"wrote {p}")


def _print_hover(result) -> None:
    import math

    from rich.table import Table

    o = result.options
    t = Table(
        title=f"Working condition {o.condition[-1]}, hovering ({o.autopilot} autopilot, "
        f"{o.duration_s:g} s of motion) — deviation from the settled hover (truth)"
    )
    for col in (
        "arm",
        "|dp| MAV [m]",
        "|dp| RMSV [m]",
        "|dp| max [m]",
        "att MAV [deg]",
        "att RMSV [deg]",
        "att max [deg]",
        "tilt RMSV [deg]",
        "heading RMSV [deg]",
        "unstable",
        "real time",
    ):
        t.add_column(col, justify="left" if col == "arm" else "right")
    deg = math.degrees
    for r, run in zip((result.atdm, result.serial), result.runs):
        t.add_row(
            r.arm,
            _fmt(r.position.mav),
            _fmt(r.position.rmsv),
            _fmt(r.position_max_m),
            _fmt(deg(r.attitude.mav)),
            _fmt(deg(r.attitude.rmsv)),
            _fmt(deg(r.attitude_max_rad)),
            _fmt(deg(r.tilt.rmsv)),
            _fmt(deg(r.heading.rmsv)),
            "YES" if r.stability.unstable else "no",
            f"{run.session['real_time_factor']:.1f}x",
        )
    t.add_row(
        "ATDM/serial",
        _fmt(result.position_ratio.mav),
        _fmt(result.position_ratio.rmsv),
        "",
        _fmt(result.attitude_ratio.mav),
        _fmt(result.attitude_ratio.rmsv),
        "",
        _fmt(result.tilt_ratio.rmsv),
        _fmt(result.heading_ratio.rmsv),
        "",
        "",
        style="bold",
    )
    for r in (result.atdm, result.serial):
        con_note = f"{r.arm}: heading drift {r.stability.heading_drift_deg_s:+.3f} deg/s over the window"
        t.caption = (t.caption + "; " if t.caption else "") + con_note
    con = _console()
    con.print(t)
    a = result.assumptions
    con.print(f"position: {a['position_deviation']}; attitude: {a['attitude_deviation']}")
    con.print(f"instability: {a['instability']}")
    con.print(f"metrics over {a['metrics_window']}; sensors: {a['sensors']}")


@experiment.command("wc2")
@_hover_options
@click.pass_obj
def wc2(obj, **kwargs) -> None:
    """Working condition 2: hovering under the flight controller; the three wrist joints swing
    (amplitude pi/2, period 10 s; studies/motions.py). Both arms, one full SITL session each.

    Prints MAV and RMSV of the true position deviation and of the attitude deviation per arm, the
    ATDM/serial ratios and an instability flag per arm.
    """
    _run_hover(obj, "wc2", **kwargs)


@experiment.command("wc3")
@_hover_options
@click.pass_obj
def wc3(obj, **kwargs) -> None:
    """Working condition 3: hovering under the flight controller; the arm moves as in working
    condition 1 (elbow 5 s, wrist 10 s, amplitude pi/2). Both arms, one full SITL session each.

    Prints MAV and RMSV of the true position deviation and of the attitude deviation per arm, the
    ATDM/serial ratios and an instability flag per arm.
    """
    _run_hover(obj, "wc3", **kwargs)
