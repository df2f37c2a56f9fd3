"""The embedded autopilot as a separate process, for the session runner (``atdm-sitl run``).

Implements the runner's ``Autopilot`` contract (``name``, ``start(log)``, ``poll()``, ``stop(timeout_s,
log)``, see :mod:`atdm_sitl.sim.runner`): it starts ``atdm-sitl autopilot --instance N`` with the same
Python interpreter (so the same installed package), which then connects to the HIL server exactly as
PX4 would. The child runs in its own session and is stopped in order: SIGINT (its clean shutdown:
the CLI catches KeyboardInterrupt), SIGTERM, SIGKILL, each with a deadline. Its console goes to
``console_log``.
"""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

from atdm_sitl.sim.child import die_with_parent, stop_process_group


class EmbeddedAutopilotProcess:
    name = "embedded"

    def __init__(
        self, instance: int, console_log: Path, *, vehicle_path: Path | None = None, busy_wait_s: float = 0.0
    ) -> None:
        self.instance = instance
        self.busy_wait_s = busy_wait_s
        self.console_log = Path(console_log)
        self.vehicle_path = vehicle_path
        self._proc: subprocess.Popen[bytes] | None = None

    def command(self) -> list[str]:
        cmd = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]
        if self.vehicle_path is not None:
            cmd += ["--vehicle", str(self.vehicle_path)]
        cmd += ["autopilot", "--instance", str(self.instance), "--verbose"]
        cmd += ["--ulog", str(self.console_log.parent / "flight.ulg")]  # the session's flight log
        if self.busy_wait_s > 0:
            cmd += ["--busy-wait-us", str(round(self.busy_wait_s * 1e6))]
        return cmd

    def start(self, log: logging.Logger) -> None:
        self.console_log.parent.mkdir(parents=True, exist_ok=True)
        cmd = self.command()
        log.info("starting the embedded autopilot: %s (console %s)", " ".join(cmd), self.console_log)
        with open(self.console_log, "wb") as out:
            self._proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=die_with_parent,
            )

    @property
    def pid(self) -> int | None:
        """The child's pid (its main thread runs the HIL loop), or None before start."""
        return None if self._proc is None else self._proc.pid

    def poll(self) -> int | None:
        return None if self._proc is None else self._proc.poll()

    def stop(self, timeout_s: float = 10.0, log: logging.Logger | None = None) -> int | None:
        proc = self._proc
        if proc is None:
            return None
        return stop_process_group(proc, "the embedded autopilot", timeout_s, log)
