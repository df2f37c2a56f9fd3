"""The flight stacks a session can fly against, and how the session pins the one it started.

Every entry of :data:`AUTOPILOTS` speaks the same contract (:class:`Autopilot`) and reaches the plant
the same way, as a TCP client of the HIL server on 127.0.0.1:4560+instance:

- ``embedded``: our own flight stack (:mod:`atdm_sitl.autopilot`), started as a separate process
  that connects like PX4 does; MAVSDK reaches it on UDP 14540+N. The default.
- ``external``: start nothing; wait for any flight stack (a PX4 started by hand, a test peer).
- ``px4``: start the given PX4 SITL binary with the ATDM airframe (:mod:`atdm_sitl.sim.px4_process`).

A new flight stack is one more factory in the registry, given the run's options, the lockstep
placement and the session's template process (a :class:`~atdm_sitl.process.zygote.Zygote` the
embedded autopilot is forked from in a process that runs many sessions; None: a fresh
interpreter). One that writes a flight log names it with
a ``flight_log() -> Path | None`` method (read after it has stopped).
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Protocol

from atdm_sitl.errors import UsageError
from atdm_sitl.sim import affinity
from atdm_sitl.sim.options import RunOptions

if TYPE_CHECKING:
    from atdm_sitl.process.zygote import Zygote


class Autopilot(Protocol):
    """A flight stack the session starts before the loop and stops after it."""

    name: str

    def start(self, log: logging.Logger) -> None: ...
    def poll(self) -> int | None: ...  # exit code once it has exited
    def stop(self, timeout_s: float = 10.0, log: logging.Logger | None = None) -> int | None: ...


class ExternalAutopilot:
    """Nothing to start: any flight stack may connect to the HIL port."""

    name = "external"

    def start(self, log: logging.Logger) -> None:
        log.info("autopilot 'external': start your flight stack; it must connect to the HIL port")

    def poll(self) -> int | None:
        return None

    def stop(self, timeout_s: float = 10.0, log: logging.Logger | None = None) -> int | None:
        return None


#: Why ``--tlog`` is refused with another flight stack: the ground link it records is the embedded one's.
TLOG_NEEDS_EMBEDDED = (
    "--tlog records the embedded autopilot's ground link; other flight stacks serve their own MAVLink: "
    "use QGroundControl's telemetry logging instead (Application Settings > MAVLink > Save log after each flight)"
)
#: Why a scripted take-off is refused with another flight stack.
SCRIPT_NEEDS_EMBEDDED = (
    "a scripted take-off (flight_script) is the embedded autopilot's; other flight stacks take off on a "
    "ground station's commands"
)


def _only_embedded(options: RunOptions) -> None:
    if options.tlog is not None:
        raise UsageError(TLOG_NEEDS_EMBEDDED)
    if options.flight_script is not None:
        raise UsageError(SCRIPT_NEEDS_EMBEDDED)


def _px4(options: RunOptions, placement: affinity.LockstepPlacement, zygote: Zygote | None) -> Autopilot:
    from atdm_sitl.sim.px4_process import Px4Process

    if options.px4_bin is None:
        raise UsageError("--autopilot px4 needs --px4-bin PATH (build/px4_sitl_default/bin/px4)")
    _only_embedded(options)
    return Px4Process(options.px4_bin, options.instance, options.out_dir / "px4")


def _external(options: RunOptions, placement: affinity.LockstepPlacement, zygote: Zygote | None) -> Autopilot:
    _only_embedded(options)
    return ExternalAutopilot()


def _embedded(options: RunOptions, placement: affinity.LockstepPlacement, zygote: Zygote | None) -> Autopilot:
    from atdm_sitl.autopilot.process import EmbeddedAutopilotProcess

    # It polls for HIL_SENSOR exactly when the plant polls for its replies (spread placement).
    return EmbeddedAutopilotProcess(
        options.instance,
        options.out_dir / "autopilot.log",
        vehicle_path=options.vehicle_path,
        busy_wait_s=placement.busy_wait_s,
        tlog_path=options.tlog,
        flight_script=options.flight_script,
        zygote=zygote,
    )


#: name -> factory. Immutable at run time.
AUTOPILOTS: Mapping[str, Callable[[RunOptions, affinity.LockstepPlacement, Zygote | None], Autopilot]] = (
    MappingProxyType(
        {
            "embedded": _embedded,
            "external": _external,
            "px4": _px4,
        }
    )
)
DEFAULT_AUTOPILOT = "embedded"


def make_autopilot(
    options: RunOptions, placement: affinity.LockstepPlacement, zygote: Zygote | None = None
) -> Autopilot:
    try:
        factory = AUTOPILOTS[options.autopilot]
    except KeyError:
        raise UsageError(f"unknown autopilot {options.autopilot!r}; choose one of {', '.join(AUTOPILOTS)}") from None
    return factory(options, placement, zygote)


def pin_flight_stack(autopilot: Autopilot, name: str, cpu: int, log: logging.Logger) -> None:
    """Put the flight stack's HIL end on ``cpu`` (called when it connects, so its helper threads,
    started before, keep every core). Ours runs its HIL loop on its main thread (tid == pid); of
    PX4 we pin every thread; an external stack we did not start cannot be pinned from here."""
    pid = getattr(autopilot, "pid", None)
    if pid is None:
        log.info("lockstep: the flight stack is not ours to pin (core %d asked for)", cpu)
        return
    if name == "embedded":
        pinned = int(affinity.pin_thread(pid, cpu))
    else:
        pinned = affinity.pin_process(pid, cpu)
    log.info("lockstep: %d thread(s) of the %s flight stack (pid %d) pinned to core %d", pinned, name, pid, cpu)


#: The MAVLink UDP ports of instance N: the API link (MAVSDK) on 14540+N, a ground station on
#: 14550+N. PX4 SITL's px4-rc.mavlink sends the API link of every instance from 10 on to 14549
#: (``[ "$px4_instance" -gt 9 ] && udp_offboard_port_remote=14549``); ours keeps 14540+N, which from
#: 10 on is instance N-10's ground-station port.
API_PORT_BASE = 14540
GCS_PORT_BASE = 14550
SHARED_PORT_INSTANCE = 10
PX4_SHARED_API_PORT = 14549


def check_instance(autopilot: str, instance: int) -> None:
    """UsageError for an instance whose MAVLink ports ``autopilot`` cannot give it."""
    if autopilot == "px4" and instance >= SHARED_PORT_INSTANCE:
        raise UsageError(
            f"--autopilot px4 --instance {instance}: PX4 SITL gives every instance from "
            f"{SHARED_PORT_INSTANCE} on the same MAVLink API port ({PX4_SHARED_API_PORT}), "
            f"so no ground station could tell them apart; use an instance below {SHARED_PORT_INSTANCE}"
        )


def shared_port_warning(autopilot: str, instance: int) -> str | None:
    """What to tell the user when the embedded autopilot's API port is another instance's GCS port."""
    if autopilot != "embedded" or instance < SHARED_PORT_INSTANCE:
        return None
    other = instance - SHARED_PORT_INSTANCE
    return (
        f"instance {instance}: the embedded autopilot's MAVLink API port {API_PORT_BASE + instance} is "
        f"instance {other}'s ground-station port ({GCS_PORT_BASE} + {other}); do not run QGroundControl "
        f"against instance {other} at the same time"
    )


def collect_flight_log(autopilot: Autopilot, out_dir: Path, log: logging.Logger) -> str | None:
    """The stopped flight stack's log as a name in ``out_dir``: where it wrote it, or a copy named
    ``<autopilot>.ulg`` (``px4.ulg``) when it wrote it elsewhere; None when there is none."""
    find = getattr(autopilot, "flight_log", None)
    source = find() if find is not None else None
    if source is None:
        return None
    source = Path(source)
    if source.parent.resolve() == Path(out_dir).resolve():
        return source.name
    target = Path(out_dir) / f"{autopilot.name}.ulg"
    try:
        shutil.copyfile(source, target)
    except OSError as exc:
        log.warning("could not copy the flight log %s to %s: %s", source, target, exc)
        return None
    log.info("flight log: %s (from %s)", target, source)
    return target.name
