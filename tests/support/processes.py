"""Child processes the tests start: never left behind, whatever the test did."""

from __future__ import annotations

import subprocess


def reap(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Kill ``proc`` if it still runs and wait for it (a test's ``finally``)."""
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=timeout_s)
