"""The flight stacks a session can fly against, and how the session pins the one it started.

Every entry of :data:`AUTOPILOTS` speaks the same contract (:class:`Autopilot`) and reaches the plant
the same way, as a TCP client of the HIL server on 127.0.0.1:4560+instance:

- ``embedded``: our own flight stack (:mod:`atdm_sitl.autopilot`), started as a separate process
  that connects like PX4 does; MAVSDK reaches it on UDP 14540+N. The default.
- ``external``: start nothing; wait for any flight stack (a PX4 started by hand, a test peer).
- ``px4``: start the given PX4 SITL binary with the ATDM airframe (:mod:`atdm_sitl.sim.px4_process`).

A new flight stack is one more factory in the registry.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Protocol

from atdm_sitl.errors import UsageError
from atdm_sitl.sim import affinity
from atdm_sitl.sim.options import RunOptions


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


def _px4(options: RunOptions, placement: affinity.LockstepPlacement) -> Autopilot:
    from atdm_sitl.sim.px4_process import Px4Process

    if options.px4_bin is None:
        raise UsageError("--autopilot px4 needs --px4-bin PATH (build/px4_sitl_default/bin/px4)")
    if options.tlog is not None:
        raise UsageError(TLOG_NEEDS_EMBEDDED)
    return Px4Process(options.px4_bin, options.instance, options.out_dir / "px4")


def _external(options: RunOptions, placement: affinity.LockstepPlacement) -> Autopilot:
    if options.tlog is not None:
        raise UsageError(TLOG_NEEDS_EMBEDDED)
    return ExternalAutopilot()


def _embedded(options: RunOptions, placement: affinity.LockstepPlacement) -> Autopilot:
    from atdm_sitl.autopilot.process import EmbeddedAutopilotProcess

    # It polls for HIL_SENSOR exactly when the plant polls for its replies (spread placement).
    return EmbeddedAutopilotProcess(
        options.instance,
        options.out_dir / "autopilot.log",
        vehicle_path=options.vehicle_path,
        busy_wait_s=placement.busy_wait_s,
        tlog_path=options.tlog,
    )


#: name -> factory. Immutable at run time.
AUTOPILOTS: Mapping[str, Callable[[RunOptions, affinity.LockstepPlacement], Autopilot]] = MappingProxyType(
    {
        "embedded": _embedded,
        "external": _external,
        "px4": _px4,
    }
)
DEFAULT_AUTOPILOT = "embedded"


def make_autopilot(options: RunOptions, placement: affinity.LockstepPlacement) -> Autopilot:
    try:
        factory = AUTOPILOTS[options.autopilot]
    except KeyError:
        raise UsageError(f"unknown autopilot {options.autopilot!r}; choose one of {', '.join(AUTOPILOTS)}") from None
    return factory(options, placement)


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
