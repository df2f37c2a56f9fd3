"""``atdm-sitl review FILE.rrd [--web]``: open a flight recording in the Rerun viewer."""

from __future__ import annotations

from pathlib import Path

import click

from atdm_sitl.cli.types import FiniteFloat


@click.command()
@click.argument("recording", type=click.Path(path_type=Path), metavar="FILE.rrd")
@click.option(
    "--web",
    is_flag=True,
    envvar="ATDM_REVIEW_WEB",
    help="Serve the web viewer on 127.0.0.1 instead of opening a native window. Env: ATDM_REVIEW_WEB.",
)
@click.option(
    "--web-port",
    type=click.IntRange(0, 65535),
    default=0,
    show_default="a free port",
    metavar="PORT",
    help="HTTP port of the web viewer (with --web).",
)
@click.option(
    "--grpc-port",
    type=click.IntRange(0, 65535),
    default=0,
    show_default="a free port",
    metavar="PORT",
    help="Port of the viewer's own gRPC server (127.0.0.1).",
)
@click.option("--open-browser", is_flag=True, help="With --web, also open the page in the default browser.")
@click.option(
    "--duration",
    "duration_s",
    type=FiniteFloat(min=0.0, min_open=True),
    default=None,
    metavar="SECONDS",
    help="Stop the viewer after this long (default: until it is closed or Ctrl-C).",
)
def review(
    recording: Path, web: bool, web_port: int, grpc_port: int, open_browser: bool, duration_s: float | None
) -> None:
    """Open a recording (FILE.rrd written by --record or the experiments).

    The web viewer and the viewer's gRPC server are bound to 127.0.0.1 only; from another machine use
    an SSH tunnel. Ctrl-C (or SIGTERM) stops the viewer.
    """
    from atdm_sitl.extras import require_extra

    require_extra("record", "rerun", "atdm-sitl review")
    from atdm_sitl.recording.review import ReviewSession
    from atdm_sitl.recording.review import review as open_review
    from atdm_sitl.signals import sigterm_as_interrupt

    def ready(session: ReviewSession) -> None:
        if session.url:
            click.echo(f"web viewer (pid {session.pid}): {session.url}")
        else:
            click.echo(f"viewer (pid {session.pid}) showing {recording}")
        click.echo("Ctrl-C to stop." if duration_s is None else f"stopping after {duration_s:g} s.")

    try:
        with sigterm_as_interrupt():
            open_review(
                recording,
                web=web,
                grpc_port=grpc_port,
                web_port=web_port,
                open_browser=open_browser,
                duration_s=duration_s,
                on_ready=ready,
            )
    except KeyboardInterrupt:
        click.echo("viewer stopped.")
