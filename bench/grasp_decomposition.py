#!/usr/bin/env python3
"""Aerial grasp: where the finger tips really are vs where the script believes they are, decomposed.

Flies the grasp mission (``missions.aerial_grasp.run``, MAVSDK + CAN, in this process) against a
simulator session that records the plant's truth (``tests/support/grasp_session.py``, its own process), with
the script's trace (:class:`atdm_sitl.missions.grasp_tracker.TraceSample`: the estimate it received
and the joint angles the drives reported, every tick of its arm loop). Then, at each event (the
touches, the gripper closed) and averaged over the hover before it, it prints the tip error the
script had, split into

    (a) position: estimated vehicle position - true (the IMU/body origin; the COM of the whole vehicle too)
    (b) attitude: R_used - R_true applied to the tips' body offset (R_used: what the script uses,
        heading only by default), and the estimated roll/pitch/yaw - true
    (c) joints: R_true (FK(reported angles) - FK(true angles)), and the angles themselves
    (d) model: FK(true angles, true pose) - the true end_effector site; the pads' midpoint - site
    (e) mount/IMU offsets: the script's mount vs MuJoCo's frame 0, the IMU site vs the body origin

(a) + (b) + (c) + (d) add up to the total (script's tip estimate - true tip) exactly. Ground truth
stays on the plant side; nothing of it reaches the script during the flight.

    .venv/bin/python bench/grasp_decomposition.py [--seed 0] [--instance 57] [--out DIR] [--tilt]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import pickle
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _euler_deg(r: np.ndarray) -> np.ndarray:
    """ZYX roll, pitch, yaw (deg) of a body FRD -> NED rotation."""
    roll = math.atan2(r[2, 1], r[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    yaw = math.atan2(r[1, 0], r[0, 0])
    return np.degrees([roll, pitch, yaw])


def static_offsets(vehicle) -> dict[str, float]:
    """(e): the script's arm mount and IMU assumptions vs the MuJoCo model built from the vehicle file."""
    import mujoco

    from atdm_sitl.frames import nwu_to_ned, rot_nwu_flu_to_ned_frd
    from atdm_sitl.missions.aerial_grasp import grasp_arm
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.rotations import to_matrix

    p = Plant(vehicle, "atdm", fix_uav=True)
    mujoco.mj_forward(p.model, p.data)
    d = p.data
    geo = grasp_arm(vehicle)
    r = rot_nwu_flu_to_ned_frd(to_matrix(d.body("uav").xquat))
    uav = nwu_to_ned(d.body("uav").xpos)
    # Frame 0 of the chain is the parent of link1 (its first MD-H body).
    link1 = p.model.body(vehicle.arm.links[0].name)
    f0 = p.model.body(int(link1.parentid[0]))
    f0_frd = r.T @ (nwu_to_ned(d.body(f0.id).xpos) - uav)
    f0_rot = r.T @ (np.diag([1.0, -1.0, -1.0]) @ d.xmat[f0.id].reshape(3, 3))  # frame 0 axes in FRD
    imu_frd = r.T @ (nwu_to_ned(d.site("imu").xpos) - uav)
    com_frd = r.T @ (nwu_to_ned(d.xipos[p.model.body("uav").id]) - uav)
    return {
        "mount_position_error_mm": float(np.linalg.norm(geo.mount_frd - f0_frd)) * 1e3,
        "mount_rotation_error_deg": math.degrees(
            math.acos(max(-1.0, min(1.0, (np.trace(geo.r_frd_0.T @ f0_rot) - 1) / 2)))
        ),
        "imu_from_body_origin_mm": float(np.linalg.norm(imu_frd)) * 1e3,
        "uav_body_com_from_origin_mm": float(np.linalg.norm(com_frd)) * 1e3,
    }


def _used(s, use_estimated_tilt: bool) -> np.ndarray:
    """The attitude the script used at that tick (heading only unless use_estimated_tilt)."""
    from atdm_sitl.rotations import to_matrix, yaw_matrix

    r_est = to_matrix(s.quat_wxyz_ned_frd)
    if use_estimated_tilt:
        return r_est
    return yaw_matrix(math.atan2(r_est[1, 0], r_est[0, 0]))


