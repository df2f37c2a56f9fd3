"""Supervised child processes (PX4, the embedded autopilot): start, poll, stop, all with deadlines.

A supervised child runs in its own session (``start_new_session=True``), so a Ctrl-C at the terminal
reaches only us and we shut the child down in order, and so signalling its process group reaches it
and whatever it spawned, and nothing else. It also dies with us (:func:`die_with_parent`): a flight
stack orphaned by a simulator killed outright would keep reconnecting to the next simulator on its
port.

Stopping escalates SIGINT (the child's clean shutdown: PX4's, or our CLI catching
KeyboardInterrupt), then SIGTERM, then SIGKILL, each step bounded by its share of one deadline; the
child is reaped, so a stopped child leaves no zombie behind.

A child is started from a command line (a fresh process) or forked from a warm template process
(:meth:`SupervisedProcess.start_forked`, :mod:`atdm_sitl.process.zygote`); both are supervised alike.

The bottom layer of process handling: it knows commands, files and signals, and of the package only
the exception hierarchy.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from atdm_sitl.errors import AtdmError

if TYPE_CHECKING:
    from atdm_sitl.process.zygote import Zygote

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent() -> None:
    """``preexec_fn`` for a supervised child: the kernel sends it SIGTERM when its parent dies.

    A child in its own session survives a parent killed with SIGKILL (or by ``timeout``). Linux only
    (prctl PR_SET_PDEATHSIG); elsewhere a no-op."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


#: Escalation: SIGINT (clean shutdown), SIGTERM, SIGKILL; each gets this share of the deadline.
_ESCALATION = ((signal.SIGINT, 0.6), (signal.SIGTERM, 0.3), (signal.SIGKILL, 0.1))
#: The shortest wait after a signal, whatever the deadline: a process needs a moment to exit.
_MIN_WAIT_S = 0.5


class Child(Protocol):
    """What supervising a child needs of it: :class:`subprocess.Popen`, or a child forked by a
    zygote (:class:`atdm_sitl.process.zygote.ForkedChild`). ``wait`` raises ``subprocess.TimeoutExpired``."""

    @property
    def pid(self) -> int: ...
    def poll(self) -> int | None: ...
    def wait(self, timeout: float | None = None) -> int: ...


def stop_process_group(
    proc: Child, name: str, timeout_s: float = 10.0, log: logging.Logger | None = None
) -> int | None:
    """Stop ``proc``'s process group, escalating, every wait bounded; returns its exit code (None if
    it survived SIGKILL, which only a process stuck in the kernel does)."""
    for sig, share in _ESCALATION:
        if proc.poll() is not None:
            break
        if log:
            log.info("stopping %s (pid %d) with %s", name, proc.pid, sig.name)
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=max(_MIN_WAIT_S, timeout_s * share))
        except subprocess.TimeoutExpired:
            continue
    return proc.poll()


class SupervisedProcess:
    """One child process: started in its own session with its console in a file, polled, stopped.

    ``name`` is how the logs call it ("PX4", "the embedded autopilot")."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._proc: Child | None = None

    def start(
        self,
        cmd: Sequence[str],
        console_log: Path,
        *,
        cwd: Path | None = None,
        env: Mapping[str, str] | None = None,
    ) -> None:
        """Start ``cmd`` with stdin closed and stdout and stderr to ``console_log``."""
        self._check_not_started()
        console_log = Path(console_log)
        console_log.parent.mkdir(parents=True, exist_ok=True)
        with open(console_log, "wb") as out:  # the child holds its own copy of the descriptor
            self._proc = subprocess.Popen(
                list(cmd),
                cwd=cwd,
                env=None if env is None else dict(env),
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=die_with_parent,
            )

    def start_forked(self, zygote: Zygote, target: str, args: Sequence[str], console_log: Path) -> None:
        """Fork the child from ``zygote`` (already warm) to run ``target(args)``, supervised the same
        way: its own session, stdin closed, stdout and stderr to ``console_log``, dying with its parent."""
        self._check_not_started()
        self._proc = zygote.spawn(target, args, console_log)

    def _check_not_started(self) -> None:
        if self._proc is not None:
            raise AtdmError(f"{self.name} was already started (pid {self._proc.pid})")

    @property
    def pid(self) -> int | None:
        """The child's pid, or None before start."""
        return None if self._proc is None else self._proc.pid

    def poll(self) -> int | None:
        """The child's exit code once it has exited, else None (also before start)."""
        return None if self._proc is None else self._proc.poll()

    def stop(self, timeout_s: float = 10.0, log: logging.Logger | None = None) -> int | None:
        """Stop the child (escalating, bounded by ``timeout_s``); its exit code, None if never started."""
        if self._proc is None:
            return None
        return stop_process_group(self._proc, self.name, timeout_s, log)


class SupervisedChild:
    """A flight stack run as one supervised child (the embedded autopilot, PX4): its pid, poll and
    bounded stop are those of its :class:`SupervisedProcess`; subclasses say how to start it."""

    def __init__(self, name: str) -> None:
        self._process = SupervisedProcess(name)

    @property
    def pid(self) -> int | None:
        """The child's pid (its main thread runs the HIL loop), or None before start."""
        return self._process.pid

    def poll(self) -> int | None:
        """The child's exit code once it has exited, else None."""
        return self._process.poll()

    def stop(self, timeout_s: float = 10.0, log: logging.Logger | None = None) -> int | None:
        """Stop the child (SIGINT, then SIGTERM, then SIGKILL), each step bounded; its exit code."""
        return self._process.stop(timeout_s, log)
