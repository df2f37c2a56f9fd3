"""The studies' cases: WC1 (:func:`atdm_sitl.studies.wc1.run_wc1`) and WC2/WC3
(:func:`atdm_sitl.studies.hover.run_hover`), their results turned into flat, named metrics."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from atdm_sitl.campaign.design import Case
from atdm_sitl.campaign.jobs.case import JobOutput
from atdm_sitl.campaign.jobs.case import digest as _digest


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
        from atdm_sitl.campaign import worker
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
            here = worker.current()  # a backend's worker: its zygote and its cases' lockstep placement
            result = run_hover(
                load_vehicle(None),
                options,
                case_dir,
                record=record,
                zygote=here.zygote() if here is not None and f["autopilot"] == "embedded" else None,
                lockstep_cpu=here.lockstep_cpu if here is not None else "auto",
            )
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
