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
    every tick, decimated to SAMPLE_PERIOD_US.

    Each sample copies MuJoCo's arrays by index (names resolved once) and converts NWU to NED when
    the arrays are read, all rows at once: at 100 samples per simulated second the observer runs
    beside a session many times faster than real time, and name look-ups and per-contact objects
    each sample would cost a sizeable part of the plant's own step."""

    #: Rows kept in MuJoCo's NWU world frame while sampling, returned in NED.
    _NED_ROWS = ("object_ned_m", "uav_ned_m", "tip_ned_m", "pad_left_ned_m", "pad_right_ned_m", "com_ned_m")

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
        self._ids: dict | None = None
        self._force = np.zeros(6)

    def _resolve(self, plant) -> dict:
        """Indices of everything sampled, and the geom masks of the hand, the object and the fixtures."""
        import mujoco

        m = plant.model
        ids = {
            "uav": m.body("uav").id,
            "tip": m.site("end_effector").id,
            "finger_qpos": int(m.joint("finger_left").qposadr[0]),
            "pad_left": m.geom("finger_left_pad").id,
            "pad_right": m.geom("finger_right_pad").id,
        }
        if self.name:
            names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(m.ngeom)]
            object_id = m.body(self.name).id
            ids["object"] = object_id
            ids["hand"] = np.array(
                [n in ("palm", "finger_left_pad", "finger_right_pad") or n.startswith("link") for n in names],
                dtype=bool,
            )
            ids["object_geoms"] = np.asarray(m.geom_bodyid) == object_id
            ids["fixtures"] = np.array([n.endswith("pedestal") for n in names], dtype=bool)
        return ids

    def on_tick(self, plant) -> None:
        if plant.time_us < self.next_us:
            return
        self.next_us = plant.time_us + SAMPLE_PERIOD_US
        if self._ids is None:
            self._ids = self._resolve(plant)
        ids, d, r = self._ids, plant.data, self.rows
        xpos, xquat, geom_xpos = d.xpos, d.xquat, d.geom_xpos
        r["time_s"].append(plant.time_s)
        if self.name:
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
        if self.name:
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

    def arrays(self) -> dict[str, np.ndarray]:
        """The samples so far, one float array per key (first axis: the sample), positions in NED."""
        from atdm_sitl.frames import nwu_to_ned

        out = {k: np.array(v, dtype=float) for k, v in self.rows.items()}
        for k in self._NED_ROWS:
            if k in out and len(out[k]):
                out[k] = nwu_to_ned(out[k])
        return out

    def save(self, path: Path) -> None:
        np.savez(path, **self.arrays())  # type: ignore[arg-type]  # savez's stubs type only its first keyword
