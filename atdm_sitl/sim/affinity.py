"""Where the two ends of the lockstep run, and how they wait for each other (optional, Linux).

Lockstep is strictly sequential: the plant sends HIL_SENSOR and waits for the flight stack's
HIL_ACTUATOR_CONTROLS; the flight stack waits for the next HIL_SENSOR. Only one end computes at a
time, so the speed is set by the hand-off and by how warm each end's caches are. Two placements
work well (``--lockstep-cpu``); the measurements behind them are in bench/RESULTS.md ("Where the
lockstep ends run"):

- ``spread``: each end on its own core, each **polling** for the other's next message for up to
  :data:`BUSY_WAIT_S` before it sleeps. No core ever goes idle during a hand-off, so none has to be
  woken (a wake-up is dearer than a whole tick's hand-off), and each end keeps its own caches. The
  fastest, for the echo loop and the full SITL alike (the autopilot's reply-first order overlaps its
  work with the plant's only when spread). It occupies both cores while the simulation runs flat out.
- ``pair``: both ends on one core, both sleeping while the other computes: a hand-off is a context
  switch on that core, the other cores stay free; the two ends evict each other's caches.
- Not pinned, sleeping (``none``): every hand-off may cross cores and wake one; the slowest, but it
  never pins anything.

What gets pinned: only the *threads* that take part in the hand-off, i.e. the simulation thread of
the plant process and the HIL thread of the flight stack. Threads that really run in parallel (the
recorder, the ground link, the CAN servers) keep the full CPU set. On Linux
``os.sched_setaffinity(tid, ...)`` acts on one thread (``tid == pid`` is a process's main thread),
and threads created later inherit the creator's mask, so pinning happens *after* the helper threads
exist (for the flight stack: when it connects to the HIL port) and the plant's mask is restored
when the loop ends, so processes started afterwards are not confined.

Policy (:func:`resolve_placement`): ``"none"`` never pins or polls; ``"pair"`` and ``"spread"`` as above;
an integer pairs both ends on that core; ``"auto"`` spreads when both ends are ours (the embedded
autopilot, the benchmark's echo peer) and the machine has about two cores to give (measured over
0.1 s when the session starts; with one core to spare it pairs, on an oversubscribed machine it
does nothing, see there), and does nothing for PX4 or an external flight stack, whose threading we do not control
(opt in with ``pair``, ``spread`` or a core number; under ``spread`` only the plant's end polls and
the other stack is not pinned). Where the platform has no ``sched_setaffinity``, or the process may
use only one core, there is nothing to do and every function here is a no-op that says so. A CPU
quota (a container's ``--cpus``) is invisible here: two polling ends under a one-core quota get
throttled, which their adaptive wait only partly undoes (waits beyond the budget turn polling
off), so choose ``pair`` there.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from atdm_sitl.errors import UsageError

#: Flight stacks whose HIL end is a single known thread we may pin and make poll under ``auto``.
OWN_FLIGHT_STACKS = frozenset({"embedded", "echo"})
#: ``spread``: how long an end polls for the other's next message before it sleeps (s). Several
#: ordinary ticks of either end; 1 ms covers a slow tick (a GPS fix, a garbage collection), and a
#: longer wait (a paced run) turns polling off until the waits are short again (stream_io.BusyWait).
BUSY_WAIT_S = 0.001
POLICIES = ("auto", "pair", "spread", "none")
#: ``auto`` spreads only when this many cores are idle: two polling ends beside a job that takes a
#: whole core would each get two thirds of one.
SPREAD_MIN_IDLE_CORES = 1.5
#: How long ``auto`` watches the cores' use before it decides (s). The 1-minute load average is no
#: guide here: on 2 cores it stays above 0.5 for a minute after any run of ours, ours included.
BUSY_SAMPLE_S = 0.1


@dataclass(frozen=True, slots=True)
class LockstepPlacement:
    """The resolved placement: each end's core (None = not pinned) and how long each polls; ``busy``:
    the cores' worth of work ``auto`` decided on (None when it did not need to know), for the log."""

    plant_cpu: int | None = None
    flight_stack_cpu: int | None = None
    busy_wait_s: float = 0.0
    busy: float | None = field(default=None, compare=False)

    @property
    def name(self) -> str:
        if self.plant_cpu is None:
            return "not pinned"
        if self.flight_stack_cpu == self.plant_cpu:
            return f"paired on core {self.plant_cpu}"
        peer = "" if self.flight_stack_cpu is None else f", flight stack on core {self.flight_stack_cpu}"
        return f"spread: plant on core {self.plant_cpu}{peer}, polling {self.busy_wait_s * 1e6:.0f} us"


