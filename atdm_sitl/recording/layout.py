"""What a flight recording holds: the entities of the plant's scene and series, their static
declarations, and how the plant's readouts of one sample map onto them.

The recorder (:mod:`.recorder`) decides when to sample and when to flush; this module decides what
goes where. Entity paths and the view layout are :mod:`.blueprint`'s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from atdm_sitl.frames import frd_to_flu
from atdm_sitl.recording import blueprint as bp
from atdm_sitl.recording.batching import ColumnWriter
from atdm_sitl.recording.scene import SceneTree, build_tree, log_static_scene, relative_poses

if TYPE_CHECKING:
    from atdm_sitl.recording.recorder import RecorderOptions
    from atdm_sitl.vehicle.config import VehicleConfig


def euler_zyx(q_wxyz: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) rad of a stack of unit quaternions (N, 4; w x y z): the same ZYX angles as
    :func:`atdm_sitl.rotations.euler_zyx_from_matrix` of their matrices, vectorised for a whole batch."""
    w, x, y, z = np.moveaxis(np.asarray(q_wxyz, dtype=float), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - x * z), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


class FlightLayout:
    """The plant's entities for one model and vehicle. A sample is one row of :attr:`cols` (the
    plant's readouts side by side) plus MuJoCo's body poses."""

    def __init__(
        self, model: mujoco.MjModel, vehicle: VehicleConfig, options: RecorderOptions, cable_names: tuple[str, ...]
    ) -> None:
        self.options = options
        self.tree: SceneTree = build_tree(model)
        self.joint_names = tuple(vehicle.arm.joints.names)
        self.cable_names = cable_names
        self._moving = self.tree.moving
        self._child_ids = np.array([b.body_id for b in self._moving], dtype=int)
        self._parent_ids = np.array([b.parent_id for b in self._moving], dtype=int)
        self.nbody = model.nbody
        self.n_rotors = len(self.tree.rotor_paths)
        self._rotor_directions = tuple(vehicle.rotors.directions)
        self._thrust_scale = (
            options.thrust_arrow_m_per_n
            if options.thrust_arrow_m_per_n is not None
            else 0.3 / vehicle.rotors.max_thrust_n
        )
        # Thrust arrows start at the rotor centres (the prop geoms), along the UAV's z (FLU up).
        props = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"prop{i}") for i in range(self.n_rotors)]
        self._rotor_origins = np.array([model.geom_pos[g] for g in props]).reshape(-1, 3)
        # The mount site in the UAV frame (constant: the base is welded to the UAV).
        site = model.site("arm_mount")
        base = int(site.bodyid[0])
        self._mount_in_uav = np.zeros(3)
        mujoco.mju_rotVecQuat(self._mount_in_uav, np.asarray(site.pos, dtype=float), model.body_quat[base])
        self._mount_in_uav += model.body_pos[base]
        nj = len(self.joint_names)
        widths = (
            ("thrust_n", self.n_rotors),
            ("omega_rad_s", self.n_rotors),
            ("force_frd_n", 3),
            ("torque_frd_n_m", 3),
            ("angles_rad", nj),
            ("gripper", 1),
            ("tensions_n", len(cable_names)),
            ("position_ned_m", 3),
            ("quat_ned_frd", 4),
            ("shaft_rad", nj),
        )
        edges = np.cumsum([0, *(w for _, w in widths)])
        self.cols = {name: slice(int(a), int(b)) for (name, _), a, b in zip(widths, edges[:-1], edges[1:])}
        self.row_width = int(edges[-1])

    def log_static(self, rr, s, model: mujoco.MjModel) -> None:
        """The scene geometry and every series' names and styling, once, at the start."""
        log_static_scene(s, model, self.tree)
        axes = ["x", "y", "z"]
        s.log(bp.UAV_POSITION, rr.SeriesLines(names=["north", "east", "down"]), static=True)
        s.log(bp.UAV_ATTITUDE, rr.SeriesLines(names=["roll", "pitch", "yaw"]), static=True)
        # The flight stack's estimate and setpoints of the same quantities, thinner lines, in the same views.
        for path, names in (
            (bp.EST_POSITION, ("north", "east", "down")),
            (bp.EST_ATTITUDE, ("roll", "pitch", "yaw")),
            (bp.SP_POSITION, ("north", "east", "down")),
            (bp.SP_ATTITUDE, ("roll", "pitch", "yaw")),
        ):
            which = path.rsplit("/", 1)[1]
            s.log(path, rr.SeriesLines(names=[f"{n} ({which})" for n in names], widths=[1.0]), static=True)
        rotors = [f"rotor{i}" for i in range(self.n_rotors)]
        s.log(bp.ROTOR_THRUST, rr.SeriesLines(names=rotors), static=True)
        s.log(bp.ROTOR_SPEED, rr.SeriesLines(names=rotors), static=True)
        s.log(bp.DIST_FORCE, rr.SeriesLines(names=[f"F{a} (FRD)" for a in axes]), static=True)
        s.log(bp.DIST_TORQUE, rr.SeriesLines(names=[f"M{a} (FRD)" for a in axes]), static=True)
        for j in self.joint_names:
            s.log(bp.joint_path(j, "actual"), rr.SeriesLines(names=["actual"], widths=[2.0]), static=True)
            s.log(
                bp.joint_path(j, "target"),
                rr.SeriesLines(names=["target"], widths=[1.0], colors=[[230, 120, 30]]),
                static=True,
            )
        s.log(bp.GRIPPER, rr.SeriesLines(names=["opening (0..1)"]), static=True)
        if self.cable_names:
            s.log(bp.TENDONS, rr.SeriesLines(names=list(self.cable_names)), static=True)
        s.log(bp.LINK_RTF, rr.SeriesLines(names=["real-time factor"]), static=True)
        s.log(bp.LINK_TIMEOUTS, rr.SeriesLines(names=["timeouts (cumulative)"]), static=True)
        # Only the arrows' styling is static: a static component would hide the temporal vectors.
        colors = [[60, 150, 230] if d > 0 else [230, 150, 60] for d in self._rotor_directions]
        s.log(self.tree.thrust_path, rr.Arrows3D.from_fields(colors=colors, radii=[0.006]), static=True)
        s.log(bp.SHAFTS, rr.SeriesLines(names=list(self.joint_names)), static=True)
        uav = self.tree.uav_path
        s.log(
            f"{uav}/disturbance/force",
            rr.Arrows3D.from_fields(colors=[[220, 40, 40]], radii=[0.008], labels=["arm force"]),
            static=True,
        )
        s.log(
            f"{uav}/disturbance/torque",
            rr.Arrows3D.from_fields(colors=[[150, 40, 220]], radii=[0.008], labels=["arm torque"]),
            static=True,
        )

    def log_bus_static(self, rr, s, bus: str) -> None:
        s.log(f"{bp.CAN}/{bus}/load_fraction", rr.SeriesLines(names=[f"{bus} load"]), static=True)
        s.log(f"{bp.CAN}/{bus}/errors", rr.SeriesLines(names=[f"{bus} errors"]), static=True)

    def send_samples(self, w: ColumnWriter, index: list, v: np.ndarray, xpos: np.ndarray, xquat: np.ndarray) -> None:
        """A batch of sample rows (``v``, see :attr:`cols`) and the body poses taken with them."""
        rr = w.rr
        n = len(v)
        trans, quats = relative_poses(xpos, xquat, self._child_ids, self._parent_ids)
        for k, body in enumerate(self._moving):
            w.send(body.path, index, rr.Transform3D.columns(translation=trans[:, k], quaternion=quats[:, k]))
        c = {name: v[:, sl] for name, sl in self.cols.items()}
        nr = self.n_rotors
        thrust, force, torque = c["thrust_n"], c["force_frd_n"], c["torque_frd_n_m"]
        # Six thrust arrows per row, from the rotor centres along the UAV's z (FLU up).
        vec = np.zeros((n * nr, 3))
        vec[:, 2] = thrust.ravel() * self._thrust_scale
        w.send(
            self.tree.thrust_path,
            index,
            rr.Arrows3D.columns(vectors=vec, origins=np.tile(self._rotor_origins, (n, 1))).partition(np.full(n, nr)),
        )
        uav = self.tree.uav_path
        w.send(
            f"{uav}/disturbance/force",
            index,
            rr.Arrows3D.columns(
                vectors=frd_to_flu(force) * self.options.force_arrow_m_per_n,
                origins=np.broadcast_to(self._mount_in_uav, (n, 3)),
            ),
        )
        w.send(
            f"{uav}/disturbance/torque",
            index,
            rr.Arrows3D.columns(vectors=frd_to_flu(torque) * self.options.torque_arrow_m_per_n_m),
        )
        w.scalars(bp.ROTOR_THRUST, index, thrust)
        w.scalars(bp.ROTOR_SPEED, index, c["omega_rad_s"])
        w.scalars(bp.DIST_FORCE, index, force)
        w.scalars(bp.DIST_TORQUE, index, torque)
        for k, j in enumerate(self.joint_names):
            w.scalars(bp.joint_path(j, "actual"), index, c["angles_rad"][:, k])
        w.scalars(bp.GRIPPER, index, c["gripper"][:, 0])
        w.scalars(bp.SHAFTS, index, c["shaft_rad"])
        if self.cable_names:
            w.scalars(bp.TENDONS, index, c["tensions_n"])
        w.scalars(bp.UAV_POSITION, index, c["position_ned_m"])
        w.scalars(bp.UAV_ATTITUDE, index, np.degrees(euler_zyx(c["quat_ned_frd"])))

    def send_targets(self, w: ColumnWriter, index: list, v: np.ndarray) -> None:
        for k, j in enumerate(self.joint_names):
            w.scalars(bp.joint_path(j, "target"), index, v[:, k])

    @staticmethod
    def send_actuator(w: ColumnWriter, name: str, index: list, v: np.ndarray) -> None:
        """Rows of (current A, temperature C, alarm word) of one actuator."""
        w.scalars(f"{bp.ACT_CURRENT}/{name}", index, v[:, 0])
        w.scalars(f"{bp.ACT_TEMPERATURE}/{name}", index, v[:, 1])
        w.scalars(f"{bp.ACT_ALARMS}/{name}", index, v[:, 2])

    @staticmethod
    def send_bus(w: ColumnWriter, bus: str, index: list, v: np.ndarray) -> None:
        """Rows of (load fraction, cumulative errors) of one CAN bus."""
        w.scalars(f"{bp.CAN}/{bus}/load_fraction", index, v[:, 0])
        w.scalars(f"{bp.CAN}/{bus}/errors", index, v[:, 1])

    @staticmethod
    def send_link(w: ColumnWriter, index: list, v: np.ndarray) -> None:
        """Rows of (real-time factor, cumulative timeouts) of the lockstep link."""
        w.scalars(bp.LINK_RTF, index, v[:, 0])
        w.scalars(bp.LINK_TIMEOUTS, index, v[:, 1])
