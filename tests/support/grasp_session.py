"""Test helper (not collected): ``atdm-sitl run --autopilot embedded --scenario S --can`` with the
plant's ground truth recorded — what the aerial-grasp test asserts on.

Run as a script in its own process (the simulator must not share a GIL with the MAVSDK script under
test)::

    python tests/support/grasp_session.py --instance 73 --out DIR [--scenario grasp] [--seed 0]

It builds the same session as the CLI (``atdm_sitl.cli.run``: the scenario's objects, fixtures,
sensor overrides and gripper), and its observer's ``on_tick`` samples, every :data:`SAMPLE_PERIOD_US` of
simulation time, straight from MuJoCo: the pick object's centre and orientation, the UAV's centre of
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

import numpy as np

#: 100 Hz of simulation time: enough to see a lift, a carry and a fall, and to match the script's
#: 20 Hz samples of the estimate to within 5 ms (the hover moves < 1 mm in that time).
SAMPLE_PERIOD_US = 10_000


class TruthLog:
    """A session observer: ground truth of one object and the vehicle after every tick, decimated to
    SAMPLE_PERIOD_US.

    Each sample copies MuJoCo's arrays by index (names resolved once) and converts NWU to NED when
    saved, all rows at once: at 100 samples per simulated second the observer runs beside a session
    many times faster than real time, and name look-ups and per-contact objects each sample cost a
    sizeable part of the plant's own step."""

    #: Rows kept in MuJoCo's NWU world frame while sampling, saved in NED.
    _NED_ROWS = ("object_ned_m", "uav_ned_m", "tip_ned_m", "pad_left_ned_m", "pad_right_ned_m", "com_ned_m")

    def __init__(self, object_name: str) -> None:
        self.name = object_name
        self.next_us = 0
        self.rows: dict[str, list] = {
            k: []
            for k in (
                "time_s",
                "object_ned_m",
                "object_quat_wxyz_nwu",
                "uav_ned_m",
                "uav_quat_wxyz_nwu",
                "tip_ned_m",
                "finger_m",
                "time_us",
                "joint_angles_rad",
                "pad_left_ned_m",
                "pad_right_ned_m",
                "com_ned_m",
                "hand_on_object_n",
                "hand_on_fixture_n",
            )
        }
        self._ids: dict | None = None
        self._force = np.zeros(6)

    def _resolve(self, plant) -> dict:
        """Indices of everything sampled, and the geom masks of the hand, the object and the fixtures."""
        import mujoco

        m = plant.model
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(m.ngeom)]
        object_id = m.body(self.name).id
        hand = np.array(
            [n in ("palm", "finger_left_pad", "finger_right_pad") or n.startswith("link") for n in names], dtype=bool
        )
        return {
            "object": object_id,
            "uav": m.body("uav").id,
            "tip": m.site("end_effector").id,
            "finger_qpos": int(m.joint("finger_left").qposadr[0]),
            "pad_left": m.geom("finger_left_pad").id,
            "pad_right": m.geom("finger_right_pad").id,
            "hand": hand,
            "object_geoms": np.asarray(m.geom_bodyid) == object_id,
            "fixtures": np.array([n.endswith("pedestal") for n in names], dtype=bool),
        }

    def on_tick(self, plant) -> None:
        if plant.time_us < self.next_us:
            return
        self.next_us = plant.time_us + SAMPLE_PERIOD_US
        if self._ids is None:
            self._ids = self._resolve(plant)
        ids, d, r = self._ids, plant.data, self.rows
        xpos, xquat, geom_xpos = d.xpos, d.xquat, d.geom_xpos
        r["time_s"].append(plant.time_s)
        r["object_ned_m"].append(xpos[ids["object"]].copy())
        r["object_quat_wxyz_nwu"].append(xquat[ids["object"]].copy())
        r["uav_ned_m"].append(xpos[ids["uav"]].copy())
        r["uav_quat_wxyz_nwu"].append(xquat[ids["uav"]].copy())
        r["tip_ned_m"].append(d.site_xpos[ids["tip"]].copy())
        r["finger_m"].append(float(d.qpos[ids["finger_qpos"]]))
        r["time_us"].append(plant.time_us)
        r["joint_angles_rad"].append(plant.arm_state().angles_rad)
        r["pad_left_ned_m"].append(geom_xpos[ids["pad_left"]].copy())
        r["pad_right_ned_m"].append(geom_xpos[ids["pad_right"]].copy())
        r["com_ned_m"].append(d.subtree_com[ids["uav"]].copy())
        on_object, on_fixture = self._hand_contacts(plant)
        r["hand_on_object_n"].append(on_object)
        r["hand_on_fixture_n"].append(on_fixture)

    def _hand_contacts(self, plant) -> tuple[float, float]:
        """Total normal force (N) of the hand's geoms (palm, pads, link 7) on the object and on the fixtures."""
        import mujoco

        m, d = plant.model, plant.data
        if d.ncon == 0:
            return 0.0, 0.0
        ids = self._ids
        assert ids is not None  # resolved by on_tick
        pairs = np.asarray(d.contact.geom)
        hand, obj, fixtures = ids["hand"], ids["object_geoms"], ids["fixtures"]
        on_object = on_fixture = 0.0
        for i in np.flatnonzero(hand[pairs].any(axis=1)):
            g1, g2 = int(pairs[i, 0]), int(pairs[i, 1])
            if obj[g1] or obj[g2]:
                mujoco.mj_contactForce(m, d, int(i), self._force)
                on_object += float(self._force[0])
            elif fixtures[g1] or fixtures[g2]:
                mujoco.mj_contactForce(m, d, int(i), self._force)
                on_fixture += float(self._force[0])
        return on_object, on_fixture

    def save(self, path: Path) -> None:
        from atdm_sitl.frames import nwu_to_ned

        out = {k: np.array(v, dtype=float) for k, v in self.rows.items()}
        for k in self._NED_ROWS:
            if len(out[k]):
                out[k] = nwu_to_ned(out[k])
        np.savez(path, **out)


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
