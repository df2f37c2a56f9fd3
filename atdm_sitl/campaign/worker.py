"""What a local backend's worker process keeps across the cases it runs, and where it runs their lockstep.

A worker runs one case after another, so what does not change between cases is made once per worker:
its imports (the interpreter stays), and the template process the embedded autopilot of every
session is forked from (:func:`atdm_sitl.autopilot.process.autopilot_zygote`, started at the first
case that needs it, ended with the worker). Nothing else outlives a case: each session builds its
own plant, sensors, sockets and flight stack.

**Where the two lockstep ends of a case run** (:mod:`atdm_sitl.sim.affinity`): a single worker
leaves it to ``auto`` (spread over two idle cores, each end polling for the other). With two or more
workers nothing is pinned and nobody polls (``none``): ``auto`` in each case would sample a load
that the other workers' cases make at unpredictable moments, and two cases that sample it at the
same moment both find the cores idle, both spread, and four polling ends share two cores, pinned
where they cannot escape each other. Pinning each worker's pair to a core of its own instead keeps
the cases apart but, as any pinning, cannot escape other load (``auto``'s reason to pin nothing on a
busy machine); on the shared 2-core VM it was measured no faster (bench/RESULTS.md).

The worker's context is process-wide by nature (one per worker process, set by the pool's
initializer, :func:`init_worker`); outside a worker (:func:`current` is None) a case runs as a
single session would.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from atdm_sitl.process.zygote import Zygote


def lockstep_cpu_for(jobs: int) -> str:
    """The ``--lockstep-cpu`` of every case of a pool of ``jobs`` workers (module docstring)."""
    return "auto" if jobs <= 1 else "none"


@dataclass(slots=True)
class WorkerContext:
    """One worker process's: the pool's size, its cases' lockstep placement, its zygote."""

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


def init_worker(jobs: int) -> None:
    """The pool's initializer, in each worker process of a pool of ``jobs``."""
    global _current
    _current = WorkerContext(jobs, lockstep_cpu_for(jobs))


def current() -> WorkerContext | None:
    """This worker process's context; None outside a local backend's worker."""
    return _current
