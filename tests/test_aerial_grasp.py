"""Aerial grasp: the scenario file, the arm geometry and IK against the MuJoCo model, and the whole
mission end to end: the session of ``atdm-sitl run --autopilot embedded --scenario grasp --can`` in a
subprocess (tests/support/grasp_session.py, which also records the box's true pose from MuJoCo),
``missions.aerial_grasp.run`` in this process (MAVSDK for the flight, python-can socketcand and
dynamixel-sdk on the pty for the arm)."""

from __future__ import annotations

import json
import math
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
from click.testing import CliRunner

from atdm_sitl.cli import main as cli
from atdm_sitl.frames import nwu_to_ned, rot_nwu_flu_to_ned_frd
from atdm_sitl.missions import aerial_grasp as ag
from atdm_sitl.missions.common import url_for_instance
from atdm_sitl.plant.mjcf import SceneOptions
from atdm_sitl.plant.plant import Plant
from atdm_sitl.rotations import matrix_from_euler_zyx, to_matrix
from atdm_sitl.scenarios.scenario import ScenarioError, load_scenario, parse_scenario

TUNING = ag.GraspTuning()
GOOD = {
    "objects": [
        {"name": "box", "half_size_m": [0.015, 0.04, 0.04], "position_ned_m": [5.0, 0.0, -1.04], "mass_kg": 0.1}
    ],
    "fixtures": [{"name": "ped", "half_size_m": [0.15, 0.15, 0.5], "position_ned_m": [5.0, 0.0, -0.5]}],
    "pick": {"object": "box"},
    "place": {"position_ned_m": [0.0, 5.0, -1.04]},
}


def test_packaged_scenario_converts_ned_to_the_mujoco_world(vehicle):
    sc = load_scenario("grasp")
    assert sc.pick.name == "box" and sc.sensors.gps.fix_type == 6 and sc.sensors.gps.eph_final_m < 0.05
    assert sc.apply_to(vehicle).gripper.finger_travel_m == pytest.approx(0.10)
    assert vehicle.gripper.finger_travel_m == pytest.approx(0.04)  # the vehicle file itself is unchanged
    ((name, _half, pos_nwu, mass),) = sc.scene_objects()
    assert name == "box" and mass == pytest.approx(0.1)
    assert pos_nwu == pytest.approx((5.0, 0.0, 1.025))  # 5 m north, 1.025 m up
    east = {f[0]: f[2] for f in sc.scene_fixtures()}["place_pedestal"]
    assert east == pytest.approx((0.0, -5.0, 0.5))  # east is -y in NWU
    # The box rests on its pedestal in MuJoCo: it does not move in 0.5 s.
    p = Plant(vehicle, scene=SceneOptions(objects=sc.scene_objects(), fixtures=sc.scene_fixtures()))
    z0 = float(p.data.body("box").xpos[2])
    p.step(500)
    assert float(p.data.body("box").xpos[2]) == pytest.approx(z0, abs=1e-3)
    # The pedestals' friction governs their contacts (priority), so the box slides when a finger pushes it.
    ped = p.model.geom("pick_pedestal")
    assert float(ped.friction[0]) == pytest.approx(0.3) and int(ped.priority[0]) == 2
    assert ag.expected_grip_opening(2 * sc.pick.half_size_m[0], sc.apply_to(vehicle)) == pytest.approx(0.18)
    ag.check_graspable(sc.pick, sc.apply_to(vehicle))
    with pytest.raises(ag.MissionError, match="margin"):  # the vehicle file's 52 mm hand and a 30 mm box
        ag.check_graspable(sc.pick, vehicle)


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda r: r["objects"][0].update(colour="red"), "unknown key(s) colour"),
        (lambda r: r["pick"].update(object="ball"), "no object 'ball'"),
        (lambda r: r["objects"][0].update(position_ned_m=[5.0, 0.0, 0.5]), "below the ground"),
        (lambda r: r["objects"][0].update(mass_kg=-1), "mass_kg: must be > 0"),
        (lambda r: r["objects"][0].update(half_size_m=[0.1, 0.1]), "list of three numbers"),
        (lambda r: r.pop("place"), "missing place"),
        (lambda r: r.update(sensors={"gps": {"eph_finl_m": 0.1}}), "unknown key(s) eph_finl_m"),
        (lambda r: r.update(sensors={"gps": {"fix_type": 6.5}}), "fix_type: must be an integer"),
        (lambda r: r["fixtures"].append(dict(r["fixtures"][0])), "duplicate box name(s) ped"),
        (lambda r: r.update(vehicle={"gripper": {"finger_travl_m": 0.1}}), "unknown key(s) finger_travl_m"),
        (lambda r: r.update(vehicle={"rotors": {}}), "unknown key(s) rotors"),
        (lambda r: r["objects"][0].update(friction=0.5), "unknown key(s) friction"),
        (lambda r: r["fixtures"][0].update(friction=-0.5), "friction: must be > 0"),
    ],
)
def test_scenario_mistakes_are_usage_errors_naming_the_key(mutate, needle):
    raw = json.loads(json.dumps(GOOD))
    mutate(raw)
    with pytest.raises(ScenarioError, match=None) as err:
        parse_scenario(raw, "test.toml")
    assert needle in str(err.value)


