"""Collision detection only where a contact is possible: the vehicle's reach and the culling switch.

While the vehicle's bounding sphere (:func:`contact_reach_m`) stays clear of the ground for a whole
``Plant.step(n)``, MuJoCo's collision detection would find nothing, so the plant switches it off
(``mjDSBL_CONTACT``) for those steps: the same physics bit for bit (tests/test_plant_step.py), the
broadphase of every flight step saved.
"""

from __future__ import annotations

import mujoco
import numpy as np

#: Collision detection is skipped while the vehicle's bounding sphere stays this far above the ground
#: for the whole call (see :func:`contact_reach_m`). 0.1 m covers the fall of a tick (4 ms) under any
#: acceleration below 10^4 m/s^2 beyond the velocity term.
CONTACT_CLEARANCE_M = 0.1
_DSBL_CONTACT = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)


def contact_reach_m(model: mujoco.MjModel, body: int, ground_geom: int) -> float | None:
    """A bound on the distance from ``body``'s origin to any point of a collidable geom of its
    subtree, over every joint configuration; None if a contact could involve anything else.

    While that sphere is clear of the ground by more than the geom margins, MuJoCo's collision
    detection finds nothing, so skipping it (``mjDSBL_CONTACT``) gives bit-identical physics. The bound
    is the triangle inequality down the kinematic tree: a child's origin is within ``|body_pos|`` of
    its parent's, plus twice ``|jnt_pos|`` for each hinge or ball (it turns about that anchor) and
    the range of each limited slide; a geom adds ``|geom_pos| + geom_rbound``. None when the ground
    is not a level plane, another world geom or a body outside the subtree can collide (scene
    objects: the arm may touch them anywhere), or a joint of the subtree is free or an unlimited slide.
    """
    if (
        model.geom_type[ground_geom] != int(mujoco.mjtGeom.mjGEOM_PLANE)
        or model.geom_bodyid[ground_geom] != 0
        or not np.allclose(model.geom_quat[ground_geom], (1.0, 0.0, 0.0, 0.0))
    ):
        return None
    origin_bound: dict[int, float] = {body: 0.0}

    def bound(b: int) -> float | None:
        if b in origin_bound:
            return origin_bound[b]
        parent = int(model.body_parentid[b])
        if parent == b or b == 0:  # the world: not in the subtree
            return None
        up = bound(parent)
        if up is None:
            return None
        r = up + float(np.linalg.norm(model.body_pos[b]))
        for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
            kind = int(model.jnt_type[j])
            if kind in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_BALL)):
                r += 2.0 * float(np.linalg.norm(model.jnt_pos[j]))
            elif kind == int(mujoco.mjtJoint.mjJNT_SLIDE) and model.jnt_limited[j]:
                r += float(np.max(np.abs(model.jnt_range[j])))
            else:
                return None
        origin_bound[b] = r
        return r

    reach = 0.0
    for g in range(model.ngeom):
        if g == ground_geom or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        r = bound(int(model.geom_bodyid[g]))
        if r is None:
            return None
        reach = max(reach, r + float(np.linalg.norm(model.geom_pos[g])) + float(model.geom_rbound[g]))
    return reach + float(np.max(model.geom_margin))


class ContactCulling:
    """Switches the model's collision detection for each ``Plant.step(n)``: on unless the free body's
    reach sphere stays clear of the ground for the n steps at its present vertical speed."""

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        reach_m: float | None,
        free_qpos: int | None,
        free_dof: int | None,
        ground_z_m: float,
        dt_s: float,
    ) -> None:
        """``reach_m`` (:func:`contact_reach_m`) None: collision detection always on."""
        self._opt, self._qpos, self._qvel = model.opt, data.qpos, data.qvel
        self._reach_m, self._ground_z_m, self._dt_s = reach_m, ground_z_m, dt_s
        self._z_qpos = None if free_qpos is None else free_qpos + 2
        self._z_dof = None if free_dof is None else free_dof + 2
        self.on = True
        self.steps_without_collisions = 0

    def select(self, n: int) -> None:
        """Collision detection for the next ``n`` steps (exact: MuJoCo would find no contact)."""
        if self._reach_m is None:
            return
        # Plain floats (item()): numpy scalar arithmetic would cost more than the rest of this check.
        clear_m = (
            self._qpos.item(self._z_qpos)
            - self._ground_z_m
            - self._reach_m
            - abs(self._qvel.item(self._z_dof)) * n * self._dt_s
        )
        self.set(clear_m <= CONTACT_CLEARANCE_M)
        if not self.on:
            self.steps_without_collisions += n

    def set(self, on: bool) -> None:
        if on is not self.on:
            opt = self._opt
            opt.disableflags = opt.disableflags & ~_DSBL_CONTACT if on else opt.disableflags | _DSBL_CONTACT
            self.on = on