def supported() -> bool:
    return hasattr(os, "sched_setaffinity") and hasattr(os, "sched_getaffinity")


def parse_lockstep_cpu(text: str) -> str | int:
    """``auto`` | ``pair`` | ``spread`` | ``none`` | a core number, as typed on the command line (bad
    input: UsageError)."""
    value = text.strip().lower()
    if value in POLICIES:
        return value
    try:
        cpu = int(value)
    except ValueError:
        raise UsageError(f"--lockstep-cpu must be one of {', '.join(POLICIES)} or a CPU number, got {text!r}") from None
    if cpu < 0:
        raise UsageError(f"--lockstep-cpu must be >= 0, got {cpu}")
    return cpu


def busy_cores(sample_s: float = BUSY_SAMPLE_S) -> float:
    """How many of this process's usable cores' worth of work ran over the next ``sample_s`` (psutil,
    per core, all processes)."""
    import psutil

    allowed = sorted(os.sched_getaffinity(0)) if supported() else list(range(psutil.cpu_count() or 1))
    percent = psutil.cpu_percent(interval=sample_s, percpu=True)
    return sum(percent[c] for c in allowed if c < len(percent)) / 100.0


def resolve_placement(policy: str | int, flight_stack: str, *, busy: float | None = None) -> LockstepPlacement:
    """Where both lockstep ends go (see the module docstring).

    ``auto``: only for our own flight stacks and only with two or more usable cores. With at least
    :data:`SPREAD_MIN_IDLE_CORES` idle (``busy``: cores' worth of work already running, default
    :func:`busy_cores`) it spreads, with one it pairs on the highest-numbered core (core 0 usually takes the most
    interrupts), with none it does nothing: on an oversubscribed machine a pinned pair cannot escape
    to whichever core frees up first, and polling would take CPU from the other jobs. Measured on
    this 2-core VM at load ~6, the benchmark's loop ran at 4.6x/5.8x/3.2x real time pinned against
    13.9x/8.0x/3.5x unpinned. An explicit core always pins (and must be one this process may use,
    else UsageError); ``pair``/``spread`` need two usable cores (UsageError otherwise)."""
    if isinstance(policy, bool) or not (isinstance(policy, int) or policy in POLICIES):
        raise UsageError(f"lockstep cpu policy must be one of {', '.join(POLICIES)} or a CPU number, got {policy!r}")
    if not supported() or policy == "none":
        return LockstepPlacement()
    allowed = sorted(os.sched_getaffinity(0))
    own = flight_stack in OWN_FLIGHT_STACKS
    if isinstance(policy, int):
        if policy not in allowed:
            raise UsageError(f"--lockstep-cpu {policy}: this process may only use CPUs {allowed}")
        return LockstepPlacement(policy, policy)
    if policy == "auto":
        if not own or len(allowed) < 2:
            return LockstepPlacement()
        if busy is None:
            busy = busy_cores()
        if busy > len(allowed) - 1:
            return LockstepPlacement(busy=busy)
        policy = "spread" if busy <= len(allowed) - SPREAD_MIN_IDLE_CORES else "pair"
    if len(allowed) < 2:
        raise UsageError(f"--lockstep-cpu {policy} needs two usable CPUs; this process may only use {allowed}")
    if policy == "pair":
        return LockstepPlacement(allowed[-1], allowed[-1], busy=busy)
    # spread: a stack that is not ours is left where the scheduler puts it, and does not poll.
    return LockstepPlacement(allowed[-1], allowed[-2] if own else None, BUSY_WAIT_S, busy=busy)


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
