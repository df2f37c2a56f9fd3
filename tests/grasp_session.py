"""Test helper (not collected): ``atdm-sitl run --autopilot embedded --scenario S --can`` with the
plant's ground truth recorded — what the aerial-grasp test asserts on.

Run as a script in its own process (the simulator must not share a GIL with the MAVSDK script under
test)::

    python tests/grasp_session.py --instance 73 --out DIR [--scenario grasp] [--seed 0]

It builds the same session as the CLI (``atdm_sitl.cli.run``: the scenario's objects, fixtures,
sensor overrides and gripper), and its ``on_tick`` samples, every :data:`SAMPLE_PERIOD_US` of
simulation time, straight from MuJoCo: the pick object's centre and orientation, the UAV's centre of
mass and orientation, the finger tips (``end_effector`` site) and the gripper opening. The run ends on
SIGTERM (like the CLI: summary.json written); then ``DIR/truth.npz`` holds the samples (arrays
``time_s``, ``object_ned_m``, ``object_quat_wxyz_nwu``, ``uav_ned_m``, ``uav_quat_wxyz_nwu``,
``tip_ned_m``, ``finger_m``). Nothing of it reaches the flight stack or the script.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

#: 50 Hz of simulation time: enough to see a lift, a carry and a fall.
SAMPLE_PERIOD_US = 20_000


class TruthLog:
    """on_tick hook: ground truth of one object and the vehicle, decimated to SAMPLE_PERIOD_US."""

    def __init__(self, object_name: str) -> None:
        self.name = object_name
        self.next_us = 0
        self.rows: dict[str, list] = {k: [] for k in ("time_s", "object_ned_m", "object_quat_wxyz_nwu", "uav_ned_m",
                                                       "uav_quat_wxyz_nwu", "tip_ned_m", "finger_m")}

    def __call__(self, plant) -> None:
        from atdm_sitl.frames import nwu_to_ned

        if plant.time_us < self.next_us:
            return
        self.next_us = plant.time_us + SAMPLE_PERIOD_US
        d = plant.data
        ob, uav = d.body(self.name), d.body("uav")
        r = self.rows
        r["time_s"].append(plant.time_s)
        r["object_ned_m"].append(nwu_to_ned(ob.xpos))
        r["object_quat_wxyz_nwu"].append(np.array(ob.xquat))
        r["uav_ned_m"].append(nwu_to_ned(uav.xpos))
        r["uav_quat_wxyz_nwu"].append(np.array(uav.xquat))
        r["tip_ned_m"].append(nwu_to_ned(d.site("end_effector").xpos))
        r["finger_m"].append(float(d.joint("finger_left").qpos[0]))

    def save(self, path: Path) -> None:
        np.savez(path, **{k: np.array(v, dtype=float) for k, v in self.rows.items()})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instance", type=int, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scenario", default="grasp")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=600.0)
    args = ap.parse_args(argv)

    from atdm_sitl.recording.signals import sigterm_as_interrupt
    from atdm_sitl.scenarios.scenario import load_scenario
    from atdm_sitl.sim.runner import RunOptions, run_session
    from atdm_sitl.vehicle.config import load_vehicle

    sc = load_scenario(args.scenario)
    options = RunOptions(autopilot="embedded", out_dir=args.out, instance=args.instance, duration_s=args.duration,
                         seed=args.seed, objects=sc.scene_objects(), fixtures=sc.scene_fixtures(),
                         sensors=sc.sensors, can=True)
    truth = TruthLog(sc.pick.name)
    with sigterm_as_interrupt():
        summary = run_session(options, sc.apply_to(load_vehicle()), on_tick=truth)
    truth.save(args.out / "truth.npz")
    print(f"ended by {summary.ended_by}: sim {summary.sim_time_s:.1f} s, {len(truth.rows['time_s'])} samples")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
