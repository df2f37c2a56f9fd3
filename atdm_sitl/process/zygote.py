"""A template process that forks children already warm: its imports done, its compiled code loaded.

A fresh interpreter for every flight stack a campaign worker starts pays the same start-up each
time (the interpreter, the imports, numba loading its cached kernels: most of a second). A
:class:`Zygote` pays it once: it imports ``preload`` and runs each ``warm_up`` function, then, on
each :meth:`Zygote.spawn`, forks a child that calls a ``module:function`` with its arguments. The
child is supervised as any other (:mod:`atdm_sitl.process.supervisor`): its own session (so
signalling its process group reaches it and what it spawned), stdin closed, stdout and stderr in
its console log, dying with the zygote (``PR_SET_PDEATHSIG``). The zygote ends when its owner
closes the control socket, or dies: the kernel closes it then. (The socket, not a parent-death
signal, because that signal follows the thread that started the zygote, and a campaign's case
thread that happens to start it ends with its case.)

The zygote is the children's parent, so it reaps them and reports each exit over a pipe of the
child's own, whose read end the owner holds (:class:`ForkedChild`): the same ``pid``/``poll``/``wait``
as :class:`subprocess.Popen`, exit codes included (``-N``: killed by signal N). Children share
nothing with each other or with later ones but what the zygote had loaded before they were forked;
each runs in its owner's working directory at the request, with the environment the owner had when
it started the zygote.

Requests and replies are JSON over a ``SOCK_SEQPACKET`` Unix socket pair, the status pipe's write
end passed along (``SCM_RIGHTS``).
"""

from __future__ import annotations

import importlib
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from atdm_sitl.errors import AtdmError
from atdm_sitl.process.supervisor import die_with_parent, stop_process_group

#: A child's exit code on its status pipe: a native int, as ``waitstatus_to_exitcode`` gives it.
_STATUS = struct.Struct("i")
#: The largest request or reply (a command line and two paths).
_MAX_MESSAGE = 1 << 16


class ZygoteError(AtdmError):
    """The template process could not start, warm up or fork a child."""


def _resolve(target: str) -> Callable:
    module, _, name = target.partition(":")
    if not module or not name:
        raise ValueError(f"a target is 'module:function', got {target!r}")
    return getattr(importlib.import_module(module), name)


def _receive(sock: socket.socket, deadline_s: float, what: str) -> dict:
    """One JSON message from ``sock`` within ``deadline_s`` (ZygoteError if none or the peer closed)."""
    ready, _, _ = select.select([sock], [], [], max(0.0, deadline_s))
    if not ready:
        raise ZygoteError(f"the zygote did not answer {what} within {deadline_s:g} s")
    data = sock.recv(_MAX_MESSAGE)
    if not data:
        raise ZygoteError(f"the zygote exited before {what}")
    reply = json.loads(data)
    if "error" in reply:
        raise ZygoteError(f"the zygote failed {what}: {reply['error']}")
    return reply


class ForkedChild:
    """A child forked by a :class:`Zygote`, seen from its owner like a :class:`subprocess.Popen`."""

    def __init__(self, pid: int, status_fd: int) -> None:
        self.pid = pid
        self.returncode: int | None = None
        self._status_fd: int | None = status_fd

    def _collect(self) -> None:
        fd, self._status_fd = self._status_fd, None
        assert fd is not None
        try:
            data = os.read(fd, _STATUS.size)
        finally:
            os.close(fd)
        # No status: the zygote died before the child, which its parent-death signal then ended.
        self.returncode = _STATUS.unpack(data)[0] if len(data) == _STATUS.size else -signal.SIGTERM

    def poll(self) -> int | None:
        """The exit code once the child has exited (and the zygote reaped it), else None."""
        if self.returncode is None and self._status_fd is not None:
            ready, _, _ = select.select([self._status_fd], [], [], 0.0)
            if ready:
                self._collect()
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait up to ``timeout`` seconds for the exit (``subprocess.TimeoutExpired`` past it)."""
        if self.returncode is None and self._status_fd is not None:
            ready, _, _ = select.select([self._status_fd], [], [], timeout)
            if not ready:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            self._collect()
        assert self.returncode is not None
        return self.returncode


class Zygote:
    """The template process (module docstring). ``preload``: modules it imports; ``warm_up``:
    ``module:function``s it calls once, without arguments, before it forks anything (for instance
    one that builds what the children build, so that numba has loaded their kernels).

    Started by :meth:`start` (or entering it), stopped by :meth:`close`; children still running
    then get SIGTERM from the kernel as the zygote exits."""

    def __init__(self, preload: Sequence[str] = (), warm_up: Sequence[str] = (), *, ready_timeout_s: float = 120.0):
        self.preload = tuple(preload)
        self.warm_up = tuple(warm_up)
        self.ready_timeout_s = ready_timeout_s
        self._proc: subprocess.Popen[bytes] | None = None
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()  # one request and its reply at a time on the control socket

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self) -> Zygote:
        """Start the template process and wait (``ready_timeout_s``) until it has warmed up."""
        if self._proc is not None:
            raise ZygoteError(f"the zygote was already started (pid {self._proc.pid})")
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        config = json.dumps({"preload": self.preload, "warm_up": self.warm_up})
        try:
            self._proc = subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    "from atdm_sitl.process.zygote import serve; serve()",
                    str(theirs.fileno()),
                    config,
                ],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,  # what the warm-up prints; its errors go to our stderr
                start_new_session=True,
            )
        except BaseException:
            ours.close()
            raise
        finally:
            theirs.close()
        self._sock = ours
        try:
            _receive(ours, self.ready_timeout_s, "its warm-up")
        except BaseException:
            self.close()
            raise
        return self

    def spawn(self, target: str, args: Sequence[str], console_log: Path, *, cwd: Path | None = None) -> ForkedChild:
        """Fork a child that runs ``target(list(args))`` (``module:function``; its return value or
        ``SystemExit`` is the exit code) in ``cwd`` (default: ours), its console in ``console_log``."""
        if self._sock is None or not self.running:
            raise ZygoteError("the zygote is not running")
        console_log = Path(console_log).absolute()
        console_log.parent.mkdir(parents=True, exist_ok=True)
        request = {
            "target": target,
            "args": [str(a) for a in args],
            "console_log": str(console_log),
            "cwd": str(Path(cwd).absolute() if cwd is not None else Path.cwd()),
        }
        status_r, status_w = os.pipe()
        try:
            with self._lock:
                try:
                    socket.send_fds(self._sock, [json.dumps(request).encode()], [status_w])
                finally:
                    os.close(status_w)
                reply = _receive(self._sock, 10.0, "a fork request")
        except BaseException:
            os.close(status_r)
            raise
        return ForkedChild(int(reply["pid"]), status_r)

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the template process (closing its control socket ends it); idempotent."""
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()
        proc, self._proc = self._proc, None
        if proc is None:
            return
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            stop_process_group(proc, "the zygote", timeout_s)

    def __enter__(self) -> Zygote:
        return self.start() if self._proc is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---- the template process ------------------------------------------------------------------------


