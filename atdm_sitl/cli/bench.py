"""``atdm-sitl bench``: every layer's cost measured side by side in one run, against their targets (bench/RESULTS.md)."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import click

from atdm_sitl.errors import UsageError

#: The harness lives in the source checkout's bench/ (it measures the package; it is not part of it).
_BENCH_DIR = Path(__file__).resolve().parents[2] / "bench"


def _harness():
    """``bench/harness.py`` of the source checkout this package runs from."""
    if not (_BENCH_DIR / "harness.py").is_file():
        raise UsageError(f"atdm-sitl bench runs from a source checkout: {_BENCH_DIR / 'harness.py'} not found")
    root = str(_BENCH_DIR.parent)
    if root not in sys.path:
        sys.path.insert(0, root)  # the spawned echo peer inherits sys.path and imports bench.harness too
    return importlib.import_module("bench.harness")


@click.command("bench")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON instead of a table.")
@click.option("--quick", is_flag=True, help="Tiny durations (seconds in all): checks the plumbing, not the speed.")
@click.option("--no-sweep", is_flag=True, help="Skip the WC1 sweep (the longest measurement).")
@click.option("--no-grasp", is_flag=True, help="Skip the aerial-grasp flight (a whole mission, also with --quick).")
@click.option(
    "--instance",
    type=click.IntRange(0, 99),
    default=90,
    show_default=True,
    help="Instance of the full-SITL measurements, the hover and the grasp (HIL TCP 4560+N, MAVLink UDP 14540+N).",
)
@click.pass_obj
def bench(obj, as_json: bool, quick: bool, no_sweep: bool, no_grasp: bool, instance: int) -> None:
    """Measure bare mj_step, the plant, plant + HIL server (echo peer), full SITL with the embedded
    autopilot, WC1 and its sweep, the CAN round trip, the recording overhead and an aerial-grasp
    flight, in one run."""
    import json

    run_all = _harness().run_all

    report = run_all(obj.vehicle(), quick=quick, instance=instance, sweep=not no_sweep, grasp=not no_grasp)
    if as_json:
        click.echo(json.dumps(report.as_dict(), indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    m = report.machine
    table = Table(
        title=f"atdm-sitl bench: {m['nproc']} x {m['cpu']}, load {m['load_1min']}"
        + (" (quick: figures mean little)" if quick else "")
    )
    for col in ("figure", "what", "value", "target", "ratio", "met"):
        table.add_column(col, justify="right" if col in ("value", "target", "ratio") else "left")
    for f in report.figures:
        target = "" if f.target is None else f"{'>=' if f.target_kind == 'min' else '<='} {f.target:.3g}"
        ratio = "" if f.ratio is None else f"{f.ratio:.2f}"
        met = {None: "", True: "yes", False: "NO"}[f.met]
        table.add_row(f.name, f.what, f"{f.value:.3g} {f.unit}", target, ratio, met)
    Console(width=None if sys.stdout.isatty() else 150).print(table)
