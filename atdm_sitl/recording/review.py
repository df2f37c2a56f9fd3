"""Open a recording: the native viewer, or the web viewer bound to 127.0.0.1.

Library side of ``atdm-sitl review``. Checks the file before starting a viewer (a missing or non-Rerun
file is the user's to fix: :class:`~atdm_sitl.errors.UsageError`), owns the viewer process and stops it
with a deadline on the way out (Ctrl-C, SIGTERM under
:func:`~atdm_sitl.signals.sigterm_as_interrupt`, or ``duration_s`` elapsed).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from atdm_sitl.errors import UsageError
from atdm_sitl.recording.viewer import WebPorts, start_native_viewer, start_web_viewer

#: The first bytes of every .rrd (Rerun's stream header: "RRF2" + version + options).
RRD_MAGIC = b"RRF2"


class RecordingFileError(UsageError):
    """The path is not a readable Rerun recording."""


def check_recording(path: Path) -> Path:
    """``path`` if it is a readable file starting with the .rrd header; else RecordingFileError."""
    path = Path(path)
    if not path.exists():
        raise RecordingFileError(f"no such recording: {path}")
    if not path.is_file():
        raise RecordingFileError(f"not a file: {path}")
    try:
        with path.open("rb") as f:
            head = f.read(len(RRD_MAGIC))
    except OSError as exc:
        raise RecordingFileError(f"cannot read {path}: {exc.strerror}") from exc
    if head != RRD_MAGIC:
        raise RecordingFileError(f"not a Rerun recording (.rrd): {path}")
    return path


@dataclass(frozen=True, slots=True)
class ReviewSession:
    """What was opened: the viewer's PID and, for the web viewer, the address to browse to."""

    pid: int
    url: str | None


def review(
    path: Path,
    *,
    web: bool = False,
    grpc_port: int = 0,
    web_port: int = 0,
    open_browser: bool = False,
    duration_s: float | None = None,
    on_ready: Callable[[ReviewSession], None] = lambda s: None,
) -> int | None:
    """Show ``path`` until the viewer exits, ``duration_s`` passes (None: no limit) or the caller is
    interrupted; the viewer is stopped (SIGTERM, then SIGKILL after a grace) on every way out.

    Returns the viewer's exit code if it exited by itself, else None.
    """
    path = check_recording(path)
    if web:
        ports = WebPorts.pick(grpc_port, web_port)
        viewer = start_web_viewer(ports, [path], open_browser=open_browser)
        url: str | None = ports.url
    else:
        viewer = start_native_viewer([path], port=grpc_port)
        url = None
    with viewer:
        on_ready(ReviewSession(viewer.pid, url))
        started = time.monotonic()
        remaining = None if duration_s is None else max(0.0, duration_s - (time.monotonic() - started))
        return viewer.wait(remaining)