def _exit_code(exc: SystemExit) -> int:
    """What the interpreter makes of ``SystemExit(code)``: None 0, an int itself, anything else
    printed to stderr and 1."""
    if exc.code is None:
        return 0
    if isinstance(exc.code, int):
        return exc.code
    print(exc.code, file=sys.stderr)
    return 1


def _run_child(request: dict, started_fd: int, close_fds: Sequence[int]) -> None:
    """In the forked child: become a supervised child (``started_fd`` closed once it leads its own
    session), run the target, exit. Never returns."""
    code = 1
    try:
        os.setsid()
        die_with_parent()
        os.close(started_fd)
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # the child's clean stop: KeyboardInterrupt
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        for fd in close_fds:
            os.close(fd)
        os.chdir(request["cwd"])
        out = os.open(request["console_log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(out, 1)
        os.dup2(out, 2)
        os.close(null)
        os.close(out)
        sys.argv = [request["target"], *request["args"]]
        result = _resolve(request["target"])(list(request["args"]))
        code = result if isinstance(result, int) else 0
    except SystemExit as exc:
        code = _exit_code(exc)
    except KeyboardInterrupt:
        # As an interpreter ends on an uncaught KeyboardInterrupt: killed by SIGINT.
        sys.stdout.flush()
        sys.stderr.flush()
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)
    except BaseException:
        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)  # no interpreter shutdown: what the zygote had loaded is not ours to finalize


def _reap(statuses: dict[int, int]) -> None:
    """Report every exited child on its status pipe."""
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        fd = statuses.pop(pid, None)
        if fd is not None:
            try:
                os.write(fd, _STATUS.pack(os.waitstatus_to_exitcode(status)))
            except OSError:  # the owner no longer listens
                pass
            os.close(fd)


def serve() -> None:
    """The template process's main (``Zygote.start`` runs it): warm up, then fork on request until
    the owner closes the control socket."""
    sock = socket.socket(fileno=int(sys.argv[1]))
    config = json.loads(sys.argv[2])
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # stopped by its owner, not by a terminal's Ctrl-C
    try:
        for module in config["preload"]:
            importlib.import_module(module)
        for target in config["warm_up"]:
            _resolve(target)()
    except BaseException as exc:
        sock.send(json.dumps({"error": f"{type(exc).__name__}: {exc}"}).encode())
        os._exit(1)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # only to wake the select below
    statuses: dict[int, int] = {}
    sys.stdout.flush()
    sys.stderr.flush()
    sock.send(json.dumps({"ready": time.monotonic()}).encode())
    while True:
        readable, _, _ = select.select([sock.fileno(), wake_r], [], [])
        if wake_r in readable:
            try:
                while os.read(wake_r, 512):
                    pass
            except BlockingIOError:  # drained
                pass
            _reap(statuses)
        if sock.fileno() not in readable:
            continue
        data, fds, _, _ = socket.recv_fds(sock, _MAX_MESSAGE, 1)
        if not data:
            break
        if len(fds) != 1:
            for fd in fds:
                os.close(fd)
            sock.send(json.dumps({"error": "a fork request carries its status pipe"}).encode())
            continue
        status_w = fds[0]
        # The child closes its end once it leads its own session: only then may the owner signal its group.
        started_r, started_w = os.pipe()
        pid = os.fork()
        if pid == 0:
            os.close(started_r)
            _run_child(json.loads(data), started_w, (sock.fileno(), wake_r, wake_w, *statuses.values(), status_w))
        os.close(started_w)
        os.read(started_r, 1)  # b"" at the close (or at the child's end, should it fail first)
        os.close(started_r)
        statuses[pid] = status_w
        sock.send(json.dumps({"pid": pid}).encode())
    os._exit(0)
