"""The mission kinds of a campaign: the loader's checks of their factors (vehicle fields, autopilot
parameters, the object's pose, a script), and one small real case of every kind end to end: a real
session on a leased instance, the MAVSDK mission in its own process, the figures from MuJoCo's truth."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest
from click.testing import CliRunner

from atdm_sitl.campaign import factors
from atdm_sitl.campaign.design import expand
from atdm_sitl.campaign.jobs import run_case
from atdm_sitl.campaign.report import report_json
from atdm_sitl.campaign.spec import load_campaign, parse_campaign
from atdm_sitl.cli import main
from atdm_sitl.errors import CampaignFileError
from atdm_sitl.vehicle.loader import parse_vehicle

BASE = """
name = "m"
kind = "takeoff-land"
[factors]
altitude_m = 2.0
[design]
type = "grid"
[design.values]
seed = [1, 2]
"""


def _parse(text: str, base_dir=None):
    return parse_campaign(tomllib.loads(text), "c.toml", base_dir)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda d: d["factors"].update({"vehicle.uav.mass_kgg": 3.0}),
            "c.toml: factors.vehicle.uav.mass_kgg: no such field in the vehicle file: uav has no key 'mass_kgg'",
        ),
        (
            lambda d: d["factors"].update({"vehicle.arm.links.9.mass_kg": 0.1}),
            "c.toml: factors.vehicle.arm.links.9.mass_kg: no such field in the vehicle file: arm.links is an array of 7",
        ),
        (
            lambda d: d["factors"].update({"vehicle.uav.mass_kg": "heavy"}),
            "c.toml: factors.vehicle.uav.mass_kg: must be a number",
        ),
        (
            lambda d: d["factors"].update({"vehicle.uav.mass_kg": -1.0}),
            "c.toml: factors.vehicle.uav.mass_kg: the vehicle file's loader refuses -1.0: atdm.toml (packaged): "
            "uav.mass_kg:",
        ),
        (
            lambda d: d["factors"].update({"vehicle.uav.inertia_kg_m2": 1.0}),
            "c.toml: factors.vehicle.uav.inertia_kg_m2: is a list in the vehicle file",
        ),
        (
            lambda d: d["factors"].update({"params.MPC_TKO_SPED": 2.0}),
            "c.toml: factors.params.MPC_TKO_SPED: the embedded autopilot has no parameter 'MPC_TKO_SPED' "
            "(of that group: MPC_",
        ),
        (
            lambda d: d["factors"].update({"params.MPC_TKO_SPEED": 9.0}),
            "c.toml: factors.params.MPC_TKO_SPEED: must be in [1, 5], got 9.0",
        ),
        (lambda d: d["factors"].update({"args.x": 1}), "c.toml: factors.args.x: is not a factor of takeoff-land"),
        (lambda d: d.update(kind="grasp"), "c.toml: factors.altitude_m: is not a factor of grasp"),
        (
            lambda d: (d.update(kind="grasp"), d.update(factors={"object.x_m": 0.2})),
            "c.toml: factors.object.x_m: must be in [-0.06, 0.06], got 0.2",
        ),
        (
            lambda d: (d.update(kind="script"), d.update(factors={})),
            "c.toml: factors.script: missing: kind script needs the mission script's file",
        ),
        (
            lambda d: (d.update(kind="script"), d.update(factors={"script": "nowhere.py"})),
            "c.toml: factors.script: must name a Python file with a run(...) function",
        ),
        (
            lambda d: d.update(
                design={"type": "random", "samples": 2, "seed": 1, "ranges": {"seed": [0, 9]}, "cross": {"seed": [1]}}
            ),
            "c.toml: design.cross.seed: is also drawn",
        ),
    ],
)
def test_mission_factor_errors_name_file_key_and_problem(edit, message):
    doc = tomllib.loads(BASE)
    edit(doc)
    with pytest.raises(CampaignFileError) as err:
        parse_campaign(doc, "c.toml")
    assert str(err.value).startswith(message), str(err.value)


def test_prefixed_factors_resolve_and_expand(tmp_path):
    text = BASE + '"vehicle.arm.links.2.mass_kg" = [0.05, 0.06]\n'
    doc = tomllib.loads(text)
    doc["factors"]["params.MPC_TKO_SPEED"] = 2
    cases = expand(parse_campaign(doc, "c.toml"))
    assert len(cases) == 4
    assert {c.factors["vehicle.arm.links.2.mass_kg"] for c in cases} == {0.05, 0.06}
    assert all(c.factors["params.MPC_TKO_SPEED"] == 2.0 for c in cases)  # a float parameter: normalised
    # The vehicle file the case's autopilot reads: the packaged one with the field changed, as TOML.
    path = factors.write_vehicle({"vehicle.arm.links.2.mass_kg": 0.06}, tmp_path / "v.toml")
    doc = tomllib.loads(path.read_text())
    assert doc["arm"]["links"][2]["mass_kg"] == 0.06
    assert doc == factors.vehicle_with({"vehicle.arm.links.2.mass_kg": 0.06})
    assert parse_vehicle(doc, "v.toml").arm.links[2].mass_kg == 0.06
    assert tomllib.loads(factors.dump_toml(factors.vehicle_document())) == factors.vehicle_document()


def test_random_design_crossed_and_sampled():
    spec = load_campaign("grasp-atdm-vs-serial")
    cases = expand(spec)
    assert len(cases) == 100 and [c.factors["arm"] for c in cases[:4]] == ["atdm", "serial", "atdm", "serial"]
    for a, s in zip(cases[::2], cases[1::2], strict=True):  # the same seed and pose for both arms
        assert {k: v for k, v in a.factors.items() if k != "arm"} == {k: v for k, v in s.factors.items() if k != "arm"}
    reliability = expand(load_campaign("grasp-reliability"))
    assert [c.case_id for c in reliability] == [c.case_id for c in cases[::2]]  # the very same ATDM cases
    assert len({c.factors["seed"] for c in reliability}) == 50
    assert all(abs(c.factors["object.x_m"]) <= 0.05 and abs(c.factors["object.yaw_deg"]) <= 15 for c in reliability)
    assert spec.sampled() == ["seed", "object.x_m", "object.y_m", "object.yaw_deg"]


SCRIPT = '''
"""A user's own mission: take off, hover, land; returns what it measured."""
from atdm_sitl.missions.takeoff_land import run as fly


