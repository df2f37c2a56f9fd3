"""What a campaign pays per case beyond its simulation, and how its throughput scales with ``--jobs``.

``case_overhead_s`` (warm) and ``case_overhead_cold_s``: one worker process of the local backend
(spawned and initialised as the backend's workers are) runs short sessions with the embedded
autopilot, one after the other, as a campaign's cases would (a fresh plant, sensors, HIL server and
autopilot process each; the autopilot forked from the worker's template process). A case's overhead
is its wall time from the start (``Session`` made) to lockstep engaged, plus its teardown (from the
last tick to the session's return, summary.json written). Cold: the worker's first case (imports,
the template process, numba loading its kernels); warm: the median of the cases after it. No ground
station, no arming: the pre-arm settle of a real case is simulation, not overhead.

``campaign_scaling``: the same short hover cases (WC2, both arms each, the embedded autopilot,
``SCALING_FACTORS``) through :class:`atdm_sitl.campaign.backends.LocalBackend` with ``--jobs 1``
and ``--jobs 2``; each run's simulated seconds (summed over its cases) per wall second, and their
ratio. Where the lockstep ends go is :func:`atdm_sitl.campaign.worker.lockstep_cpu_for`'s: one job
``auto`` (the simulation thread and the autopilot's HIL thread spread over two idle cores, both
polling; on a busy machine neither), two jobs ``none`` (nothing pinned, both ends sleeping).
"""

from __future__ import annotations

import multiprocessing
import os
import statistics
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from bench.harness import Figure

#: The hover cases of ``campaign_scaling``: the shortest flight that still takes off, poses, settles,
#: moves the arm and lands (both arms), about 50 s of simulation per case.
SCALING_FACTORS = {"duration_s": 1.0, "settle_s": 1.0, "pose_s": 0.5, "altitude_m": 2.0}
#: A case's simulated time in the overhead figures: long enough to engage lockstep and tick a while.
OVERHEAD_SIM_S = 0.2


def _session_overheads(cases: int, instance: int, out_dir: str) -> list[float]:
    """In a backend worker process: ``cases`` short embedded-autopilot sessions, one after the
    other; each one's overhead (module docstring), in wall seconds."""
    from atdm_sitl.campaign import worker
    from atdm_sitl.sim.options import RunOptions
    from atdm_sitl.sim.session import Session
    from atdm_sitl.vehicle.loader import load_vehicle

    here = worker.current()
    assert here is not None, "run in a worker of the local backend's pool"

    class Marks:
        engaged = last_tick = None

        def on_lockstep(self, session) -> None:
            self.engaged = time.monotonic()

        def on_tick(self, plant) -> None:
            self.last_tick = time.monotonic()

    out = []
    for i in range(cases):
        marks = Marks()
        start = time.monotonic()
        options = RunOptions(
            autopilot="embedded",
            out_dir=Path(out_dir) / f"case{i}",
            instance=instance,
            duration_s=OVERHEAD_SIM_S,
            lockstep_cpu=here.lockstep_cpu,
        )
        summary = Session(options, load_vehicle(None), observers=[marks], zygote=here.zygote()).run()
        end = time.monotonic()
        if marks.engaged is None or marks.last_tick is None or summary.ended_by != "duration":
            raise RuntimeError(f"overhead case {i} did not run (ended by {summary.ended_by}); see {options.out_dir}")
        out.append((marks.engaged - start) + (end - marks.last_tick))
    here.close()
    return out


def case_overhead(instance: int, cases: int = 6) -> list[Figure]:
    """``case_overhead_cold_s`` and ``case_overhead_s`` (warm; target <= 0.5 s): see the module docstring."""
    from atdm_sitl.campaign.worker import init_worker

    context = multiprocessing.get_context("spawn")
    with (
        tempfile.TemporaryDirectory() as tmp,
        ProcessPoolExecutor(1, mp_context=context, initializer=init_worker, initargs=(1,)) as pool,
    ):
        overheads = pool.submit(_session_overheads, max(2, cases), instance, tmp).result()
    warm = overheads[1:]
    return [
        Figure(
            "case_overhead_cold_s",
            "a worker's first case: start to lockstep engaged + teardown (imports, template process, kernels)",
            overheads[0],
            "s wall",
        ),
        Figure(
            "case_overhead_s",
            f"a warm worker's case: start to lockstep engaged + teardown, median of {len(warm)}",
            statistics.median(warm),
            "s wall",
            0.5,
            "max",
        ),
    ]


def _campaign_rate(cases, jobs: int, root: Path) -> tuple[float, float]:
    """Run ``cases`` through the local backend with ``jobs`` workers: (sim seconds, wall seconds)."""
    from atdm_sitl.campaign.backends import CaseTask, LocalBackend

    tasks = [CaseTask(case, root / case.case_id, deadline_s=900.0, record=False) for case in cases]
    start = time.monotonic()
    results = list(LocalBackend(jobs).run(tasks))
    wall = time.monotonic() - start
    failed = [r for r in results if r.status != "ok"]
    if failed:
        raise RuntimeError(f"--jobs {jobs}: {len(failed)} case(s) failed, e.g. {failed[0].reason}")
    return sum(r.sim_time_s for r in results), wall


def campaign_scaling(cases: int = 4) -> list[Figure]:
    """``campaign_jobs1_rtf``, ``campaign_jobs2_rtf`` and ``campaign_scaling`` (their ratio; target
    >= 1.7): see the module docstring."""
    from atdm_sitl.campaign.design import Case, case_id
    from atdm_sitl.campaign.spec import KINDS
    from atdm_sitl.campaign.worker import lockstep_cpu_for

    defaults = {name: factor.default for name, factor in KINDS["wc2"].items()}
    points = [{**defaults, **SCALING_FACTORS, "autopilot": "embedded", "seed": seed} for seed in range(cases)]
    work = [Case("wc2", f, 0, case_id("wc2", f, 0)) for f in points]
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        for jobs in (1, 2):
            sim_s, wall_s = _campaign_rate(work, jobs, Path(tmp) / f"jobs{jobs}")
            rates[jobs] = sim_s / wall_s
    what = f"{cases} WC2 cases (both arms, embedded autopilot), simulated s per wall s"
    return [
        Figure("campaign_jobs1_rtf", f"{what}, --jobs 1 (lockstep-cpu {lockstep_cpu_for(1)})", rates[1], "x real time"),
        Figure("campaign_jobs2_rtf", f"{what}, --jobs 2 (lockstep-cpu {lockstep_cpu_for(2)})", rates[2], "x real time"),
        Figure(
            "campaign_scaling",
            f"--jobs 2 over --jobs 1 throughput on {cpus} usable cores",
            rates[2] / rates[1],
            "x",
            1.7,
            "min",
        ),
    ]


def figures(instance: int, quick: bool = False) -> list[Figure]:
    """Every figure of this module (``quick``: fewer cases)."""
    return case_overhead(instance, cases=3 if quick else 6) + campaign_scaling(cases=2 if quick else 4)
