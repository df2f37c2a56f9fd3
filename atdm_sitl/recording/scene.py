"""The vehicle's entity tree in Rerun, derived once from the MuJoCo model.

Entity paths mirror MuJoCo's body tree, so Rerun composes each logged parent-relative transform down
the chain exactly as MuJoCo does (``world/uav/base/arm/link1/link2/.../link7``). Segment names::

    world (NWU, z up)           body 0; the ground plane is world/ground, fixtures world/fixtures/<name>
    world/objects/<name>        free bodies other than the UAV (grasp targets)
    world/uav                   the UAV body (FLU); rotor frames world/uav/rotors/rotor<i>, their thrust
                                arrows (one entity, six arrows) world/uav/rotors/thrust
    world/uav/base              the base, welded to the UAV
    world/uav/base/capstans/<role>   the capstan hinges (atdm variant)
    world/uav/base/arm          MD-H frame 0 (body arm_frame0)
    .../arm/link1/.../link7     the MD-H chain; link7/end_effector is the end-effector site
    .../link7/finger_left|right the gripper fingers

Each geom becomes ``<body path>/geoms/<geom name>`` (the propellers become
``world/uav/rotors/rotor<i>/prop``) with its own static local transform, so the shapes are logged once
and only the bodies' transforms change over time.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import mujoco
import numpy as np

from atdm_sitl.errors import ModelError

#: The ground plane is drawn as a square of this half extent (m) rather than MuJoCo's 50 m: the viewer
#: fits its camera to the scene's bounds, and a 100 m plane would shrink a 1 m vehicle to a speck.
GROUND_HALF_EXTENT_M = 5.0
GROUND_THICKNESS_M = 0.002

_SEGMENT = {"arm_frame0": "arm"}
_ROTOR_PROP = re.compile(r"^prop(\d+)$")


@dataclass(frozen=True, slots=True)
class BodyEntity:
    body_id: int
    parent_id: int
    path: str
    moving: bool  # its transform relative to the parent is logged over time (else once, static)


@dataclass(frozen=True, slots=True)
class SceneTree:
    """Entity paths of every body, which ones move, and where the rotors and the end-effector are."""

    bodies: tuple[BodyEntity, ...]
    uav_path: str
    rotor_paths: tuple[str, ...]
    end_effector_path: str | None

    @property
    def thrust_path(self) -> str:
        return f"{self.uav_path}/rotors/thrust"

    @property
    def moving(self) -> tuple[BodyEntity, ...]:
        return tuple(b for b in self.bodies if b.moving)


def _segment(model: mujoco.MjModel, body_id: int, uav_id: int) -> str:
    name = model.body(body_id).name
    parent = int(model.body_parentid[body_id])
    if parent == 0 and body_id != uav_id:
        return f"objects/{name}"
    if name.startswith("capstan_"):
        return f"capstans/{name.removeprefix('capstan_')}"
    return _SEGMENT.get(name, name)


def build_tree(model: mujoco.MjModel) -> SceneTree:
    """Resolve the entity tree once; fails fast if the model has no ``uav`` body."""
    uav_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "uav")
    if uav_id < 0:
        names = [model.body(i).name for i in range(model.nbody)]
        raise ModelError(f"no body named 'uav'; valid: {', '.join(names)}")
    paths = {0: "world"}
    bodies = []
    for b in range(1, model.nbody):  # MuJoCo orders bodies parents-first
        parent = int(model.body_parentid[b])
        paths[b] = f"{paths[parent]}/{_segment(model, b, uav_id)}"
        # A capstan is a cylinder spinning about its own axis: the pose change is invisible, so it is
        # drawn at its reference pose and its angle is plotted instead (series/arm/shaft_rad).
        posed = int(model.body_jntnum[b]) > 0 and not model.body(b).name.startswith("capstan_")
        bodies.append(BodyEntity(b, parent, paths[b], moving=posed))
    n_rotors = sum(1 for g in range(model.ngeom) if _ROTOR_PROP.match(model.geom(g).name or ""))
    ee = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
    ee_path = None if ee < 0 else f"{paths[int(model.site_bodyid[ee])]}/end_effector"
    return SceneTree(
        tuple(bodies), paths[uav_id], tuple(f"{paths[uav_id]}/rotors/rotor{i}" for i in range(n_rotors)), ee_path
    )


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion order (w, x, y, z) to Rerun's (x, y, z, w); works on stacks (last axis 4)."""
    q = np.asarray(q)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def _pose(rr, pos: np.ndarray, quat_wxyz: np.ndarray):
    """A parent-from-child Transform3D from a MuJoCo position and (w, x, y, z) quaternion."""
    return rr.Transform3D(translation=pos, quaternion=rr.Quaternion(xyzw=wxyz_to_xyzw(quat_wxyz)))


def _rgba(model: mujoco.MjModel, g: int) -> list[int]:
    return [int(round(255 * float(c))) for c in model.geom_rgba[g]]


