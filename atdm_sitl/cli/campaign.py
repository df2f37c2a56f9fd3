"""``atdm-sitl campaign``: many sessions as one experiment (docs/campaigns.md).

``run`` expands a campaign file (or a packaged campaign by name) into cases and runs each as an
isolated session on a backend; ``report`` prints the grouped statistics of a campaign directory and
writes plots comparing the groups. The work is in :mod:`atdm_sitl.campaign`; this module parses
options and prints.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click

from atdm_sitl.cli.types import OUTPUT_DIR


@click.group()
def campaign() -> None:
    """Sweeps and Monte Carlo runs of the studies: one isolated session per case, one results table."""


@campaign.command("run")
@click.argument("source", metavar="FILE|NAME")
@click.option(
    "-o",
    "--out",
    "out_dir",
    type=OUTPUT_DIR,
    default=None,
    metavar="DIR",
    help="Campaign directory (cases/, results.csv, results.parquet). Default: ./campaign-<name>.",
)
@click.option(
    "--backend",
    type=click.Choice(["local", "ray"]),
    default="local",
    show_default=True,
    help="Where the cases run: local = a pool of worker processes on this machine; ray = Ray tasks "
    "(the ray extra), each declaring the CPUs its case keeps busy.",
)
@click.option(
    "--address",
    default=None,
    metavar="ADDR",
    help="Ray cluster to join: auto, HOST:PORT or ray://HOST:PORT. Default: start Ray on this machine.",
)
@click.option(
    "--jobs",
    type=click.IntRange(min=1, max=256),
    default=1,
    show_default=True,
    metavar="N",
    help="Cases run at once (local backend). An embedded-autopilot case keeps about two cores busy.",
)
@click.option("--limit", type=click.IntRange(min=1), default=None, metavar="N", help="Run only the first N cases.")
@click.option("--resume", is_flag=True, help="Keep the cases of DIR that completed ok; run the others.")
def run(
    source: str,
    out_dir: Path | None,
    backend: str,
    address: str | None,
    jobs: int,
    limit: int | None,
    resume: bool,
) -> None:
    """Run the campaign FILE (TOML) or the packaged campaign NAME (grasp-reliability, grasp-atdm-vs-serial,
    wc23-seeds, wc1-sweep)."""
    from atdm_sitl.campaign.backends import LocalBackend
    from atdm_sitl.campaign.runner import ProgressDisplay, run_campaign
    from atdm_sitl.campaign.spec import load_campaign
    from atdm_sitl.errors import UsageError
    from atdm_sitl.extras import require_extra

    require_extra("campaign", "pyarrow", "atdm-sitl campaign run")
    if backend == "ray":
        require_extra("ray", "ray", "atdm-sitl campaign run --backend ray")
        from atdm_sitl.campaign.ray_backend import RayBackend

        runner: RayBackend | LocalBackend = RayBackend(address)
    else:
        if address is not None:
            raise UsageError("--address is for --backend ray")
        runner = LocalBackend(jobs)
    spec = load_campaign(source)
    out_dir = out_dir or Path(f"campaign-{spec.name}")
    with ProgressDisplay(f"campaign {spec.name}") as display:
        outcome = run_campaign(spec, out_dir, runner, limit=limit, resume=resume, progress=display)
    kept = f", {outcome.skipped} kept from before" if outcome.skipped else ""
    click.echo(
        f"{outcome.cases} cases ({outcome.failed} failed{kept}) in {outcome.wall_s:.1f} s; "
        f"results: {', '.join(str(p) for p in outcome.tables)}"
    )


def _fmt(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.4g}"


@campaign.command("report")
@click.argument("out_dir", metavar="DIR", type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of tables (no plots).")
@click.option("--no-plots", is_flag=True, help="Do not write DIR/plots/*.png.")
def report(out_dir: Path, as_json: bool, no_plots: bool) -> None:
    """Grouped statistics of the campaign in DIR: per group, each metric's mean and 95 % interval and the
    success rate with its Wilson interval; PNG plots comparing the groups in DIR/plots/."""
    from atdm_sitl.campaign.report import group_label, report_json, write_plots

    doc = report_json(out_dir)
    if as_json:
        click.echo(json.dumps(doc, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console(file=sys.stdout, width=200 if not sys.stdout.isatty() else None)
    console.print(f"{doc['cases']} cases, {doc['failed']} failed")
    for g in doc["groups"]:
        table = Table(title=f"{group_label(g['factors'])}  (n={g['n']})", title_justify="left")
        table.add_column("figure")
        table.add_column("mean", justify="right")
        table.add_column("95 % interval", justify="right")
        lo, hi = g["success_ci95"]
        table.add_row("success rate", _fmt(g["success_rate"]), f"[{_fmt(lo)}, {_fmt(hi)}]")
        for name, m in g["metrics"].items():
            table.add_row(name, _fmt(m["mean"]), f"[{_fmt(m['ci95'][0])}, {_fmt(m['ci95'][1])}]")
        console.print(table)
        for fail in g.get("failures", ()):
            console.print(f"  failed at {fail['step']}: {fail['n']} case(s)", markup=False)
            for reason in fail["reasons"][:3]:
                console.print(f"    {reason}", markup=False)
    if not no_plots:
        from atdm_sitl.extras import require_extra

        require_extra("plots", "matplotlib", "atdm-sitl campaign report (plots; --no-plots skips them)")
        paths = write_plots(doc, out_dir)
        click.echo(f"plots: {out_dir / 'plots'} ({len(paths)} PNG)")
