"""A supervised flight stack does not outlive a simulator that is killed outright."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time


def test_embedded_autopilot_exits_when_the_simulator_is_killed(tmp_path):
    # A stand-in simulator process that starts the real autopilot child and then waits to be killed.
    script = textwrap.dedent(f"""
        import logging, time
        from pathlib import Path
        from atdm_sitl.autopilot.process import EmbeddedAutopilotProcess
        p = EmbeddedAutopilotProcess(47, Path({str(tmp_path)!r}) / "ap.log")
        p.start(logging.getLogger("t"))
        print(p._proc.pid, flush=True)
        time.sleep(120)
    """)
    sim = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    child_pid = int(sim.stdout.readline())
    os.kill(child_pid, 0)  # alive
    sim.send_signal(signal.SIGKILL)
    sim.wait(timeout=10)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            os.kill(child_pid, 0)
        except ProcessLookupError:
            return
        # reap it if it became our zombie (it is not our child; init reaps it)
        time.sleep(0.2)
    raise AssertionError(f"autopilot {child_pid} outlived its killed simulator")