def run(url, altitude_m=2.0, label="x"):
    r = fly(url, altitude_m=altitude_m, hover_s=1.0, timeout_s=120.0)
    return {"reached_m": r.reached_altitude_m, "label": label}
'''


def _case(text: str, tmp_path, **kw):
    (tmp_path / "my_mission.py").write_text(SCRIPT)
    spec = parse_campaign(tomllib.loads(text), str(tmp_path / "c.toml"), tmp_path)
    (case,) = expand(spec)
    result = run_case(case, tmp_path / "case", **kw)
    assert result.status == "ok", (result.reason, (tmp_path / "case" / "error.txt").read_text())
    truth = np.load(tmp_path / "case" / "truth.npz")
    return case, result, truth


def test_takeoff_land_case_with_a_parameter_and_a_vehicle_field(tmp_path):
    text = """
name = "tl"
kind = "takeoff-land"
[factors]
altitude_m = 2.0
hover_s = 1.0
"params.MPC_TKO_SPEED" = 2.5
"vehicle.uav.mass_kg" = 2.9
[design]
type = "list"
cases = [{seed = 4}]
"""
    case, result, truth = _case(text, tmp_path)
    m = result.metrics
    assert abs(m["altitude_error_m"]) < 0.3 and m["landing_error_m"] < 0.5
    assert result.sim_time_s > 5 and len(result.trace_sha256) == 64
    spec = json.loads((tmp_path / "case" / "mission.json").read_text())
    assert spec["params"] == {"MPC_TKO_SPEED": 2.5} and spec["vehicle"].endswith("vehicle.toml")
    done = json.loads((tmp_path / "case" / "mission_result.json").read_text())
    assert done["steps"] == ["parameters", "take-off, hover, land"]
    assert tomllib.loads((tmp_path / "case" / "vehicle.toml").read_text())["uav"]["mass_kg"] == 2.9
    # The climb the truth saw: about the altitude asked for.
    climb = truth["uav_ned_m"][0, 2] - truth["uav_ned_m"][:, 2]
    assert 1.7 < float(climb.max()) < 2.6


def test_hover_case_measures_the_hold(tmp_path):
    text = """
name = "h"
kind = "hover"
[factors]
altitude_m = 3.0
hover_s = 4.0
[design]
type = "list"
cases = [{seed = 2}]
"""
    _, result, _ = _case(text, tmp_path)
    m = result.metrics
    assert 0 < m["hover_position_rms_m"] <= m["hover_position_max_m"] < 0.5
    assert 0 <= m["hover_tilt_max_deg"] < 10 and m["landing_error_m"] < 0.5


def test_script_case_runs_the_users_file_relative_to_the_campaign(tmp_path):
    text = """
name = "s"
kind = "script"
[factors]
script = "my_mission.py"
"args.label" = "mine"
[design]
type = "list"
cases = [{"args.altitude_m" = 2.5}]
"""
    case, result, _ = _case(text, tmp_path)
    assert case.factors["script"] == str((tmp_path / "my_mission.py").resolve())
    assert 2.0 < result.metrics["result_reached_m"] < 3.0 and result.metrics["landing_error_m"] < 0.5
    assert json.loads((tmp_path / "case" / "mission_result.json").read_text())["result"]["label"] == "mine"


def test_survey_campaign_through_the_cli_and_a_failing_case(tmp_path):
    """Two survey cases through `campaign run` (a worker pool): one flies the square; the other asks for
    PX4 where no PX4 binary is set, fails at its start, and the report counts it under that step."""
    spec = tmp_path / "survey.toml"
    spec.write_text(
        """
name = "sv"
kind = "survey"
deadline_s = 600
[factors]
side_m = 4.0
altitude_m = 3.0
speed_m_s = 3.0
[design]
type = "list"
cases = [{seed = 1}, {seed = 2, autopilot = "px4"}]
"""
    )
    out = tmp_path / "out"
    env = {"PX4_SITL_BIN": ""}
    r = CliRunner(env=env).invoke(main, ["campaign", "run", str(spec), "--out", str(out), "--jobs", "1"])
    assert r.exit_code in (0, 1), r.output
    rows = {row["seed"]: row for row in _csv(out / "results.csv")}
    ok = rows["1"]
    assert ok["status"] == "ok", ok["reason"]
    assert float(ok["waypoint_error_max_m"]) < 1.5 and float(ok["landing_error_m"]) < 1.0
    assert float(ok["waypoints_reached"]) == 4
    failed = rows["2"]
    assert failed["status"] == "failed" and failed["step"] == "start" and "PX4_SITL_BIN" in failed["reason"]
    doc = report_json(out)
    by_autopilot = {g["factors"]["autopilot"]: g for g in doc["groups"]}
    assert by_autopilot["px4"]["failures"][0]["step"] == "start" and by_autopilot["px4"]["failures"][0]["n"] == 1
    assert math.isclose(by_autopilot["embedded"]["success_rate"], 1.0) and "failures" not in by_autopilot["embedded"]
    r = CliRunner().invoke(main, ["campaign", "report", str(out), "--no-plots"])
    assert r.exit_code == 0 and "failed at start: 1 case(s)" in r.output


def _csv(path):
    import csv

    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_grasp_case_moved_and_turned_object(tmp_path):
    """The aerial grasp with the box 3 cm north, 2 cm west and turned 10 deg: the vehicle approaches
    with its heading turned with it, carries the box to the place pedestal (MuJoCo's truth) and lands."""
    text = """
name = "g"
kind = "grasp"
[design]
type = "list"
cases = [{seed = 0, "object.x_m" = 0.03, "object.y_m" = -0.02, "object.yaw_deg" = 10.0}]
"""
    _, result, truth = _case(text, tmp_path)
    m = result.metrics
    assert m["success"] == 1.0 and m["held"] == 1.0
    assert m["place_error_m"] < 0.1 and m["pick_error_m"] < 0.05 and m["landing_error_m"] < 0.5
    assert 0 < m["peak_tilt_deg"] < 15 and 0 < m["peak_excursion_m"] < 0.3 and m["grip_error"] < 0.05
    # The box started where the case put it, turned by 10 deg about the vertical (NWU quaternion).
    assert truth["object_ned_m"][0][:2] == pytest.approx([5.03, -0.02], abs=2e-3)
    w, z = truth["object_quat_wxyz_nwu"][0][[0, 3]]
    assert math.degrees(2 * math.atan2(-z, w)) == pytest.approx(10.0, abs=0.2)
    # ... and the vehicle turned with it (goto_location's yaw reached the autopilot) while it held it.
    box = truth["object_ned_m"]
    lifted = np.flatnonzero(box[0, 2] - box[:, 2] > 0.01)[0]
    w, z = truth["uav_quat_wxyz_nwu"][lifted][[0, 3]]
    assert math.degrees(2 * math.atan2(-z, w)) == pytest.approx(10.0, abs=3.0)
    done = json.loads((tmp_path / "case" / "mission_result.json").read_text())
    assert done["steps"][-1] == "return and land" and "grasp" in done["steps"]
    assert (tmp_path / "case" / "session" / "buses.json").is_file()


def test_serial_arm_host_mapping_matches_the_plants_joint_shafts(vehicle):
    """The host's view of the serial arm's drives (grasp_link.CanArm with arm="serial") turns joint
    angles into the shaft angles the serial plant's drives turn, and back."""
    from atdm_sitl.arm.serial_shafts import SerialShafts
    from atdm_sitl.plant.plant import Plant

    plant = Plant(vehicle, "serial")
    shafts = SerialShafts.from_vehicle(vehicle)
    rng = np.random.default_rng(1)
    lo, hi = np.array(vehicle.arm.joints.lower_rad), np.array(vehicle.arm.joints.upper_rad)
    for _ in range(5):
        th = rng.uniform(lo, hi)
        plant.set_arm_angles(th)
        q = np.append(th, 0.4)
        phi = shafts.capstan_angles(q)
        assert phi[:4] == pytest.approx(plant.shaft_state()[0], abs=1e-9)
        assert phi[:4] == pytest.approx(plant.shaft_targets_for(th), abs=1e-12)
        assert shafts.joint_angles(phi) == pytest.approx(q, abs=1e-12)
        assert shafts.check_reachable(q) is None
    assert "wrist_pitch target" in shafts.check_reachable(np.array([0.0, 2.0, 0.0, 0.0, 0.5]))


def test_every_kind_declares_its_cpus_for_ray():
    from atdm_sitl.campaign.ray_backend import CPUS_OF_KIND
    from atdm_sitl.campaign.spec import KINDS

    assert set(CPUS_OF_KIND) == set(KINDS)
