"""The Rerun viewer as a child process we own: the native window or the web viewer on 127.0.0.1.

Why not ``rr.serve_web_viewer`` / ``rr.serve_grpc``: those in-process servers bind every interface
(docs/toolchain.md §4). The ``rerun`` CLI takes ``--bind 127.0.0.1``. We start the Rust binary that ships in
the wheel (``rerun_cli/rerun``) directly rather than the ``.venv/bin/rerun`` Python shim, because
killing the shim leaves its Rust child running; this way the PID we hold is the process that listens.

Every wait here has a deadline: start-up (the ports accept connections), and stop (SIGTERM, then
SIGKILL after the grace period).
"""

from __future__ import annotations

import importlib.util
import os
import signal
import socket
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

from atdm_sitl.errors import DeadlineError, UsageError

LOOPBACK = "127.0.0.1"
#: The viewer opens both ports within ~0.1 s on this machine; 15 s leaves room for a loaded 2-core box.
START_DEADLINE_S = 15.0
#: How long a native viewer must stay up after listening to count as started (a missing display
#: kills it within ~10 ms of listening; 1 s is ample and paid once per run).
NATIVE_SETTLE_S = 1.0
#: SIGTERM grace before SIGKILL; the viewer exits in well under a second on SIGTERM.
STOP_GRACE_S = 5.0


class ViewerError(UsageError):
    """The Rerun viewer could not be started (missing binary, no display, port taken)."""


