"""Supervised child processes (:mod:`atdm_sitl.process.supervisor`): a flight stack does not outlive a
simulator that is killed outright, and stopping one escalates within its deadline."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import textwrap
import time

from atdm_sitl.process.supervisor import SupervisedProcess


def test_embedded_autopilot_exits_when_the_simulator_is_killed(tmp_path):
    # A stand-in simulator process that starts the real autopilot child and then waits to be killed.
    script = textwrap.dedent(f"""
        import logging, time
        from pathlib import Path
        from atdm_sitl.autopilot.process import EmbeddedAutopilotProcess
        p = EmbeddedAutopilotProcess(47, Path({str(tmp_path)!r}) / "ap.log")
        p.start(logging.getLogger("t"))
        print(p.pid, flush=True)
        time.sleep(120)
    """)
    sim = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    child_pid = int(sim.stdout.readline())
    os.kill(child_pid, 0)  # alive
    sim.send_signal(signal.SIGKILL)
    sim.wait(timeout=10)
    sim.stdout.close()
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        try:
            os.kill(child_pid, 0)
        except ProcessLookupError:
            return
        # reap it if it became our zombie (it is not our child; init reaps it)
        time.sleep(0.2)
    raise AssertionError(f"autopilot {child_pid} outlived its killed simulator")


def _python_child(tmp_path, body: str) -> SupervisedProcess:
    proc = SupervisedProcess("the test child")
    proc.start([sys.executable, "-c", textwrap.dedent(body)], tmp_path / "console.log")
    deadline = time.monotonic() + 15
    while "ready" not in (tmp_path / "console.log").read_text():  # its signal handlers are in place
        assert time.monotonic() < deadline, (tmp_path / "console.log").read_text()
        assert proc.poll() is None, (tmp_path / "console.log").read_text()
        time.sleep(0.02)
    return proc


def test_a_child_that_shuts_down_on_sigint_is_stopped_cleanly(tmp_path, caplog):
    proc = _python_child(
        tmp_path,
        """
        import time
        print("ready", flush=True)
        try:
            time.sleep(60)
        except KeyboardInterrupt:
            print("clean shutdown", flush=True)
        """,
    )
    with caplog.at_level(logging.INFO, logger="test.supervisor"):
        code = proc.stop(10.0, logging.getLogger("test.supervisor"))
    assert code == 0
    assert "clean shutdown" in (tmp_path / "console.log").read_text()
    assert [r.getMessage() for r in caplog.records] == [f"stopping the test child (pid {proc.pid}) with SIGINT"]
    assert proc.stop(1.0) == 0  # stopping again only reports the exit code


def test_a_child_that_ignores_sigint_and_sigterm_is_killed_within_the_deadline(tmp_path, caplog):
    proc = _python_child(
        tmp_path,
        """
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("ready", flush=True)
        time.sleep(60)
        """,
    )
    t0 = time.monotonic()
    with caplog.at_level(logging.INFO, logger="test.supervisor"):
        code = proc.stop(2.0, logging.getLogger("test.supervisor"))
    wall = time.monotonic() - t0
    assert code == -signal.SIGKILL
    assert [r.getMessage().rsplit(" ", 1)[-1] for r in caplog.records] == ["SIGINT", "SIGTERM", "SIGKILL"]
    # SIGINT and SIGTERM get 60 % and 30 % of the deadline (but at least 0.5 s each), then SIGKILL.
    assert 1.2 + 0.5 <= wall < 10.0, wall
    assert proc.poll() == -signal.SIGKILL


def test_before_start_there_is_nothing_to_poll_or_stop(tmp_path):
    proc = SupervisedProcess("nothing")
    assert proc.pid is None and proc.poll() is None and proc.stop(1.0) is None
