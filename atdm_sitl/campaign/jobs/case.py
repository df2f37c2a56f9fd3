"""One case as an isolated run in its own directory, whatever its kind: :class:`CaseResult`,
:func:`run_case` (never raises for a failure of the case) and :func:`run_case_in_worker` (the same
with a wall deadline, for a backend's worker process).

A case directory holds ``case.json`` (the kind, the resolved factors, the seed, the versions of
atdm-sitl and MuJoCo, and the PX4 binary where one is used), the job's ``summary.json``, and
``result.json`` (:class:`CaseResult`), written last: a case directory with a result.json is complete.

A case that raises is recorded as failed with the reason; a :class:`CaseFailure` also names the
step that failed (a mission's step, or the check of its outcome), which ``campaign report`` counts
per group. :func:`run_case_in_worker` adds the wall deadline: past it the case is recorded as
failed, the processes it started are killed and the worker exits (its pool replaces it), since a
Python thread stuck in a wait cannot be stopped from outside.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import socket
import threading
import time
import traceback
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path

from atdm_sitl.campaign.design import Case
from atdm_sitl.errors import AtdmError

#: Exit code of a worker process that gave up a case at its deadline.
DEADLINE_EXIT_CODE = 75


@dataclass(frozen=True, slots=True)
class CaseResult:
    case_id: str
    status: str  # "ok" | "failed"
    reason: str  # why it failed ("" when ok)
    metrics: dict[str, float] = field(default_factory=dict)
    node: str = ""  # hostname of the machine that ran it
    wall_s: float = math.nan
    sim_time_s: float = math.nan
    #: SHA-256 of the truth trace the metrics are taken from (bit-identity between runs and backends).
    trace_sha256: str = ""
    #: The step a failed case failed at (a mission's step, or "outcome"); "" when ok or not known.
    step: str = ""

    def to_json(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_json(doc: dict) -> CaseResult:
        return CaseResult(**doc)


class CaseFailure(AtdmError):
    """A case's job could not complete: ``step`` names where (a mission's step, "outcome" when the
    simulation's truth refutes a mission that reported success)."""

    def __init__(self, step: str, reason: str, sim_time_s: float = math.nan) -> None:
        super().__init__(f"{step}: {reason}")
        self.step = step
        #: How far the case's simulation got (its session's summary), when it ran one.
        self.sim_time_s = sim_time_s


@dataclass(frozen=True, slots=True)
class JobOutput:
    metrics: dict[str, float]
    sim_time_s: float
    trace_sha256: str
    summary: dict


def versions() -> dict[str, str]:
    import mujoco

    return {
        "atdm-sitl": metadata.version("atdm-sitl"),
        "mujoco": mujoco.__version__,
        "python": platform.python_version(),
    }


def digest(*arrays) -> str:
    """SHA-256 of the arrays' bytes, in order (a truth trace's fingerprint)."""
    h = hashlib.sha256()
    for a in arrays:
        h.update(a.tobytes())
    return h.hexdigest()


def _write_json(path: Path, doc: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    tmp.replace(path)  # a reader never sees half a file


def _reason(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".strip().splitlines()[0][:500]


def run_case(case: Case, case_dir: Path, *, record: bool = False) -> CaseResult:
    """Run one case in ``case_dir`` (created); never raises for a failure of the case itself."""
    case_dir = Path(case_dir)
    case_dir.mkdir(parents=True, exist_ok=True)
    node = socket.gethostname()
    info = {**case.to_json(), "seed": case.factors.get("seed"), "versions": versions(), "node": node}
    if case.factors.get("autopilot") == "px4":
        info["px4_bin"] = os.environ.get("PX4_SITL_BIN")
    _write_json(case_dir / "case.json", info)
    from atdm_sitl.campaign.jobs import JOBS

    t0 = time.monotonic()
    try:
        out = JOBS[case.kind](case, case_dir, record)
    except Exception as exc:
        (case_dir / "error.txt").write_text(traceback.format_exc())
        step, sim = getattr(exc, "step", ""), getattr(exc, "sim_time_s", math.nan)
        wall = time.monotonic() - t0
        result = CaseResult(case.case_id, "failed", _reason(exc), node=node, wall_s=wall, sim_time_s=sim, step=step)
    else:
        _write_json(case_dir / "summary.json", out.summary)
        result = CaseResult(
            case.case_id, "ok", "", out.metrics, node, time.monotonic() - t0, out.sim_time_s, out.trace_sha256
        )
    _write_json(case_dir / "result.json", result.to_json())
    return result


def read_result(case_dir: Path) -> CaseResult | None:
    """The case's result if it completed (ok or failed), else None."""
    path = Path(case_dir) / "result.json"
    if not path.is_file():
        return None
    return CaseResult.from_json(json.loads(path.read_text()))


def _kill_children() -> None:
    import psutil

    children = psutil.Process().children(recursive=True)
    for child in children:
        try:
            child.kill()
        except psutil.NoSuchProcess:
            pass
    psutil.wait_procs(children, timeout=10)


def run_case_in_worker(case: Case, case_dir: Path, *, deadline_s: float, record: bool = False) -> CaseResult:
    """:func:`run_case` with a wall deadline, for a backend's worker process only: past the deadline the
    case is recorded as failed, every process the worker started is killed and the worker exits."""
    box: list[CaseResult] = []
    thread = threading.Thread(
        target=lambda: box.append(run_case(case, case_dir, record=record)), name=f"case-{case.case_id}", daemon=True
    )
    t0 = time.monotonic()
    thread.start()
    thread.join(deadline_s)
    if box:
        return box[0]
    result = CaseResult(
        case.case_id,
        "failed",
        f"deadline: still running after {deadline_s:g} s of wall time",
        node=socket.gethostname(),
        wall_s=time.monotonic() - t0,
    )
    _write_json(Path(case_dir) / "result.json", result.to_json())
    _kill_children()
    os._exit(DEADLINE_EXIT_CODE)
