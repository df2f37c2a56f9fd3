"""Child processes the simulator supervises (PX4, the embedded autopilot): the one way to stop them.

Each child runs in its own session (``start_new_session=True``), so signalling its process group
reaches it and whatever it spawned, and nothing else.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent() -> None:
    """``preexec_fn`` for a supervised child: the kernel sends it SIGTERM when the simulator dies.

    A child in its own session survives a simulator killed with SIGKILL (or by ``timeout``); an
    orphaned flight stack would then keep reconnecting to the next simulator on its port. Linux
    only (prctl PR_SET_PDEATHSIG); elsewhere a no-op."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


#: Escalation: SIGINT (clean shutdown), SIGTERM, SIGKILL; each gets this share of the deadline.
_ESCALATION = ((signal.SIGINT, 0.6), (signal.SIGTERM, 0.3), (signal.SIGKILL, 0.1))


def stop_process_group(
    proc: subprocess.Popen, name: str, timeout_s: float = 10.0, log: logging.Logger | None = None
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
            proc.wait(timeout=max(0.5, timeout_s * share))
        except subprocess.TimeoutExpired:
            continue
    return proc.poll()