def decompose(truth, trace, geo, use_estimated_tilt: bool) -> list[dict]:
    """Per event of the trace: the error terms (m, NED) at that instant and averaged over the 1 s before."""
    from atdm_sitl.frames import rot_nwu_flu_to_ned_frd
    from atdm_sitl.rotations import to_matrix

    t_truth = truth["time_us"]

    def terms(s) -> dict:
        i = int(np.argmin(np.abs(t_truth - s.time_us)))
        r_true = rot_nwu_flu_to_ned_frd(to_matrix(truth["uav_quat_wxyz_nwu"][i]))
        r_est = to_matrix(s.quat_wxyz_ned_frd)
        r_used = _used(s, use_estimated_tilt)
        q_true = truth["joint_angles_rad"][i]
        p_true = truth["uav_ned_m"][i]
        tip_true = truth["tip_ned_m"][i]
        b_rep, b_true = geo.tip_body_frd(s.angles_rad), geo.tip_body_frd(q_true)
        est_tip = s.position_ned_m + r_used @ b_rep
        out = {
            "dt_ms": (t_truth[i] - s.time_us) * 1e-3,
            "total": est_tip - tip_true,
            "a_position": s.position_ned_m - p_true,
            "a_position_vs_vehicle_com": s.position_ned_m - truth["com_ned_m"][i],
            "b_attitude": (r_used - r_true) @ b_rep,
            "c_joints": r_true @ (b_rep - b_true),
            "d_model": p_true + r_true @ b_true - tip_true,
            "pads_mid_minus_site": 0.5 * (truth["pad_left_ned_m"][i] + truth["pad_right_ned_m"][i]) - tip_true,
            "euler_est_deg": _euler_deg(r_est),
            "euler_true_deg": _euler_deg(r_true),
            "angles_reported_rad": np.asarray(s.angles_rad),
            "angles_true_rad": q_true,
            "tip_target": s.tip_target_ned_m,
            "tip_true": tip_true,
            "hand_on_object_n": truth["hand_on_object_n"][i],
            "hand_on_fixture_n": truth["hand_on_fixture_n"][i],
        }
        return out

    events = []
    for k, s in enumerate(trace):
        if s.event == "track":
            continue
        now = terms(s)
        before = [terms(x) for x in trace[max(0, k - 20) : k] if x.event == "track" and s.time_us - x.time_us < 1.0e6]
        mean = {key: np.mean([b[key] for b in before], axis=0) for key in now if before}
        events.append({"event": s.event, "time_s": s.time_us * 1e-6, "now": now, "mean_1s_before": mean})
    return events


