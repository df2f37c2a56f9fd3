"""What a run reports: ``DIR/summary.json`` (machine-readable) next to ``DIR/run.log``."""

from __future__ import annotations

import json
import signal
from dataclasses import asdict, dataclass, field
from pathlib import Path

from atdm_sitl.sim.lockstep import LinkCounters


@dataclass(frozen=True, slots=True)
class RunSummary:
    """One HIL session. Times in seconds; ``real_time_factor`` = sim time / wall time."""

    autopilot: str
    instance: int
    port: int
    speed: float | None  # None = as fast as lockstep allows
    requested_duration_s: float | None  # None = no end was set
    ended_by: str  # "duration" | "done" (the caller's stop_when) | "interrupted" | "no_peer" | "autopilot_exited"
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    ticks: int
    free_run_ticks: int
    lockstep_ticks: int
    lockstep_timeouts: int
    connections: int
    reconnects: int
    disconnects: int
    peers_lost: int
    ground_truth_interval_us: int
    messages_in: dict[str, int]
    messages_out: dict[str, int]
    bad_crc: int
    bad_bytes: int
    autopilot_exit_code: int | None  # Popen's: negative = killed by that signal
    log_file: str
    #: The flight stack's ULog in the run directory ("flight.ulg", "px4.ulg"), None when there is none.
    flight_log: str | None = None
    #: The arm's topics the session logged itself ("arm.ulg") for a flight stack that does not log
    #: them (every one but the embedded autopilot); None when there is none.
    arm_log: str | None = None
    #: CRC-valid messages of ids the dialect does not know (one count whatever the ids).
    unknown_messages: int = 0
    #: The signal that ended the flight stack ("SIGKILL"), None when it exited (or never ran).
    autopilot_signal: str | None = None
    #: The flight stack ended on its own, by a signal or a non-zero exit, before the session stopped it.
    autopilot_crashed: bool = False
    #: Faults of the session by kind (atdm_sitl.sim.faults.FAULT_KINDS), zeros included.
    faults: dict[str, int] = field(default_factory=dict)

    @classmethod
    def from_counters(
        cls,
        counters: LinkCounters,
        *,
        autopilot: str,
        instance: int,
        port: int,
        speed: float | None,
        requested_duration_s: float | None,
        ended_by: str,
        sim_time_s: float,
        wall_time_s: float,
        autopilot_exit_code: int | None,
        log_file: Path,
        flight_log: str | None = None,
        arm_log: str | None = None,
        autopilot_crashed: bool = False,
        faults: dict[str, int] | None = None,
    ) -> RunSummary:
        return cls(
            autopilot=autopilot,
            instance=instance,
            port=port,
            speed=speed,
            requested_duration_s=requested_duration_s,
            ended_by=ended_by,
            sim_time_s=sim_time_s,
            wall_time_s=wall_time_s,
            real_time_factor=sim_time_s / wall_time_s if wall_time_s > 0 else 0.0,
            ticks=counters.ticks,
            free_run_ticks=counters.free_run_ticks,
            lockstep_ticks=counters.lockstep_ticks,
            lockstep_timeouts=counters.lockstep_timeouts,
            connections=counters.connections,
            reconnects=counters.reconnects,
            disconnects=counters.disconnects,
            peers_lost=counters.peers_lost,
            ground_truth_interval_us=counters.ground_truth_interval_us,
            messages_in=dict(sorted(counters.messages_in.items())),
            messages_out=dict(sorted(counters.messages_out.items())),
            bad_crc=counters.bad_crc,
            bad_bytes=counters.bad_bytes,
            autopilot_exit_code=autopilot_exit_code,
            log_file=str(log_file),
            flight_log=flight_log,
            arm_log=arm_log,
            unknown_messages=counters.unknown_messages,
            autopilot_signal=signal_name(autopilot_exit_code),
            autopilot_crashed=autopilot_crashed,
            faults=dict(faults or {}),
        )

    def write(self, path: Path) -> None:
        path.write_text(json.dumps(asdict(self), indent=2) + "\n", encoding="utf-8")


def signal_name(exit_code: int | None) -> str | None:
    """The name of the signal of Popen's negative exit code ("SIGKILL" for -9); None for an exit
    code (>= 0) or no code."""
    if exit_code is None or exit_code >= 0:
        return None
    try:
        return signal.Signals(-exit_code).name
    except ValueError:
        return f"signal {-exit_code}"


def read_summary(path: Path) -> RunSummary:
    return RunSummary(**json.loads(path.read_text(encoding="utf-8")))
