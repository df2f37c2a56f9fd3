"""What a local backend's worker process keeps across the cases it runs, and where it runs their lockstep.

A worker runs one case after another, so what does not change between cases is made once per worker:
its imports (the interpreter stays), and the template process the embedded autopilot of every
session is forked from (:func:`atdm_sitl.autopilot.process.autopilot_zygote`, started at the first
case that needs it, ended with the worker). Nothing else outlives a case: each session builds its
own plant, sensors, sockets and flight stack.

**Where the two lockstep ends of a case run** (:mod:`atdm_sitl.sim.affinity`): a single worker
leaves it to ``auto`` (spread over two idle cores, each end polling for the other). Two or more
workers must not each do that: two cases sampling the load at the same moment both find the cores
idle, both spread, and four polling ends share two cores, each end then waiting for its peer to be
scheduled. So with ``jobs`` workers on as many cores or more, worker ``k`` pairs both ends of its
cases on a core of its own (sleeping in turn: a hand-off is a context switch on that core, and the
cases never meet), and with more workers than cores nothing is pinned and nobody polls (``none``).

The worker's context is process-wide by nature (one per worker process, set by the pool's
initializer, :func:`init_worker`); outside a worker (:func:`current` is None) a case runs as a
single session would.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from atdm_sitl.process.zygote import Zygote


def lockstep_cpu_for(slot: int, jobs: int, cpus: tuple[int, ...]) -> str | int:
    """The ``--lockstep-cpu`` of worker ``slot`` of ``jobs`` on ``cpus`` (module docstring)."""
    if jobs <= 1 or not cpus:
        return "auto"
    if jobs > len(cpus):
        return "none"
    return cpus[-1 - slot % jobs]  # from the highest-numbered core down: core 0 takes the most interrupts


@dataclass(slots=True)
class WorkerContext:
    """One worker process's: its slot among ``jobs``, its cases' lockstep placement, its zygote."""

    slot: int
    jobs: int
    lockstep_cpu: str | int
    _zygote: Zygote | None = field(default=None, repr=False)

    def zygote(self) -> Zygote:
        """The embedded autopilot's template process, started on first use (about a second, once)."""
        if self._zygote is None or not self._zygote.running:
            from atdm_sitl.autopilot.process import autopilot_zygote

            self.close()  # one that died (killed from outside): its socket goes too
            self._zygote = autopilot_zygote().start()
        return self._zygote

    def close(self) -> None:
        zygote, self._zygote = self._zygote, None
        if zygote is not None:
            zygote.close()


_current: WorkerContext | None = None


def init_worker(slots: Any, jobs: int) -> None:
    """The pool's initializer: takes its slot from ``slots`` (a ``multiprocessing.SimpleQueue`` of
    ``range(jobs)``)."""
    global _current
    slot = slots.get()
    cpus = tuple(sorted(os.sched_getaffinity(0))) if hasattr(os, "sched_getaffinity") else ()
    _current = WorkerContext(slot, jobs, lockstep_cpu_for(slot, jobs, cpus))


def current() -> WorkerContext | None:
    """This worker process's context; None outside a local backend's worker."""
    return _current
