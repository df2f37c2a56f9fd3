"""The mission kinds: ``grasp``, ``survey``, ``takeoff-land``, ``hover`` and ``script`` (a user's own
MAVSDK mission: a Python file with a ``run(url=..., **args)`` like tools/*.py).

A case is one isolated session (:class:`atdm_sitl.sim.session.Session`; the grasp with ``--can``
and the grasp scenario, its pick object moved and turned by the case's ``object.*`` factors) on a
leased instance (:mod:`atdm_sitl.campaign.ports`). The session runs here, in the worker; the
mission flies from a child process (:mod:`.mission_child`), so the MAVSDK script and the simulator
never share a GIL. The child is started when the session's plant exists, the session ends when the
child has exited (or at its simulation cap), and the child's process group is stopped whatever
happened; every wait has a wall deadline. The outcome is judged on the simulation's truth
(:mod:`.mission_metrics`): a mission that reports success but whose truth says otherwise fails at
the step ``outcome``.

Session settings (ours): the lockstep threads are not pinned (``lockstep_cpu = "none"``): two
cases of a ``--jobs 2`` campaign would otherwise pin their simulation threads to the same core. The
grasp flies the scenario's sensors (an RTK receiver); the other missions the default sensors.

The case directory holds ``session/`` (the session's run.log, summary.json, autopilot log, flight
log; buses.json for the grasp), ``mission.json`` (what the child was asked to fly),
``mission_result.json`` (what it reported), ``mission.log`` (its console), ``mavsdk.log``,
``truth.npz`` (:class:`~atdm_sitl.sim.truth_log.TruthLog`), ``vehicle.toml`` when a ``vehicle.*``
factor changed the vehicle, and ``flight.rrd`` with ``record = true``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from atdm_sitl.campaign import factors as prefixed
from atdm_sitl.campaign.design import Case
from atdm_sitl.campaign.jobs import mission_metrics as mm
from atdm_sitl.campaign.jobs.case import CaseFailure, JobOutput, digest

#: Simulation seconds a session may run beyond what its mission needs (start-up, take-off, landing).
SESSION_ALLOWANCE_S = 300.0
#: How long the child is given to stop once the session has ended (SIGINT, SIGTERM, SIGKILL).
CHILD_STOP_S = 10.0


@dataclass(frozen=True, slots=True)
class MissionPlan:
    """What one mission case flies: the child's spec and the session it flies against."""

    mission: str
    args: dict[str, Any]  # the mission's keyword arguments (JSON)
    sim_cap_s: float  # simulation seconds after which the session is given up
    extra: dict[str, Any] = field(default_factory=dict)  # more of the child's spec (scenario, script)
    scenario: Any = None  # the grasp's Scenario (the pick object moved by the case's offsets)
    variant: str = "atdm"