def rerun_binary() -> Path:
    """The Rust ``rerun`` executable shipped in the rerun-sdk wheel (``RERUN_CLI_PATH`` overrides)."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        path = Path(override)
    else:
        spec = importlib.util.find_spec("rerun_cli")
        if spec is None or spec.origin is None:
            raise ViewerError("the rerun CLI is not installed (package rerun_cli from rerun-sdk)")
        path = Path(spec.origin).parent / "rerun"
    if not path.is_file():
        raise ViewerError(f"the rerun viewer binary is missing: {path}")
    return path


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 right now (the OS picks it; a small race is accepted)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return int(s.getsockname()[1])


def _port_open(port: int) -> bool:
    try:
        with socket.create_connection((LOOPBACK, port), timeout=0.2):
            return True
    except OSError:
        return False


def grpc_url(port: int) -> str:
    """The proxy URL an SDK connects to (``RecordingStream.connect_grpc``)."""
    return f"rerun+http://{LOOPBACK}:{port}/proxy"


def web_viewer_url(web_port: int, grpc_port: int) -> str:
    """The address to open in a browser: the web viewer, pointed at the gRPC proxy."""
    return f"http://{LOOPBACK}:{web_port}/?url={quote(grpc_url(grpc_port), safe='')}"


@dataclass(frozen=True, slots=True)
class WebPorts:
    grpc_port: int
    web_port: int

    @classmethod
    def pick(cls, grpc_port: int = 0, web_port: int = 0) -> WebPorts:
        """Ports as given, 0 meaning "any free one on 127.0.0.1"."""
        return cls(grpc_port or free_loopback_port(), web_port or free_loopback_port())

    @property
    def url(self) -> str:
        return web_viewer_url(self.web_port, self.grpc_port)


class ViewerProcess:
    """One ``rerun`` child process. Use as a context manager, or call :meth:`stop` yourself."""

    def __init__(
        self,
        args: Sequence[str],
        *,
        wait_ports: Sequence[int] = (),
        start_deadline_s: float = START_DEADLINE_S,
        log_path: Path | None = None,
    ) -> None:
        self.args = [str(rerun_binary()), *map(str, args)]
        self.grpc_port: int | None = None
        env = dict(os.environ)
        # Tells the viewer it is embedded in an app (skips the analytics first-run banner and prompt),
        # as rr.spawn does.
        env["RERUN_APP_ONLY"] = "true"
        out = open(log_path, "ab") if log_path is not None else subprocess.DEVNULL  # noqa: SIM115
        try:
            # Own process group: a Ctrl-C in the terminal reaches our Python first, and we stop the
            # viewer ourselves (with a deadline) instead of racing it.
            self._proc = subprocess.Popen(
                self.args, stdin=subprocess.DEVNULL, stdout=out, stderr=out, env=env, start_new_session=True
            )
        finally:
            if out is not subprocess.DEVNULL:
                out.close()  # type: ignore[union-attr]  # mypy does not narrow by identity: DEVNULL is the only int
        try:
            self._wait_ports(wait_ports, start_deadline_s)
        except BaseException:
            self.stop()
            raise

    @property
    def pid(self) -> int:
        return self._proc.pid

    def poll(self) -> int | None:
        return self._proc.poll()

    def _wait_ports(self, ports: Sequence[int], deadline_s: float) -> None:
        end = time.monotonic() + deadline_s
        pending = list(ports)
        while pending:
            code = self._proc.poll()
            if code is not None:
                raise ViewerError(f"the rerun viewer exited with code {code} before listening on {pending}")
            pending = [p for p in pending if not _port_open(p)]
            if not pending:
                return
            if time.monotonic() > end:
                raise DeadlineError(f"the rerun viewer did not listen on {LOOPBACK}:{pending} within {deadline_s} s")
            time.sleep(0.05)

    def wait(self, timeout_s: float | None) -> int | None:
        """Wait for the viewer to exit by itself, at most ``timeout_s`` (None: until it exits).

        Returns the exit code, or None if it still runs. Sleeps in short slices so Ctrl-C and SIGTERM
        are handled promptly.
        """
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            code = self._proc.poll()
            if code is not None:
                return code
            if end is not None and time.monotonic() >= end:
                return None
            time.sleep(0.1)

    def stop(self, grace_s: float = STOP_GRACE_S) -> int:
        """SIGTERM, wait ``grace_s``, then SIGKILL (and wait again, bounded). Returns the exit code."""
        if self._proc.poll() is None:
            self._proc.send_signal(signal.SIGTERM)
            try:
                self._proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout=grace_s)
        return int(self._proc.returncode)

    def __enter__(self) -> ViewerProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def start_web_viewer(
    ports: WebPorts, inputs: Sequence[str | Path] = (), *, open_browser: bool = False, log_path: Path | None = None
) -> ViewerProcess:
    """The web viewer and its gRPC proxy, both bound to 127.0.0.1, optionally preloaded with files.

    ``--serve-web`` hosts the viewer without trying to open a browser (``--web-viewer`` also opens one).
    Returns once both ports accept connections.
    """
    mode = "--web-viewer" if open_browser else "--serve-web"
    args = [
        mode,
        "--bind",
        LOOPBACK,
        "--port",
        str(ports.grpc_port),
        "--web-viewer-port",
        str(ports.web_port),
        *map(str, inputs),
    ]
    return ViewerProcess(args, wait_ports=(ports.grpc_port, ports.web_port), log_path=log_path)


def start_native_viewer(
    inputs: Sequence[str | Path] = (), *, port: int = 0, expect_data: bool = False
) -> ViewerProcess:
    """The native viewer window (it needs a display), optionally on files.

    The native viewer also runs a gRPC server, by default on 0.0.0.0:9876: we bind it to 127.0.0.1 on
    ``port`` (0: a free one) and return once it listens and has survived NATIVE_SETTLE_S (so a live
    recording can connect; ``expect_data`` fades the welcome screen in for it).
    """
    port = port or free_loopback_port()
    args = [
        "--bind",
        LOOPBACK,
        "--port",
        str(port),
        *(["--expect-data-soon"] if expect_data else []),
        *map(str, inputs),
    ]
    hint = "no display? DISPLAY/WAYLAND_DISPLAY must be set; or use the web viewer"
    try:
        viewer = ViewerProcess(args, wait_ports=(port,))
    except ViewerError as exc:
        raise ViewerError(f"{exc} ({hint})") from exc
    # The viewer listens before it opens its window, and without a display dies just after (~10 ms
    # here): give it NATIVE_SETTLE_S to fail before anything is sent to it.
    code = viewer.wait(NATIVE_SETTLE_S)
    if code not in (None, 0):
        raise ViewerError(f"the rerun viewer exited with code {code} ({hint})")
    viewer.grpc_port = port
    return viewer
