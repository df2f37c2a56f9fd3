"""One case of a campaign, run as an isolated session in its own directory: one function per job kind.

A case directory holds ``case.json`` (the kind, the resolved factors, the seed, the versions of
atdm-sitl and MuJoCo, and the PX4 binary where one is used), the study's ``summary.json`` (what
``atdm-sitl experiment ... --json`` prints; WC2/WC3 also keep each arm's session directory with its
own summary.json and logs), an optional recording, and ``result.json`` (:class:`CaseResult`), written
last: a case directory with a result.json is complete.

The jobs call the studies' public functions (:func:`atdm_sitl.studies.wc1.run_wc1`,
:func:`atdm_sitl.studies.hover.run_hover`) and turn their results into flat, named metrics.

A case that raises is recorded as failed with the reason. :func:`run_case_in_worker` adds the wall
deadline for a worker process of a backend: past it the case is recorded as failed, the processes it
started are killed and the worker exits (its pool replaces it), since a Python thread stuck in a wait
cannot be stopped from outside.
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
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from atdm_sitl.campaign.design import Case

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

    def to_json(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_json(doc: dict) -> CaseResult:
        return CaseResult(**doc)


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


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(a.tobytes())
    return h.hexdigest()


def _flat(prefix: str, m) -> dict[str, float]:
    return {f"{prefix}_mav": float(m.mav), f"{prefix}_rmsv": float(m.rmsv)}


def run_wc1_case(case: Case, case_dir: Path, record: bool) -> JobOutput:
    """Both arms through WC1 on the welded UAV; figures as ``experiment wc1`` (MAV/RMSV, ratios)."""
    from atdm_sitl.studies.wc1 import SweepCase, Wc1Options, run_wc1
    from atdm_sitl.vehicle.loader import load_vehicle

    f: Mapping[str, Any] = case.factors  # each factor's type was checked by the campaign loader
    vehicle = SweepCase(f["wrist_drive"], f["placement"], f["link_com"], f["gravity"]).vehicle(load_vehicle(None))
    options = Wc1Options(duration_s=f["duration_s"], gravity=f["gravity"], record_dir=case_dir if record else None)
    result = run_wc1(vehicle, options)
    m: dict[str, float] = {}
    for arm in (result.atdm, result.serial):
        m |= _flat(f"{arm.variant}_force", arm.force) | _flat(f"{arm.variant}_torque", arm.torque)
    m |= _flat("force_ratio", result.force_ratio) | _flat("torque_ratio", result.torque_ratio)
    sim = sum(float(r.time_s[-1] - r.time_s[0]) for r in result.runs)
    trace = _digest(*(r.measured_total.force_frd_n for r in result.runs), *(r.angles_rad for r in result.runs))
    return JobOutput(m, sim, trace, result.to_json())


def _hover_case(condition: str) -> Callable[[Case, Path, bool], JobOutput]:
    def run(case: Case, case_dir: Path, record: bool) -> JobOutput:
        from atdm_sitl.campaign.ports import DEFAULT_INSTANCES, lease_instance
        from atdm_sitl.studies.hover import HoverOptions, run_hover
        from atdm_sitl.vehicle.loader import load_vehicle

        f: Mapping[str, Any] = case.factors  # each factor's type was checked by the campaign loader
        px4 = f["autopilot"] == "px4"
        px4_bin = os.environ.get("PX4_SITL_BIN") if px4 else None
        if px4 and not px4_bin:
            raise RuntimeError("autopilot px4 needs PX4_SITL_BIN (a PX4 SITL binary) on the node running the case")
        # PX4 sends its API link to 14540+N only for N <= 9 (sim/flight_stacks.py, check_instance).
        with lease_instance(range(10) if px4 else DEFAULT_INSTANCES, deadline_s=300.0) as lease:
            options = HoverOptions(
                condition=condition,  # type: ignore[arg-type]
                duration_s=f["duration_s"],
                autopilot=f["autopilot"],
                px4_bin=Path(px4_bin) if px4_bin else None,
                instance=lease.instance,
                altitude_m=f["altitude_m"],
                pose_s=f["pose_s"],
                settle_s=f["settle_s"],
                seed=f["seed"],
            )
            result = run_hover(load_vehicle(None), options, case_dir, record=record)
        m: dict[str, float] = {}
        for arm in (result.atdm, result.serial):
            for name in ("position", "attitude", "tilt", "heading"):
                m |= _flat(f"{arm.arm}_{name}", getattr(arm, name))
            m[f"{arm.arm}_unstable"] = float(arm.stability.unstable)
        for name in ("position", "attitude", "tilt", "heading"):
            m |= _flat(f"{name}_ratio", getattr(result, f"{name}_ratio"))
        sim = sum(float(r.session["sim_time_s"]) for r in result.runs)
        trace = _digest(*(r.position_ned_m for r in result.runs), *(r.attitude_deviation_rad for r in result.runs))
        return JobOutput(m, sim, trace, result.to_json())

    return run


#: Job kind -> the function that runs one case of it.
JOBS: dict[str, Callable[[Case, Path, bool], JobOutput]] = {
    "wc1": run_wc1_case,
    "wc2": _hover_case("wc2"),
    "wc3": _hover_case("wc3"),
}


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
    t0 = time.monotonic()
    try:
        out = JOBS[case.kind](case, case_dir, record)
    except Exception as exc:
        (case_dir / "error.txt").write_text(traceback.format_exc())
        result = CaseResult(case.case_id, "failed", _reason(exc), node=node, wall_s=time.monotonic() - t0)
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