class _MissionChild:
    """The child process flying the mission, as a session observer: started in ``on_start``, the
    session's ``should_stop`` once it has exited (a watcher thread polls it, with a deadline)."""

    def __init__(self, spec_path: Path, result_path: Path, log_path: Path, deadline_s: float) -> None:
        from atdm_sitl.process.supervisor import SupervisedProcess

        self.cmd = [sys.executable, "-m", "atdm_sitl.campaign.jobs.mission_child", str(spec_path), str(result_path)]
        self.log_path, self.deadline_s = log_path, deadline_s
        self.process = SupervisedProcess("the mission script")
        self.exited = threading.Event()
        self.timed_out = False
        self._thread = threading.Thread(target=self._watch, name="mission-child", daemon=True)

    def on_start(self, session) -> None:
        self.process.start(self.cmd, self.log_path, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self._thread.start()

    def should_stop(self) -> bool:
        return self.exited.is_set()

    def _watch(self) -> None:
        end = time.monotonic() + self.deadline_s
        while self.process.poll() is None:
            if time.monotonic() > end:
                self.timed_out = True
                self.process.stop(CHILD_STOP_S)
                break
            time.sleep(0.1)
        self.exited.set()

    def close(self) -> int | None:
        code = self.process.stop(CHILD_STOP_S)
        if self._thread.ident is not None:
            self._thread.join(CHILD_STOP_S)
        return code


def _vehicle(f: Mapping[str, Any], case_dir: Path):
    """The case's vehicle (the packaged one with its ``vehicle.*`` factors) and its file, if changed."""
    from atdm_sitl.vehicle.loader import load_vehicle

    overrides = {k: v for k, v in f.items() if k.startswith(prefixed.VEHICLE)}
    if not overrides:
        return load_vehicle(None), None
    path = prefixed.write_vehicle(overrides, case_dir / "vehicle.toml")
    return load_vehicle(path), path


def fly_session(case: Case, case_dir: Path, record: bool, plan: MissionPlan):
    """One session flown by the mission child: (the child's outcome, truth arrays, session summary)."""
    from atdm_sitl.campaign import worker
    from atdm_sitl.campaign.ports import DEFAULT_INSTANCES, lease_instance
    from atdm_sitl.missions.common import url_for_instance
    from atdm_sitl.recording.recorder import RecordTarget
    from atdm_sitl.sensors.suite import SensorsConfig
    from atdm_sitl.sim.options import RunOptions
    from atdm_sitl.sim.session import Session
    from atdm_sitl.sim.truth_log import TruthLog

    f: Mapping[str, Any] = case.factors
    px4 = f["autopilot"] == "px4"
    px4_bin = os.environ.get("PX4_SITL_BIN") if px4 else None
    if px4 and not px4_bin:
        raise CaseFailure("start", "autopilot px4 needs PX4_SITL_BIN (a PX4 SITL binary) on the node running the case")
    vehicle, vehicle_path = _vehicle(f, case_dir)
    here = worker.current()
    sc = plan.scenario
    if sc is not None:
        vehicle = sc.apply_to(vehicle)
    session_dir = case_dir / "session"
    spec_path, result_path = case_dir / "mission.json", case_dir / "mission_result.json"
    # PX4 sends its API link to 14540+N only for N <= 9 (sim/flight_stacks.py).
    with lease_instance(range(10) if px4 else DEFAULT_INSTANCES, deadline_s=300.0) as lease:
        spec = {
            "mission": plan.mission,
            "url": url_for_instance(lease.instance),
            "args": plan.args,
            "params": prefixed.split(dict(f), prefixed.PARAMS),
            "vehicle": None if vehicle_path is None else str(vehicle_path),
            "buses": str(session_dir / "buses.json"),
            **plan.extra,
        }
        spec_path.write_text(json.dumps(spec, indent=2) + "\n")
        options = RunOptions(
            autopilot=f["autopilot"],
            out_dir=session_dir,
            instance=lease.instance,
            duration_s=plan.sim_cap_s,
            px4_bin=Path(px4_bin) if px4_bin else None,
            seed=f["seed"],
            variant=plan.variant,  # type: ignore[arg-type]  # checked by the campaign loader
            sensors=sc.sensors if sc is not None else SensorsConfig(),
            vehicle_path=vehicle_path,
            record=RecordTarget(path=case_dir / "flight.rrd") if record else None,
            objects=sc.scene_objects() if sc is not None else (),
            fixtures=sc.scene_fixtures() if sc is not None else (),
            can=sc is not None,
            # A backend's worker places its cases' lockstep ends (campaign/worker.py); alone, unpinned.
            lockstep_cpu=here.lockstep_cpu if here is not None else "none",
        )
        truth = TruthLog(sc.pick.name if sc is not None else None)
        # At least real time: a session slower than that is as good as stuck.
        child = _MissionChild(spec_path, result_path, case_dir / "mission.log", plan.sim_cap_s + 120.0)
        try:
            zygote = here.zygote() if here is not None and not px4 else None
            with Session(options, vehicle, observers=[truth, child], zygote=zygote) as session:
                summary = session.run()
        finally:
            child.close()
    tr = truth.arrays()
    np.savez(case_dir / "truth.npz", **tr)  # type: ignore[arg-type]  # savez's stubs type only its first keyword
    sim = float(summary.sim_time_s)
    if not result_path.is_file():
        why = "timed out" if child.timed_out else f"ended by {summary.ended_by}"
        raise CaseFailure("mission", f"the mission process left no result ({why}; see mission.log)", sim)
    outcome = json.loads(result_path.read_text())
    if outcome["status"] != "ok":
        raise CaseFailure(outcome["step"], outcome["reason"], sim)
    if len(tr["time_s"]) < 2:
        raise CaseFailure("outcome", "the session recorded no truth", sim)
    return outcome["result"], tr, summary


def _numbers(prefix: str, result: Mapping[str, Any]) -> dict[str, float]:
    return {
        f"{prefix}{k}": float(v) for k, v in result.items() if isinstance(v, (int, float)) and not isinstance(v, bool)
    }


def _output(tr: dict[str, np.ndarray], summary, metrics: dict[str, float], result: dict) -> JobOutput:
    doc = {"mission": result, "metrics": metrics, "session": dataclasses.asdict(summary)}
    trace = digest(tr["uav_ned_m"], tr["uav_quat_wxyz_nwu"], tr["joint_angles_rad"])
    return JobOutput(metrics, float(summary.sim_time_s), trace, doc)


def run_grasp_case(case: Case, case_dir: Path, record: bool) -> JobOutput:
    """The aerial grasp (missions/aerial_grasp.py) on the grasp scenario, the object moved by the
    case's ``object.*`` offsets and the vehicle heading turned with it; either arm."""
    from atdm_sitl.scenarios.scenario import load_scenario

    f: Mapping[str, Any] = case.factors  # each factor's type was checked by the campaign loader
    offset = (f["object.x_m"], f["object.y_m"], f["object.yaw_deg"])
    sc = load_scenario("grasp").with_pick_offset(*offset)
    plan = MissionPlan(
        "grasp",
        {"timeout_s": f["timeout_s"]},
        SESSION_ALLOWANCE_S + 600.0,
        {"scenario": "grasp", "pick_offset": list(offset), "arm": f["arm"]},
        scenario=sc,
        variant=f["arm"],
    )
    result, tr, summary = fly_session(case, case_dir, record, plan)
    metrics, why = mm.grasp_outcome(tr, sc.pick.position_ned_m, sc.place_position_ned_m, sc.place_tolerance_m)
    metrics["grip_error"] = abs(float(result["grip_opening"]) - float(result["expected_grip_opening"]))
    metrics["pick_surface_offset_m"] = float(result["pick_surface_offset_m"])
    metrics["place_surface_offset_m"] = float(result["place_surface_offset_m"])
    if why is not None:
        raise CaseFailure("outcome", why, float(summary.sim_time_s))
    return _output(tr, summary, metrics, result)


def run_survey_case(case: Case, case_dir: Path, record: bool) -> JobOutput:
    """The survey square (missions/survey.py), then return to launch."""
    from atdm_sitl.missions.survey import square

    f: Mapping[str, Any] = case.factors  # each factor's type was checked by the campaign loader
    args = {"side_m": f["side_m"], "altitude_m": f["altitude_m"], "speed_m_s": f["speed_m_s"]}
    # Four legs of side_m at speed_m_s, the climb, the return at RTL altitude and the landing.
    cap = SESSION_ALLOWANCE_S + 6 * f["side_m"] / f["speed_m_s"]
    result, tr, summary = fly_session(case, case_dir, record, MissionPlan("survey", args, cap))
    wps = np.array([(w.north_m, w.east_m, -w.altitude_m) for w in square(f["side_m"], f["altitude_m"])])
    metrics = {**mm.waypoint_errors(tr, wps), "landing_error_m": mm.landing_error_m(tr)}
    metrics["waypoints_reached"] = float(result["reached"])
    return _output(tr, summary, metrics, result)


def _takeoff_hover(hover: bool) -> Callable[[Case, Path, bool], JobOutput]:
    def run(case: Case, case_dir: Path, record: bool) -> JobOutput:
        f: Mapping[str, Any] = case.factors  # each factor's type was checked by the campaign loader
        args = {"altitude_m": f["altitude_m"], "hover_s": f["hover_s"]}
        plan = MissionPlan("hover" if hover else "takeoff-land", args, SESSION_ALLOWANCE_S + f["hover_s"])
        result, tr, summary = fly_session(case, case_dir, record, plan)
        figures = mm.hover_figures(tr, f["altitude_m"])
        metrics = {"landing_error_m": mm.landing_error_m(tr), "altitude_error_m": figures["altitude_error_m"]}
        if hover:
            metrics |= figures
        return _output(tr, summary, metrics, result)

    return run


def run_script_case(case: Case, case_dir: Path, record: bool) -> JobOutput:
    """A user's MAVSDK script: ``run(url=..., **args)``; its result's numbers become ``result_*``
    metrics, next to the landing error from the truth."""
    f: Mapping[str, Any] = case.factors  # each factor's type was checked by the campaign loader
    args = prefixed.split(dict(f), prefixed.ARGS)
    cap = SESSION_ALLOWANCE_S + 900.0
    plan = MissionPlan("script", args, cap, {"script": f["script"]})
    result, tr, summary = fly_session(case, case_dir, record, plan)
    metrics = {"landing_error_m": mm.landing_error_m(tr), **_numbers("result_", result)}
    return _output(tr, summary, metrics, result)


MISSION_JOBS: dict[str, Callable[[Case, Path, bool], JobOutput]] = {
    "grasp": run_grasp_case,
    "survey": run_survey_case,
    "takeoff-land": _takeoff_hover(False),
    "hover": _takeoff_hover(True),
    "script": run_script_case,
}
