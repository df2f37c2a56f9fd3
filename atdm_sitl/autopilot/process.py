"""The embedded autopilot as a separate process, for the simulation session (``atdm-sitl run``).

Implements the session's flight-stack contract (``name``, ``start(log)``, ``poll()``, ``stop(timeout_s,
log)``, see :class:`atdm_sitl.sim.flight_stacks.Autopilot`): it starts ``atdm-sitl autopilot --instance
N`` with the same Python interpreter (so the same installed package), which then connects to the HIL
server exactly as PX4 would. :meth:`EmbeddedAutopilotProcess.command` is the one place its command line
is built. The child is supervised like PX4 (:mod:`atdm_sitl.process.supervisor`: its own session,
stopped in order SIGINT (its clean shutdown: the CLI catches KeyboardInterrupt), SIGTERM, SIGKILL, each
with a deadline, and dying with us). Its console goes to ``console_log``.

A process that starts many of them (a campaign worker, one per case) forks each from a template
process instead (``zygote``, :func:`autopilot_zygote`), which has imported the flight stack and loaded
its compiled kernels once (:func:`warm_up`): the same command line, run by the same CLI, without
an interpreter's start-up per child.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

from atdm_sitl.autopilot.flight_script import FlightScript
from atdm_sitl.process.supervisor import SupervisedChild
from atdm_sitl.process.zygote import Zygote

#: What the child runs: the CLI's entry point, given :meth:`EmbeddedAutopilotProcess.cli_args`.
CLI_ENTRY = "atdm_sitl.cli:main"


def warm_up() -> None:
    """What a zygote of embedded autopilots runs once before it forks any: the flight stack built
    against the packaged vehicle (and let go), so that its modules are imported and numba has loaded
    its compiled kernels for every child. Binds nothing but two UDP sockets on ephemeral ports,
    closed again."""
    from atdm_sitl.autopilot.app import AutopilotApp
    from atdm_sitl.vehicle.loader import load_vehicle

    AutopilotApp(load_vehicle(None)).link.close()


def autopilot_zygote() -> Zygote:
    """A template process for :class:`EmbeddedAutopilotProcess` (not started: enter it or call ``start``)."""
    return Zygote(preload=("atdm_sitl.cli", "atdm_sitl.cli.autopilot"), warm_up=(f"{__name__}:warm_up",))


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
        zygote: Zygote | None = None,
    ) -> None:
        """``zygote``: fork the child from this (running) template process instead of starting a
        fresh interpreter."""
        self.instance = instance
        self.flight_script = flight_script
        self.zygote = zygote
        self.tlog_path = tlog_path
        self.busy_wait_s = busy_wait_s
        self.console_log = Path(console_log)
        self.ulog_path = self.console_log.parent / "flight.ulg"
        self.vehicle_path = vehicle_path
        super().__init__("the embedded autopilot")

    def command(self) -> list[str]:
        """The command line of a fresh interpreter running it."""
        module, function = CLI_ENTRY.split(":")
        return [sys.executable, "-c", f"from {module} import {function}; {function}()", *self.cli_args()]

    def cli_args(self) -> list[str]:
        """Its ``atdm-sitl`` arguments."""
        cmd: list[str] = []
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
        if self.zygote is not None:
            args = self.cli_args()
            log.info(
                "forking the embedded autopilot from its template process (pid %s): atdm-sitl %s (console %s)",
                self.zygote.pid,
                " ".join(args),
                self.console_log,
            )
            self._process.start_forked(self.zygote, CLI_ENTRY, args, self.console_log)
            return
        cmd = self.command()
        log.info("starting the embedded autopilot: %s (console %s)", " ".join(cmd), self.console_log)
        self._process.start(cmd, self.console_log)

    def flight_log(self) -> Path | None:
        """The ULog it wrote (``--ulog``), once it exists."""
        return self.ulog_path if self.ulog_path.is_file() else None
