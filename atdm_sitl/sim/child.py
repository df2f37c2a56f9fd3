"""Child processes the simulator supervises (PX4, the embedded autopilot): the one way to stop them.

Each child runs in its own session (``start_new_session=True``), so signalling its process group
reaches it and whatever it spawned, and nothing else.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess

#: Escalation: SIGINT (clean shutdown), SIGTERM, SIGKILL; each gets this share of the deadline.
_ESCALATION = ((signal.SIGINT, 0.6), (signal.SIGTERM, 0.3), (signal.SIGKILL, 0.1))


def stop_process_group(proc: subprocess.Popen, name: str, timeout_s: float = 10.0,
                       log: logging.Logger | None = None) -> int | None:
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
