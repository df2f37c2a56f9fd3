"""Co-locating the two ends of the lockstep on one CPU core (optional, Linux).

Why: lockstep is strictly sequential. The plant sends HIL_SENSOR and blocks until the flight stack's
HIL_ACTUATOR_CONTROLS comes back; the flight stack blocks until the next HIL_SENSOR. Only one of the
two ever computes, so putting both on one core loses no parallelism, and it removes the cross-core
wake-up of each hand-off: a Python TCP ping-pong on loopback measured ~107-127 us round trip with
the two processes on different cores of this 2-core VM and ~9.5 us with both pinned to the same
core. At 250 ticks per simulated second and a 40x real-time target (100 us of wall time per tick),
the cross-core hand-off alone would eat the budget.

What gets pinned: only the *threads* that take part in the hand-off, i.e. the simulation thread of
the plant process and the HIL thread of the flight stack. Threads that really run in parallel (the
recorder, the ground link, the CAN servers) keep the full CPU set. On Linux
``os.sched_setaffinity(tid, ...)`` acts on one thread (``tid == pid`` is a process's main thread),
and threads created later inherit the creator's mask, so pinning happens *after* the helper threads
exist (for the flight stack: when it connects to the HIL port) and the plant's mask is restored
when the loop ends, so processes started afterwards are not confined.

Policy (:func:`resolve_lockstep_cpu`): ``"none"`` never pins; an integer pins to that core; ``"auto"``
co-locates when both ends are ours (the embedded autopilot, the benchmark's echo peer) and the
machine has a core to spare (on an oversubscribed machine pinning measured slower, see there), and
does nothing for PX4 or an external flight stack, whose threading we do not control (opt in with a
core number). Where the platform has no ``sched_setaffinity``, or the process may use only one core,
there is nothing to do and every function here is a no-op that says so.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from atdm_sitl.errors import UsageError

#: Flight stacks whose HIL end is a single known thread we may pin under ``auto``.
OWN_FLIGHT_STACKS = frozenset({"embedded", "echo"})


def supported() -> bool:
    return hasattr(os, "sched_setaffinity") and hasattr(os, "sched_getaffinity")


def parse_lockstep_cpu(text: str) -> str | int:
    """``auto`` | ``none`` | a core number, as typed on the command line (bad input: UsageError)."""
    value = text.strip().lower()
    if value in ("auto", "none"):
        return value
    try:
        cpu = int(value)
    except ValueError:
        raise UsageError(f"--lockstep-cpu must be 'auto', 'none' or a CPU number, got {text!r}") from None
    if cpu < 0:
        raise UsageError(f"--lockstep-cpu must be >= 0, got {cpu}")
    return cpu


def resolve_lockstep_cpu(policy: str | int, flight_stack: str, *, load_1min: float | None = None) -> int | None:
    """The core both lockstep ends go to, or None (do not pin).

    ``auto``: the highest-numbered core this process may use (core 0 usually takes the most
    interrupts), but only for our own flight stacks, only when more than one core is available and
    only when the machine has about a core to spare (1-minute load average ``load_1min``, default
    ``os.getloadavg()``, at most ``cores - 1``). On an oversubscribed machine a pinned pair cannot
    escape to whichever core frees up first and gets less CPU than an unpinned one: measured on this
    2-core VM at load ~6, the benchmark's loop ran at 4.6x/5.8x/3.2x real time pinned against
    13.9x/8.0x/3.5x unpinned. An explicit core always pins (and must be one this process may use,
    else UsageError).
    """
    if not supported():
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if policy == "none":
        return None
    if policy == "auto":
        if flight_stack not in OWN_FLIGHT_STACKS or len(allowed) < 2:
            return None
        if load_1min is None:
            load_1min = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
        if load_1min > len(allowed) - 1:
            return None
        return allowed[-1]
    if isinstance(policy, bool) or not isinstance(policy, int):
        raise UsageError(f"lockstep cpu policy must be 'auto', 'none' or a CPU number, got {policy!r}")
    if policy not in allowed:
        raise UsageError(f"--lockstep-cpu {policy}: this process may only use CPUs {allowed}")
    return policy


@dataclass(slots=True)
class ThreadPin:
    """The calling thread pinned to one core until :meth:`restore` (or the end of a ``with``)."""

    cpu: int | None
    _previous: frozenset[int] | None = None

    def __enter__(self) -> ThreadPin:
        if self.cpu is not None and supported():
            self._previous = frozenset(os.sched_getaffinity(0))
            os.sched_setaffinity(0, {self.cpu})
        return self

    def restore(self) -> None:
        if self._previous is not None:
            os.sched_setaffinity(0, self._previous)
            self._previous = None

    def __exit__(self, *exc: object) -> None:
        self.restore()


def pin_thread(tid: int, cpu: int) -> bool:
    """Pin one thread (a process's main thread when ``tid`` is its pid). False if it is gone."""
    if not supported():
        return False
    try:
        os.sched_setaffinity(tid, {cpu})
    except (ProcessLookupError, PermissionError):
        return False
    return True


def thread_ids(pid: int) -> list[int]:
    """Every thread of process ``pid`` (Linux ``/proc/PID/task``); [] if it is gone."""
    try:
        return sorted(int(p.name) for p in Path(f"/proc/{pid}/task").iterdir())
    except (FileNotFoundError, ProcessLookupError):
        return []


def pin_process(pid: int, cpu: int) -> int:
    """Pin every current thread of ``pid`` (for a flight stack whose HIL thread we cannot name,
    e.g. PX4, when the user opts in); returns how many threads were pinned."""
    return sum(pin_thread(tid, cpu) for tid in thread_ids(pid))


def thread_cpus(tid: int = 0) -> frozenset[int]:
    """The cores thread ``tid`` (0 = the calling thread) may run on."""
    return frozenset(os.sched_getaffinity(tid)) if supported() else frozenset()