def _fmt(v) -> str:
    v = np.atleast_1d(np.asarray(v, dtype=float))
    return "[" + ", ".join(f"{x:+8.4f}" for x in v) + "]"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--instance", type=int, default=57)
    ap.add_argument("--out", type=Path, default=None, help="session directory (default: a temporary one)")
    ap.add_argument("--tilt", action="store_true", help="the script uses the estimated roll/pitch too")
    ap.add_argument("--timeout", type=float, default=90.0)
    ap.add_argument("--replay", type=Path, default=None, metavar="DIR", help="report on a recorded flight, do not fly")
    ap.add_argument("-v", "--verbose", action="store_true")
    ap.add_argument("--t0", type=float, default=0.0, help="timeline from (s)")
    ap.add_argument("--t1", type=float, default=1e9, help="timeline to (s)")
    ap.add_argument("--timeline", type=int, default=0, metavar="N", help="print every N-th tick of the trace")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(asctime)s %(message)s")

    from atdm_sitl.errors import AtdmError
    from atdm_sitl.missions import aerial_grasp as ag
    from atdm_sitl.missions.common import MissionError, url_for_instance
    from atdm_sitl.scenarios.scenario import load_scenario
    from atdm_sitl.vehicle.loader import load_vehicle

    scenario = load_scenario("grasp")
    vehicle = scenario.apply_to(load_vehicle())
    print("(e) static offsets:", json.dumps({k: round(v, 4) for k, v in static_offsets(vehicle).items()}))

    if args.replay is not None:  # a second look at a recorded flight
        out = args.replay
        with open(out / "trace.pkl", "rb") as f:
            trace = pickle.load(f)
        report(np.load(out / "truth.npz"), trace, ag.grasp_arm(vehicle), args)
        return 0
    out = args.out or Path(tempfile.mkdtemp(prefix="grasp_decomp_"))
    proc = subprocess.Popen(
        [
            sys.executable,
            str(ROOT / "tests" / "support" / "grasp_session.py"),
            "--instance",
            str(args.instance),
            "--out",
            str(out),
            "--seed",
            str(args.seed),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    trace: list = []
    t0 = time.monotonic()
    outcome = "ok"
    result = None
    try:
        deadline = time.monotonic() + 60
        while not (out / "buses.json").exists():
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("the session wrote no buses.json")
            time.sleep(0.2)
        try:
            result = ag.run(
                scenario,
                out / "buses.json",
                url_for_instance(args.instance),
                timeout_s=args.timeout,
                use_estimated_tilt=args.tilt,
                trace=trace,
            )
        except (MissionError, AtdmError) as exc:
            outcome = f"{type(exc).__name__}: {exc}"
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    wall = time.monotonic() - t0
    truth = np.load(out / "truth.npz")
    with open(out / "trace.pkl", "wb") as f:  # for a second look without flying again
        pickle.dump(trace, f)
    print(f"mission: {outcome}  ({wall:.0f} s wall, session in {out})")
    if result is not None:
        print("result:", result)
    report(truth, trace, ag.grasp_arm(vehicle), args)
    return 0


def report(truth, trace, geo, args) -> None:
    for ev in decompose(truth, trace, geo, args.tilt):
        print(f"\n== {ev['event']} at t = {ev['time_s']:.2f} s (truth sample {ev['now']['dt_ms']:+.1f} ms away)")
        for label, d in (("now", ev["now"]), ("mean over 1 s before", ev["mean_1s_before"])):
            if not d:
                continue
            print(f"  -- {label} (NED, m)")
            for key in (
                "total",
                "a_position",
                "a_position_vs_vehicle_com",
                "b_attitude",
                "c_joints",
                "d_model",
                "pads_mid_minus_site",
            ):
                print(f"    {key:28s} {_fmt(d[key])}")
            print(f"    {'euler est (r,p,y deg)':28s} {_fmt(d['euler_est_deg'])}")
            print(f"    {'euler true (r,p,y deg)':28s} {_fmt(d['euler_true_deg'])}")
            print(f"    {'angles reported (rad)':28s} {_fmt(d['angles_reported_rad'])}")
            print(f"    {'angles true (rad)':28s} {_fmt(d['angles_true_rad'])}")
            print(f"    {'tip target':28s} {_fmt(d['tip_target'])}")
            print(f"    {'tip true':28s} {_fmt(d['tip_true'])}")
            print(f"    {'hand on object/fixture (N)':28s} {_fmt([d['hand_on_object_n'], d['hand_on_fixture_n']])}")
    if args.timeline:
        print(
            "\ntimeline: t, event, target, tips (script: reported angles), tips (script: commanded angles), "
            "true tips; commanded vs reported angles"
        )
        for s in [x for x in trace if args.t0 <= x.time_us * 1e-6 <= args.t1][:: args.timeline]:
            i = int(np.argmin(np.abs(truth["time_us"] - s.time_us)))
            r = _used(s, args.tilt)
            print(
                f"{s.time_us * 1e-6:7.2f} {s.event:6s} {_fmt(s.tip_target_ned_m)} {_fmt(s.position_ned_m + r @ geo.tip_body_frd(s.angles_rad))} "
                f"{_fmt(s.position_ned_m + r @ geo.tip_body_frd(s.command_rad))} {_fmt(truth['tip_ned_m'][i])} "
                f"{_fmt(s.command_rad[:3])} {_fmt(s.angles_rad[:3])}"
            )
    box = truth["object_ned_m"]
    print(
        f"\nbox: start {np.round(box[0], 3).tolist()} end {np.round(box[-1], 3).tolist()}, "
        f"highest {-box[:, 2].min():.3f} m; vehicle end {np.round(truth['uav_ned_m'][-1], 2).tolist()}"
    )


if __name__ == "__main__":
    raise SystemExit(main())
