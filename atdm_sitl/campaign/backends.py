"""Where a campaign's cases run. ``local``: a pool of worker processes on this machine.

Workers are started with the ``spawn`` method (a fresh interpreter: no MuJoCo or thread state copied
from the driver) and reused across cases, so a worker pays its imports once, and the template process
its embedded autopilots are forked from; the pool's size says where its cases' lockstep ends run
(:mod:`atdm_sitl.campaign.worker`). Each case runs under
:func:`atdm_sitl.campaign.jobs.run_case_in_worker`; a worker that dies (a crash, or a case past its
deadline) breaks the pool, which is replaced: the cases it was running are recorded as failed with
the reason, the ones it had not started are run again.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from atdm_sitl.campaign.design import Case
from atdm_sitl.campaign.jobs import CaseResult, read_result, run_case_in_worker
from atdm_sitl.campaign.worker import init_worker

#: Called when a case starts being queued to a worker: (case) -> None.
Started = Callable[[Case], None]


@dataclass(frozen=True, slots=True)
class CaseTask:
    case: Case
    case_dir: Path
    deadline_s: float
    record: bool


def _died(task: CaseTask, exc: BaseException) -> CaseResult:
    """The result of a case whose worker process died: from its result.json if it wrote one (a case
    past its deadline does, before the worker exits), else failed with the reason."""
    done = read_result(task.case_dir)
    if done is not None:
        return done
    return CaseResult(task.case.case_id, "failed", f"worker process died while running the case ({exc})")


class LocalBackend:
    name = "local"

    def __init__(self, jobs: int = 1) -> None:
        if jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        self.jobs = jobs

    def _pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.jobs,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=init_worker,
            initargs=(self.jobs,),
        )

    def run(self, tasks: list[CaseTask]) -> Iterator[CaseResult]:
        """Yield each task's result as it completes (not in order)."""
        queue = list(reversed(tasks))
        while queue:
            with self._pool() as pool:
                running: dict[Future, CaseTask] = {}
                broken: BaseException | None = None
                while (queue or running) and broken is None:
                    # Keep one case queued per worker beyond the running ones: nothing waits on the driver.
                    while queue and len(running) < 2 * self.jobs:
                        t = queue.pop()
                        running[
                            pool.submit(
                                run_case_in_worker, t.case, t.case_dir, deadline_s=t.deadline_s, record=t.record
                            )
                        ] = t
                    done, _ = wait(running, return_when=FIRST_COMPLETED)
                    for fut in done:
                        try:
                            result = fut.result()
                        except BrokenProcessPool as exc:
                            broken = exc  # the task stays in running: sorted out below
                        else:
                            running.pop(fut)
                            yield result
                if broken is not None:
                    for task in running.values():
                        # Started (its case.json written by the worker) = it was running in a worker
                        # that died with the pool; otherwise it never left the queue: run it again.
                        if (task.case_dir / "case.json").is_file():
                            yield _died(task, broken)
                        else:
                            queue.append(task)
