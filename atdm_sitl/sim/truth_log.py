"""A session observer that records the plant's ground truth: the vehicle, the finger tips and pads, the
arm's joint angles and, when named, one free object and the hand's contact forces on it.

Every :data:`SAMPLE_PERIOD_US` of simulation time ``on_tick`` samples straight from MuJoCo (arrays
``time_s``, ``time_us``, ``uav_ned_m``, ``uav_quat_wxyz_nwu``, ``com_ned_m`` (the whole vehicle's
centre of mass), ``tip_ned_m`` (the ``end_effector`` site), ``finger_m``, ``joint_angles_rad``
(th1..th4 from the hinges), ``pad_left_ned_m``/``pad_right_ned_m`` (the finger pads' centres); with
an object also ``object_ned_m``, ``object_quat_wxyz_nwu``, ``hand_on_object_n`` and
``hand_on_fixture_n``). Nothing of it reaches the flight stack or a mission script: it is what a
mission's outcome is judged on (:mod:`atdm_sitl.campaign.jobs`, tests/test_aerial_grasp.py) and what
bench/grasp_decomposition.py compares with what the script saw.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: 100 Hz of simulation time: enough to see a lift, a carry and a fall, and to match the script's
#: 20 Hz samples of the estimate to within 5 ms (the hover moves < 1 mm in that time).
SAMPLE_PERIOD_US = 10_000


class TruthLog:
    """A session observer: ground truth of the vehicle (and of ``object_name``'s box when given) after
    every tick, decimated to SAMPLE_PERIOD_US."""

    def __init__(self, object_name: str | None = None) -> None:
        self.name = object_name
        self.next_us = 0
        keys: tuple[str, ...] = ("object_ned_m", "object_quat_wxyz_nwu") if object_name else ()
        keys += (
            "uav_ned_m",
            "uav_quat_wxyz_nwu",
            "tip_ned_m",
            "finger_m",
            "time_us",
            "joint_angles_rad",
            "pad_left_ned_m",
            "pad_right_ned_m",
            "com_ned_m",
        )
        keys += ("hand_on_object_n", "hand_on_fixture_n") if object_name else ()
        self.rows: dict[str, list] = {"time_s": [], **{k: [] for k in keys}}
        self._ids: tuple[set[int], set[int], set[int]] | None = None
        self._force = np.zeros(6)

    def on_tick(self, plant) -> None:
        from atdm_sitl.frames import nwu_to_ned

        if plant.time_us < self.next_us:
            return
        self.next_us = plant.time_us + SAMPLE_PERIOD_US
        d = plant.data
        uav = d.body("uav")
        r = self.rows
        r["time_s"].append(plant.time_s)
        if self.name:
            ob = d.body(self.name)
            r["object_ned_m"].append(nwu_to_ned(ob.xpos))
            r["object_quat_wxyz_nwu"].append(np.array(ob.xquat))
        r["uav_ned_m"].append(nwu_to_ned(uav.xpos))
        r["uav_quat_wxyz_nwu"].append(np.array(uav.xquat))
        r["tip_ned_m"].append(nwu_to_ned(d.site("end_effector").xpos))
        r["finger_m"].append(float(d.joint("finger_left").qpos[0]))
        r["time_us"].append(plant.time_us)
        r["joint_angles_rad"].append(plant.arm_state().angles_rad)
        r["pad_left_ned_m"].append(nwu_to_ned(d.geom("finger_left_pad").xpos))
        r["pad_right_ned_m"].append(nwu_to_ned(d.geom("finger_right_pad").xpos))
        r["com_ned_m"].append(nwu_to_ned(d.subtree_com[uav.id]))
        if self.name:
            on_object, on_fixture = self._hand_contacts(plant)
            r["hand_on_object_n"].append(on_object)
            r["hand_on_fixture_n"].append(on_fixture)

    def _hand_contacts(self, plant) -> tuple[float, float]:
        """Total normal force (N) of the hand's geoms (palm, pads, link 7) on the object and on the fixtures."""
        import mujoco

        m, d = plant.model, plant.data
        if self._ids is None:
            names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(m.ngeom)]
            hand = {
                g
                for g, n in enumerate(names)
                if n in ("palm", "finger_left_pad", "finger_right_pad") or n.startswith("link")
            }
            obj = {g for g in range(m.ngeom) if int(m.geom_bodyid[g]) == m.body(self.name).id}
            fixtures = {g for g, n in enumerate(names) if n.endswith("pedestal")}
            self._ids = (hand, obj, fixtures)
        hand, obj, fixtures = self._ids
        on_object = on_fixture = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            g = {int(c.geom1), int(c.geom2)}
            if not g & hand:
                continue
            mujoco.mj_contactForce(m, d, i, self._force)
            if g & obj:
                on_object += float(self._force[0])
            elif g & fixtures:
                on_fixture += float(self._force[0])
        return on_object, on_fixture

    def arrays(self) -> dict[str, np.ndarray]:
        """The samples so far, one float array per key (first axis: the sample)."""
        return {k: np.array(v, dtype=float) for k, v in self.rows.items()}

    def save(self, path: Path) -> None:
        np.savez(path, **self.arrays())  # type: ignore[arg-type]  # savez's stubs type only its first keyword
