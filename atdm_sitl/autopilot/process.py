"""The embedded autopilot as a separate process, for the simulation session (``atdm-sitl run``).

Implements the session's flight-stack contract (``name``, ``start(log)``, ``poll()``, ``stop(timeout_s,
log)``, see :class:`atdm_sitl.sim.flight_stacks.Autopilot`): it starts ``atdm-sitl autopilot --instance
N`` with the same Python interpreter (so the same installed package), which then connects to the HIL
server exactly as PX4 would. :meth:`EmbeddedAutopilotProcess.command` is the one place its command line
is built. The child is supervised like PX4 (:mod:`atdm_sitl.process.supervisor`: its own session,
stopped in order SIGINT (its clean shutdown: the CLI catches KeyboardInterrupt), SIGTERM, SIGKILL, each
with a deadline, and dying with us). Its console goes to ``console_log``.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from atdm_sitl.autopilot.flight_script import FlightScript
from atdm_sitl.process.supervisor import SupervisedChild


class EmbeddedAutopilotProcess(SupervisedChild):
    name = "embedded"

    def __init__(
        self,
        instance: int,
        console_log: Path,
        *,
        vehicle_path: Path | None = None,
        busy_wait_s: float = 0.0,
        tlog_path: Path | None = None,
        flight_script: FlightScript | None = None,
    ) -> None:
        self.instance = instance
        self.flight_script = flight_script
        self.tlog_path = tlog_path
        self.busy_wait_s = busy_wait_s
        self.console_log = Path(console_log)
        self.ulog_path = self.console_log.parent / "flight.ulg"
        self.vehicle_path = vehicle_path
        super().__init__("the embedded autopilot")

    def command(self) -> list[str]:
        cmd = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]
        if self.vehicle_path is not None:
            cmd += ["--vehicle", str(self.vehicle_path)]
        cmd += ["autopilot", "--instance", str(self.instance), "--verbose"]
        cmd += ["--ulog", str(self.ulog_path)]  # the session's flight log
        if self.tlog_path is not None:
            cmd += ["--tlog", str(self.tlog_path)]  # the ground link's telemetry log
        if self.flight_script is not None:
            cmd += self.flight_script.cli_args()  # the scripted take-off (flight_script.py)
        if self.busy_wait_s > 0:
            cmd += ["--busy-wait-us", str(round(self.busy_wait_s * 1e6))]
        return cmd

    def start(self, log: logging.Logger) -> None:
        cmd = self.command()
        log.info("starting the embedded autopilot: %s (console %s)", " ".join(cmd), self.console_log)
        self._process.start(cmd, self.console_log)

    def flight_log(self) -> Path | None:
        """The ULog it wrote (``--ulog``), once it exists."""
        return self.ulog_path if self.ulog_path.is_file() else None