def log_static_scene(stream, model: mujoco.MjModel, tree: SceneTree) -> int:
    """Log every geom's shape and local pose, the welded bodies' poses, the rotor frames and the
    end-effector marker, all ``static=True``. Returns the number of geoms logged."""
    import rerun as rr

    G = mujoco.mjtGeom
    paths = {0: "world", **{b.body_id: b.path for b in tree.bodies}}
    stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # MuJoCo's NWU world: z up
    for b in tree.bodies:
        if not b.moving:  # welded: the MJCF pose relative to the parent never changes
            stream.log(b.path, _pose(rr, model.body_pos[b.body_id], model.body_quat[b.body_id]), static=True)
    count = 0
    for g in range(model.ngeom):
        name = model.geom(g).name or f"geom{g}"
        body = int(model.geom_bodyid[g])
        kind = int(model.geom_type[g])
        size = model.geom_size[g]
        color = _rgba(model, g)
        prop = _ROTOR_PROP.match(name)
        if kind == G.mjGEOM_PLANE:
            half = [GROUND_HALF_EXTENT_M if s <= 0 else min(float(s), GROUND_HALF_EXTENT_M) for s in size[:2]]
            shape: rr.AsComponents = rr.Boxes3D(
                half_sizes=[[*half, GROUND_THICKNESS_M / 2]],
                centers=[[0, 0, -GROUND_THICKNESS_M / 2]],
                colors=[color],
                fill_mode="solid",
            )
        elif kind == G.mjGEOM_BOX:
            shape = rr.Boxes3D(half_sizes=[size], colors=[color], fill_mode="solid")
        elif kind == G.mjGEOM_SPHERE:
            shape = rr.Ellipsoids3D(half_sizes=[[size[0]] * 3], colors=[color], fill_mode="solid")
        elif kind == G.mjGEOM_ELLIPSOID:
            shape = rr.Ellipsoids3D(half_sizes=[size], colors=[color], fill_mode="solid")
        elif kind == G.mjGEOM_CAPSULE:
            # MuJoCo: centred, half-length size[1] along z. Rerun: starts at its translation, along +z.
            shape = rr.Capsules3D(
                lengths=[2 * size[1]],
                radii=[size[0]],
                translations=[[0, 0, -size[1]]],
                colors=[color],
                fill_mode="solid",
            )
        elif kind == G.mjGEOM_CYLINDER:
            shape = rr.Cylinders3D(lengths=[2 * size[1]], radii=[size[0]], colors=[color], fill_mode="solid")
        else:
            raise ModelError(f"geom {name!r}: type {G(kind).name} has no Rerun shape here (meshes are not used)")
        if prop and paths[body] == tree.uav_path:
            # The rotor frame sits at the prop's centre; the prop shape is at the frame's origin.
            frame = f"{tree.uav_path}/rotors/rotor{prop.group(1)}"
            path = f"{frame}/prop"
        elif kind == G.mjGEOM_PLANE and body == 0:
            frame = path = "world/ground"
        else:
            frame = path = f"{paths[body]}/geoms/{name}"
        stream.log(frame, _pose(rr, model.geom_pos[g], model.geom_quat[g]), static=True)
        stream.log(path, shape, static=True)
        count += 1
    if tree.end_effector_path is not None:
        ee = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "end_effector")
        stream.log(tree.end_effector_path, _pose(rr, model.site_pos[ee], model.site_quat[ee]), static=True)
        stream.log(
            tree.end_effector_path,
            rr.Points3D([[0, 0, 0]], radii=[0.012], colors=[[255, 60, 60]], labels=["end-effector"]),
            static=True,
        )
    return count


def relative_poses(
    xpos: np.ndarray, xquat: np.ndarray, child: np.ndarray, parent: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Parent-relative poses of bodies ``child`` from world poses, vectorised over samples.

    ``xpos`` (T, nbody, 3) and ``xquat`` (T, nbody, 4, w x y z) are MuJoCo's world (NWU) body poses.
    Returns translations (T, n, 3) and quaternions (T, n, 4, **x y z w** for Rerun) with
    p_rel = R_p^T (x_c - x_p) and q_rel = conj(q_p) q_c. Body 0 (world) has the identity pose, so a
    child of the world gets its world pose unchanged.
    """
    qp = xquat[:, parent]
    qc = xquat[:, child]
    d = xpos[:, child] - xpos[:, parent]
    w, v = qp[..., :1], -qp[..., 1:]  # conj(q_p)
    # Rotate d by conj(q_p): d' = d + 2 w (v x d) + 2 v x (v x d)
    t = 2.0 * np.cross(v, d)
    p_rel = d + w * t + np.cross(v, t)
    cw, cv = qc[..., :1], qc[..., 1:]
    q_w = w * cw - np.sum(v * cv, axis=-1, keepdims=True)
    q_v = w * cv + cw * v + np.cross(v, cv)
    return p_rel, np.concatenate([q_v, q_w], axis=-1)
