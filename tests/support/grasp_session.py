"""Test helper (not collected): ``atdm-sitl run --autopilot embedded --scenario S --can`` with the
plant's ground truth recorded — what the aerial-grasp test asserts on.

Run as a script in its own process (the simulator must not share a GIL with the MAVSDK script under
test)::

    python tests/support/grasp_session.py --instance 73 --out DIR [--scenario grasp] [--seed 0]

It builds the same session as the CLI (``atdm_sitl.cli.run``: the scenario's objects, fixtures,
sensor overrides and gripper), and its observer (:class:`atdm_sitl.sim.truth_log.TruthLog`) samples,
every :data:`SAMPLE_PERIOD_US` of simulation time, straight from MuJoCo: the pick object's centre and orientation, the UAV's centre of
mass and orientation, the finger tips (``end_effector`` site) and the gripper opening. The run ends on
SIGTERM (like the CLI: summary.json written); then ``DIR/truth.npz`` holds the samples (arrays
``time_s``, ``object_ned_m``, ``object_quat_wxyz_nwu``, ``uav_ned_m``, ``uav_quat_wxyz_nwu``,
``tip_ned_m``, ``finger_m``, ``time_us``, ``joint_angles_rad`` (th1..th4 from the hinges, what the drives'
reports are compared with), ``pad_left_ned_m``/``pad_right_ned_m`` (the finger pads' centres),
``com_ned_m`` (the whole vehicle's centre of mass)). Nothing of it reaches the flight stack or the
script; bench/grasp_decomposition.py compares it with what the script saw.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from atdm_sitl.sim.truth_log import SAMPLE_PERIOD_US, TruthLog

__all__ = ["SAMPLE_PERIOD_US", "TruthLog", "main"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instance", type=int, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scenario", default="grasp")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=600.0)
    args = ap.parse_args(argv)

    from atdm_sitl.scenarios.scenario import load_scenario
    from atdm_sitl.signals import sigterm_as_interrupt
    from atdm_sitl.sim.options import RunOptions
    from atdm_sitl.sim.session import Session
    from atdm_sitl.vehicle.loader import load_vehicle

    sc = load_scenario(args.scenario)
    options = RunOptions(
        autopilot="embedded",
        out_dir=args.out,
        instance=args.instance,
        duration_s=args.duration,
        seed=args.seed,
        objects=sc.scene_objects(),
        fixtures=sc.scene_fixtures(),
        sensors=sc.sensors,
        can=True,
        # Not pinned: "auto" puts the simulation and the flight stack on the machine's
        # last core, which every other session on a shared CI box picks too; stacked
        # there, the flight stack missed lockstep deadlines and the arm's CAN/TTL replies
        # (answered in simulation time) came > 0.4 s late (measured, 2 cores).
        lockstep_cpu="none",
    )
    truth = TruthLog(sc.pick.name)
    with sigterm_as_interrupt(), Session(options, sc.apply_to(load_vehicle()), observers=[truth]) as session:
        summary = session.run()
    truth.save(args.out / "truth.npz")
    print(f"ended by {summary.ended_by}: sim {summary.sim_time_s:.1f} s, {len(truth.rows['time_s'])} samples")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