def test_run_refuses_a_bad_scenario_with_exit_code_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[pick]\nobject = 'box'\n")
    r = CliRunner().invoke(cli, ["run", "--scenario", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "missing objects, place" in r.output
    r = CliRunner().invoke(cli, ["run", "--can-log", str(tmp_path / "x.blf"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--can-log needs --can" in r.output


def test_arm_geometry_matches_the_mujoco_end_effector(vehicle):
    plant = Plant(vehicle, "atdm", fix_uav=True)
    geo = ag.grasp_arm(vehicle)
    rng = np.random.default_rng(3)
    lo, hi = np.array(vehicle.arm.joints.lower_rad), np.array(vehicle.arm.joints.upper_rad)
    d = plant.data
    uav = plant.model.body("uav")
    for _ in range(5):
        th = rng.uniform(lo, hi)
        # tilt and move the (welded) UAV so the attitude path is exercised too
        plant.model.body_quat[uav.id] = np.array([math.cos(0.2), 0.05, math.sin(0.2) * 0.5, 0.3])
        plant.model.body_quat[uav.id] /= np.linalg.norm(plant.model.body_quat[uav.id])
        plant.set_arm_angles(th)
        mujoco.mj_forward(plant.model, d)
        r_ned_frd = rot_nwu_flu_to_ned_frd(to_matrix(d.body("uav").xquat))
        model_tip = geo.tip_ned(th, nwu_to_ned(d.body("uav").xpos), r_ned_frd)
        assert model_tip == pytest.approx(nwu_to_ned(d.site("end_effector").xpos), abs=1e-6)
        # The put-down's level check: the hand's axis (palm to tips) against the body's down axis.
        axis = d.site("end_effector").xpos - d.geom("palm").xpos
        down = -d.body("uav").xmat.reshape(3, 3)[:, 2]
        tilt = math.acos(float(axis @ down) / float(np.linalg.norm(axis)))
        assert geo.hand_tilt_rad(th) == pytest.approx(tilt, abs=1e-6)
    assert geo.hand_tilt_rad(TUNING.nominal_rad) == pytest.approx(0.0, abs=1e-6)  # the nominal hand: vertical


def test_ik_compensates_the_hover_wander_within_the_limits(vehicle):
    """In the arm's plane (forward/down, where the fingers close) the tips are put on target to the
    millimetre; sideways (only the wrist's bending direction moves them, weakly) the error shrinks."""
    geo = ag.grasp_arm(vehicle)
    rng = np.random.default_rng(5)
    vehicle_ned = np.array([1.0, 2.0, -2.0])
    home_tip = geo.tip_ned(TUNING.nominal_rad, vehicle_ned, np.eye(3))
    for _ in range(20):
        pitch, yaw = rng.normal(0, math.radians(3), 2)  # in-plane: pitch, and yaw (the plane turns with it)
        r = matrix_from_euler_zyx(0.0, pitch, yaw)
        fwd = r @ np.array([1.0, 0.0, 0.0])
        target = (
            geo.tip_ned(TUNING.nominal_rad, vehicle_ned, r)
            + rng.uniform(-0.05, 0.05) * fwd
            + np.array([0, 0, rng.uniform(-0.05, 0.05)])
        )
        th, residual = geo.solve(target, vehicle_ned, r, TUNING.nominal_rad, iterations=60)
        assert np.all(th >= geo.lower - 1e-12) and np.all(th <= geo.upper + 1e-12)
        assert residual < 2e-3
        assert float(np.linalg.norm(geo.tip_ned(th, vehicle_ned, r) - target)) == pytest.approx(residual, abs=1e-9)
    for _ in range(10):  # sideways wander (roll, lateral offset): the error shrinks, the wrist's
        # bending direction stays within the script's narrower limit (the hover does the rest)
        r = matrix_from_euler_zyx(rng.normal(0, math.radians(2)), 0.0, 0.0)
        target = home_tip + np.array([0.0, rng.uniform(-0.03, 0.03), 0.0])
        before = float(np.linalg.norm(geo.tip_ned(TUNING.nominal_rad, vehicle_ned, r) - target))
        th, residual = geo.solve(target, vehicle_ned, r, TUNING.nominal_rad, iterations=60)
        assert residual < 0.8 * before + 1e-3
        assert abs(th[1]) <= TUNING.wrist_direction_limit_rad + 1e-12
    # Out of reach (2 m below): the angles stay within the limits and the residual says so.
    th, residual = geo.solve(home_tip + np.array([0, 0, 2.0]), vehicle_ned, np.eye(3), TUNING.nominal_rad)
    assert residual > 1.0 and np.all(th >= geo.lower - 1e-12) and np.all(th <= geo.upper + 1e-12)


def _start_session(tmp_path, instance: int, seed: int):
    """The simulator with the plant's truth recorded (tests/support/grasp_session.py) in its own process."""
    out = tmp_path / f"run{instance}"
    proc = subprocess.Popen(
        [
            sys.executable,
            str(Path(__file__).parent / "support" / "grasp_session.py"),
            "--instance",
            str(instance),
            "--out",
            str(out),
            "--seed",
            str(seed),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    return out, proc


def _stop_session(proc, timeout_s: float = 30.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
        raise
    finally:  # a failed test's traceback keeps proc alive, and with it the pipe
        proc.stdout.close()


#: Seeds of the end-to-end flight: one in CI (a flight takes ~1 min of wall time on 2 cores);
#: ATDM_GRASP_SEEDS="0,1,2,3,4" for the repeatability runs (README, Known limits: the measured set).
GRASP_SEEDS = [int(x) for x in os.environ.get("ATDM_GRASP_SEEDS", "0").split(",") if x.strip()]


@pytest.mark.parametrize("seed", GRASP_SEEDS)
def test_aerial_grasp_carries_the_box_to_the_place_pedestal(tmp_path, seed):
    """Ground truth from MuJoCo (the plant side records the box, not the script): the box rose off the
    pick pedestal, was in the air between the pedestals, ended upright on the place pedestal within
    the scenario's tolerance, and the vehicle landed near home and disarmed (fly() returns only then).
    A failed flight keeps its session directory (truth.npz, trace.pkl) for
    ``bench/grasp_decomposition.py --replay DIR``."""
    out, proc = _start_session(tmp_path, 73, seed)
    try:
        buses = out / "buses.json"
        deadline = time.monotonic() + 30
        while not buses.exists():
            assert time.monotonic() < deadline and proc.poll() is None, "the run wrote no buses.json"
            time.sleep(0.2)
        scenario = load_scenario("grasp")
        trace: list = []
        try:
            result = ag.run(scenario, buses, url_for_instance(73), timeout_s=90.0, trace=trace)
        finally:  # for bench/grasp_decomposition.py --replay DIR
            with open(out / "trace.pkl", "wb") as f:
                pickle.dump(trace, f)
    finally:
        _stop_session(proc)
    summary = json.loads((out / "summary.json").read_text())
    # Lockstep held: a stuck flight stack misses hundreds of replies. On an overloaded 2-core machine
    # a reply can miss its 0.25 s wall deadline about once in 20 flights (measured), which runs one
    # 4 ms tick on held controls; the grasp itself is judged on MuJoCo truth below.
    assert summary["lockstep_timeouts"] <= 2
    truth = np.load(out / "truth.npz")
    box, uav = truth["object_ned_m"], truth["uav_ned_m"]
    start = np.array(scenario.pick.position_ned_m)
    place = np.array(scenario.place_position_ned_m)
    assert box[0] == pytest.approx(start, abs=2e-3)
    # Lifted: while the box is more than 1 m from both pedestals it is in the hand, > 0.3 m off the
    # ground (dropped, it would lie at 0.015-0.025 m).
    away = (np.linalg.norm((box - start)[:, :2], axis=1) > 1.0) & (np.linalg.norm((box - place)[:, :2], axis=1) > 1.0)
    assert away.sum() > 10, "the box never left the pick pedestal"
    assert float(np.min(-box[away, 2])) > 0.3
    assert float(np.max(start[2] - box[:, 2])) > TUNING.lift_height_m * 0.8  # raised off the pick pedestal
    # Placed: on the place pedestal, within the tolerance, upright.
    assert float(np.linalg.norm((box[-1] - place)[:2])) < scenario.place_tolerance_m, box[-1]
    assert box[-1][2] == pytest.approx(place[2], abs=0.01)
    up = to_matrix(truth["object_quat_wxyz_nwu"][-1])[:, 2]
    assert up[2] > 0.95
    # Landed near home (true position; the script's own figure too) and on its gear.
    assert float(np.linalg.norm(uav[-1][:2])) < 1.0
    assert result.landed_distance_from_home_m < 1.0
    assert abs(result.grip_opening - result.expected_grip_opening) < TUNING.hold_tolerance
