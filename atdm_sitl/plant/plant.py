"""The plant: MuJoCo physics of the ATDM (or serial-arm) hexrotor, stepped on the simulation clock.

One physics step, in order (the only place this order is written)::

    rotor lag -> rotor thrusts into the actuators
    arm: shaft state -> drive torques; (atdm) cable tensions -> joint + capstan forces
    mj_step

``Plant.step(n)`` holds the rotor commands and arm targets for its n steps, so the rotor lag of all n
steps is advanced first in closed form (:meth:`RotorModel.advance`, exact); then the plant's
:class:`~atdm_sitl.plant.kernel.StepKernel` runs the n steps: each sets its thrusts and arm forces
and calls ``mj_step`` (one compiled call for all n with the built-in :class:`ServoDrive`; a drive
other than that, e.g. the CAN device models, is asked for its torques in Python every step).

Two stages of ``mj_step`` whose results nobody can see are skipped, the trajectory bit for bit the
same (tests/test_plant_step.py): MuJoCo's sensors in all but the last step of a call (readouts run
their own forward pass), and collision detection while the vehicle is too high for any contact
(:mod:`atdm_sitl.plant.contacts`). Together about a quarter of a hover step of this model.

The plant knows nothing of MAVLink, CAN or wall time. Everything it hands out is NED/FRD
(:mod:`atdm_sitl.plant.state`); MJCF names are resolved once here and fail fast with the valid names.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from atdm_sitl.arm.serial_shafts import SHAFT_RATIO
from atdm_sitl.errors import ModelError
from atdm_sitl.frames import flu_to_frd, nwu_to_ned, quat_nwu_flu_to_ned_frd
from atdm_sitl.plant.cables import CABLE_NAMES, Cables
from atdm_sitl.plant.contacts import ContactCulling, contact_reach_m
from atdm_sitl.plant.drives import ArmDrive, ServoDrive, ServoGains
from atdm_sitl.plant.kernel import StepKernel, arm_records
from atdm_sitl.plant.mjcf import CAPSTAN_ROLES, SceneOptions, build_mjcf
from atdm_sitl.plant.mujoco_c import entry_points
from atdm_sitl.plant.rotors import RotorModel
from atdm_sitl.plant.state import ArmState, MountWrench, RotorState, VehicleTruth
from atdm_sitl.vehicle.config import QddModelConfig, VehicleConfig

#: Serial variant: shaft angle = ratio * independent angle (elbow and wrist bend are pairs of
#: virtual joints each carrying half the physical angle); the host's drivers use the same ratios.
SERIAL_SHAFT_RATIO = np.array(SHAFT_RATIO)
#: Ideal-servo bandwidth (Hz): our choice, a typical position-loop bandwidth of such drives.
SERVO_BANDWIDTH_HZ = 20.0


@dataclass(frozen=True, slots=True)
class TendonState:
    names: tuple[str, ...]
    tensions_n: np.ndarray
    broken: tuple[bool, ...]
    capstan_angles_rad: np.ndarray


def _resolve(model: mujoco.MjModel, obj: mujoco.mjtObj, name: str) -> int:
    idx = mujoco.mj_name2id(model, obj, name)
    if idx < 0:
        count = {
            mujoco.mjtObj.mjOBJ_BODY: model.nbody,
            mujoco.mjtObj.mjOBJ_JOINT: model.njnt,
            mujoco.mjtObj.mjOBJ_SITE: model.nsite,
            mujoco.mjtObj.mjOBJ_ACTUATOR: model.nu,
            mujoco.mjtObj.mjOBJ_SENSOR: model.nsensor,
            mujoco.mjtObj.mjOBJ_GEOM: model.ngeom,
        }[obj]
        names = [mujoco.mj_id2name(model, obj, i) for i in range(count)]
        raise ModelError(
            f"no {obj.name.removeprefix('mjOBJ_').lower()} named {name!r}; valid: {', '.join(n for n in names if n)}"
        )
    return idx


class Plant:
    """MuJoCo physics of the vehicle. Not thread-safe: step it from one thread."""

    def __init__(
        self,
        vehicle: VehicleConfig,
        variant: str = "atdm",
        *,
        physics_dt_s: float = 0.001,
        fix_uav: bool = False,
        scene: SceneOptions | None = None,
        drive: ArmDrive | None = None,
        contact_culling: bool = True,
    ) -> None:
        """``contact_culling``: skip collision detection while no contact is possible (same physics,
        bit for bit; :func:`contact_reach_m`). Off only to measure or test that claim."""
        if scene is None:
            scene = SceneOptions(variant=variant, physics_dt_s=physics_dt_s, fix_uav=fix_uav)  # type: ignore[arg-type]
        self.vehicle = vehicle
        self.scene = scene
        self.variant = scene.variant
        self.physics_dt_s = scene.physics_dt_s
        self._dt_us = round(scene.physics_dt_s * 1e6)
        if abs(self._dt_us - scene.physics_dt_s * 1e6) > 1e-6:
            raise ValueError(f"physics_dt_s must be a whole number of microseconds, got {scene.physics_dt_s}")
        self.xml = build_mjcf(vehicle, scene)
        try:
            self.model = mujoco.MjModel.from_xml_string(self.xml)
        except ValueError as exc:
            raise ModelError(f"MuJoCo rejected the generated model: {exc}") from exc
        self.data = mujoco.MjData(self.model)
        m = self.model
        J, B, S, A, SE = (
            mujoco.mjtObj.mjOBJ_JOINT,
            mujoco.mjtObj.mjOBJ_BODY,
            mujoco.mjtObj.mjOBJ_SITE,
            mujoco.mjtObj.mjOBJ_ACTUATOR,
            mujoco.mjtObj.mjOBJ_SENSOR,
        )
        self._uav_body = _resolve(m, B, "uav")
        self._imu_site = _resolve(m, S, "imu")
        self._mount_site = _resolve(m, S, "arm_mount")
        self._rotor_act = np.array([_resolve(m, A, f"rotor{i}") for i in range(vehicle.rotors.count)])
        self._gripper_act = _resolve(m, A, "gripper")
        self._hinges = [_resolve(m, J, f"j{i}") for i in range(1, 8)]
        self._hinge_qpos = np.array([m.jnt_qposadr[j] for j in self._hinges])
        self._hinge_dof = np.array([m.jnt_dofadr[j] for j in self._hinges])
        self._finger_qpos = m.jnt_qposadr[_resolve(m, J, "finger_left")]
        self._free_dof = None if scene.fix_uav else int(m.jnt_dofadr[_resolve(m, J, "uav_free")])
        self._free_qpos = None if scene.fix_uav else int(m.jnt_qposadr[_resolve(m, J, "uav_free")])
        adr = lambda name: m.sensor_adr[_resolve(m, SE, name)]
        self._s_force, self._s_torque, self._s_acc, self._s_gyro = (
            adr("mount_force"),
            adr("mount_torque"),
            adr("imu_accel"),
            adr("imu_gyro"),
        )
        self._foot_geoms = {
            _resolve(m, mujoco.mjtObj.mjOBJ_GEOM, f"gear_foot{i}")
            for i in range(len(vehicle.uav.gear_foot_positions_m))
        }
        self._ground_geom = _resolve(m, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        # Collision detection only near the ground (contact_reach_m); None: always.
        reach_m = (
            contact_reach_m(m, self._uav_body, self._ground_geom) if contact_culling and not scene.fix_uav else None
        )
        ground_z_m = float(m.geom_pos[self._ground_geom][2])
        self._contacts = ContactCulling(
            m, self.data, reach_m, self._free_qpos, self._free_dof, ground_z_m, self.physics_dt_s
        )
        links = vehicle.arm.links
        # Spread a generalised force on th_k over the hinges that carry it: Q_i = sign_i Q / count.
        self._spread = np.zeros((7, 4))
        for i, lk in enumerate(links):
            self._spread[i, lk.theta_source] = lk.theta_sign
        self._spread /= np.abs(self._spread).sum(axis=0, keepdims=True)
        self._independent = [next(i for i, lk in enumerate(links) if lk.theta_source == k) for k in range(4)]
        self._independent_sign = np.array([links[i].theta_sign for i in self._independent], dtype=float)

        self.rotors = RotorModel(vehicle.rotors)
        self._step_count = 0
        self._forward_fresh = False
        self.transmission: Cables | None = None
        if self.variant == "atdm":
            self.transmission = Cables(vehicle)
            caps = [_resolve(m, J, f"capstan_{r}") for r in CAPSTAN_ROLES]
            self._cap_qpos = np.array([m.jnt_qposadr[j] for j in caps])
            self._cap_dof = np.array([m.jnt_dofadr[j] for j in caps])
        else:
            self._cap_qpos = self._cap_dof = np.zeros(0, dtype=int)
            self._apply_serial_armature()
        d, f = self.data, self._free_dof
        fixed = np.zeros(3)  # a welded UAV neither moves nor turns
        self._truth_views = (
            d.site_xpos[self._imu_site],
            fixed if f is None else d.qvel[f : f + 3],
            fixed if f is None else d.qacc[f : f + 3],
            d.xquat[self._uav_body],
            fixed if f is None else d.qvel[f + 3 : f + 6],
            d.sensordata[self._s_acc : self._s_acc + 3],
        )
        angles, hinges = arm_records(
            self._hinge_qpos,
            self._hinge_dof,
            [lk.theta_source for lk in links],
            [self._spread[i, lk.theta_source] for i, lk in enumerate(links)],
            self._independent,
            self._independent_sign,
            (self._cap_qpos, self._cap_dof) if self.transmission is not None else None,
            SERIAL_SHAFT_RATIO if self.transmission is None else None,
        )
        self._no_torques = np.zeros(4)
        self._kernel = StepKernel(
            m,
            self.data,
            angles=angles,
            hinges=hinges,
            rotor_actuators=self._rotor_act,
            transmission=self.transmission,
            dt_s=self.physics_dt_s,
            # MuJoCo's step functions as C addresses for the compiled loop (None: the Python loop, same physics).
            entry_points=entry_points(),
            drive=drive if drive is not None else self._default_drive(),
        )
        self.reset()

    # ---- construction helpers ----------------------------------------------------------------

    def _apply_serial_armature(self) -> None:
        """Serial arm: the joint drives' rotor inertia, reflected, sits on the joints (J G^2) as armature.

        The rotor's own spin momentum (J G psi_dot, ~4e-5 kg m^2 x rate) is not reacted on the link that
        carries the stator: at WC1 rates it is ~2e-3 N m against a ~2.5 N m disturbance."""
        for k, role in enumerate(CAPSTAN_ROLES):
            j_th = self.vehicle.reflected_inertia_kg_m2(role) * SERIAL_SHAFT_RATIO[k] ** 2
            hinges = np.nonzero(self._spread[:, k])[0]
            for i in hinges:
                self.model.dof_armature[self._hinge_dof[i]] += j_th / len(hinges)

    def _default_drive(self) -> ServoDrive:
        v = self.vehicle
        inertia = []
        limits = []
        for k, role in enumerate(CAPSTAN_ROLES):
            mdl = self.vehicle.drive_model(role)
            j = self.vehicle.reflected_inertia_kg_m2(role)
            if self.variant == "atdm":
                assert self.transmission is not None  # the atdm arm always has its cables
                # Torque limit from the cable working load: tension per strand = tau / r_capstan.
                limit = v.cable.working_load_n * self.transmission.geometry.capstan_radii_m[k]
                load = 0.0
            else:
                limit = mdl.peak_torque_n_m if isinstance(mdl, QddModelConfig) else mdl.stall_torque_n_m
                # The arm beyond the joint, seen at the shaft (conservative 0.1 kg m^2 for the elbow).
                load = (0.1, 0.01, 0.01, 0.001)[k]
            inertia.append(j + load)
            limits.append(limit)
        return ServoDrive(ServoGains.for_inertia(np.array(inertia), SERVO_BANDWIDTH_HZ, np.array(limits)), np.zeros(4))

    # ---- state --------------------------------------------------------------------------------

    @property
    def drive(self) -> ArmDrive:
        """What turns the arm's four shafts (the built-in :class:`ServoDrive` unless one was attached)."""
        return self._kernel.drive

    @drive.setter
    def drive(self, drive: ArmDrive) -> None:
        self._kernel.use_drive(drive)

    @property
    def time_us(self) -> int:
        return self._step_count * self._dt_us

    @property
    def time_s(self) -> float:
        return self.time_us * 1e-6

    @property
    def steps_without_collisions(self) -> int:
        """Physics steps so far that skipped collision detection, no contact being possible."""
        return self._contacts.steps_without_collisions

    def reset(self, angles_rad: Sequence[float] | np.ndarray | None = None) -> None:
        """Back to the start pose (UAV on its gear or where the scene put it, arm in ``angles_rad``
        or the scene's start angles or the stow pose); the clock restarts at 0."""
        mujoco.mj_resetData(self.model, self.data)
        th = np.asarray(
            angles_rad if angles_rad is not None else (self.scene.start_angles_rad or self.vehicle.arm.stow_angles_rad),
            dtype=float,
        )
        self.set_arm_angles(th)
        self.set_gripper_opening(1.0)  # start open, so nothing placed between the fingers is crushed
        self.rotors = RotorModel(self.vehicle.rotors)
        if self.transmission is not None:
            self.transmission.reset()
        self.drive.set_shaft_targets(self._shaft_targets(th))
        self._step_count = 0
        self._contacts.set(True)
        mujoco.mj_forward(self.model, self.data)
        self._forward_fresh = True

    def set_arm_angles(self, th: np.ndarray) -> None:
        """Place the arm (and the capstans, cables at pretension) at th, at rest. For set-up only."""
        d = self.data
        for i, lk in enumerate(self.vehicle.arm.links):
            d.qpos[self._hinge_qpos[i]] = lk.theta_sign * th[lk.theta_source]
            d.qvel[self._hinge_dof[i]] = 0.0
        if self.transmission is not None:
            d.qpos[self._cap_qpos] = self.transmission.geometry.capstan_angles(th)
            d.qvel[self._cap_dof] = 0.0
        self._forward_fresh = False

    def set_gripper_opening(self, opening: float) -> None:
        """Place the fingers at ``opening`` in [0, 1] (at rest) and command them to stay. Set-up only."""
        travel = self.vehicle.gripper.finger_travel_m / 2
        q = float(np.clip(opening, 0.0, 1.0)) * travel
        for name in ("finger_left", "finger_right"):
            j = self.model.joint(name)
            self.data.qpos[j.qposadr[0]] = q
            self.data.qvel[j.dofadr[0]] = 0.0
        self.data.ctrl[self._gripper_act] = q
        self._forward_fresh = False

    def _shaft_targets(self, th: np.ndarray) -> np.ndarray:
        if self.transmission is not None:
            return self.transmission.geometry.capstan_angles(th)
        return SERIAL_SHAFT_RATIO * th

    def shaft_targets_for(self, angles_rad: np.ndarray) -> np.ndarray:
        """Drive shaft angles (capstans in atdm, joints in serial) that put the arm at angles_rad."""
        return self._shaft_targets(np.asarray(angles_rad, dtype=float))

    # ---- inputs -------------------------------------------------------------------------------

    def set_rotor_commands(self, commands: np.ndarray) -> None:
        """Motor commands in [0, 1], PX4 motor order. All zeros (disarmed) spins the rotors down."""
        self.rotors.set_commands(commands)

    def set_arm_targets(self, angles_rad: np.ndarray, gripper_opening: float | None = None) -> None:
        """Joint targets for the four independent angles (clamped to the joint limits) and the gripper
        opening in [0, 1] (None leaves it)."""
        lo = np.asarray(self.vehicle.arm.joints.lower_rad)
        hi = np.asarray(self.vehicle.arm.joints.upper_rad)
        th = np.clip(np.asarray(angles_rad, dtype=float), lo, hi)
        self.drive.set_shaft_targets(self._shaft_targets(th))
        if gripper_opening is not None:
            travel = self.vehicle.gripper.finger_travel_m / 2
            self.data.ctrl[self._gripper_act] = float(np.clip(gripper_opening, 0.0, 1.0)) * travel

    # ---- stepping -----------------------------------------------------------------------------

    def step(self, n: int = 1, *, sensordata: bool = True) -> None:
        """Advance n physics steps with the present rotor commands and arm targets (see the module
        docstring for what one step does).

        ``data.sensordata`` then holds the last step's readings (of the state before it, as after
        ``mj_step``); ``sensordata=False`` skips MuJoCo's sensor stage in that step too, for a caller
        that reads sensors only through the readouts (:meth:`truth`, :meth:`mount_wrench`), which
        compute their own (the lockstep loop)."""
        self._advance(n, self._no_torques, sensordata)

    def apply_joint_torques(self, torques_n_m: np.ndarray) -> None:
        """Add external generalised forces on th1..th4 (N m) for the next step (tests, studies).

        Must be called after each step's arm forces are known, i.e. use :meth:`step_with_joint_torques`.
        """
        self.data.qfrc_applied[self._hinge_dof] += self._spread @ np.asarray(torques_n_m, dtype=float)

    def step_with_joint_torques(self, torques_n_m: np.ndarray, n: int = 1) -> None:
        """Like :meth:`step`, with an external generalised force on th1..th4 held during the steps."""
        ext = np.array(torques_n_m, dtype=float)
        if ext.shape != (4,):
            raise ValueError(f"expected 4 joint torques (th1..th4), got shape {ext.shape}")
        self._advance(n, ext)

    def _advance(self, n: int, ext_n_m: np.ndarray, last_sensors: bool = True) -> None:
        if n < 1:
            return
        # After a readout (truth, mount_wrench) the position and velocity stages of this very state are
        # computed, and no input changes them: the first step only needs mj_step's second half.
        first_is_step2, self._forward_fresh = self._forward_fresh, False
        self._contacts.select(n)
        self._kernel.advance(first_is_step2, last_sensors, self.rotors.advance(n, self.physics_dt_s), ext_n_m)
        self._step_count += n

    def _forward(self) -> None:
        # After mj_step, sensordata and accelerations describe the state BEFORE the step; refresh them
        # for the current state (controls held) so every readout is of one instant. Exactly mj_step's
        # first half, so the next step may run only its second half. Collision detection as the last
        # step chose (its clearance covered this end state), or on after a reset or state_changed().
        if not self._forward_fresh:
            self._kernel.forward()
            self._forward_fresh = True

    def state_changed(self) -> None:
        """Call after writing ``self.data``'s state directly (``mj_setState``, qpos/qvel): the next step
        and readout then start from that state instead of reusing the last readout's stages (and
        collision detection is back on until the plant has looked at the new state)."""
        self._forward_fresh = False
        self._contacts.set(True)

    # ---- readouts -----------------------------------------------------------------------------

    def truth(self) -> VehicleTruth:
        self._forward()
        pos_nwu, vel_nwu, acc_nwu, quat, w_flu, sf_flu = self._truth_views
        return VehicleTruth(
            time_us=self.time_us,
            position_ned_m=nwu_to_ned(pos_nwu),
            velocity_ned_m_s=nwu_to_ned(vel_nwu),
            acceleration_ned_m_s2=nwu_to_ned(acc_nwu),
            quat_ned_frd=quat_nwu_flu_to_ned_frd(quat),
            angular_velocity_frd_rad_s=flu_to_frd(w_flu),
            specific_force_frd_m_s2=flu_to_frd(sf_flu),
            on_ground=self._feet_on_ground(),
        )

    def _feet_on_ground(self) -> bool:
        if not self._contacts.on:
            return False  # the readout's forward skipped collision detection: no contact was possible
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            if (c.geom1 == self._ground_geom and c.geom2 in self._foot_geoms) or (
                c.geom2 == self._ground_geom and c.geom1 in self._foot_geoms
            ):
                return True
        return False

    def mount_wrench(self) -> MountWrench:
        """The wrench the arm (base included) exerts on the UAV, in FRD about the UAV COM."""
        self._forward()
        d = self.data
        f_site = d.sensordata[self._s_force : self._s_force + 3]
        t_site = d.sensordata[self._s_torque : self._s_torque + 3]
        # Site frame = UAV body frame (the base is welded without rotation); sensors give the wrench
        # the UAV exerts on the arm subtree, about the site. The UAV feels the opposite.
        r_flu = d.site_xpos[self._mount_site] - d.xpos[self._uav_body]
        r_flu = d.xmat[self._uav_body].reshape(3, 3).T @ r_flu
        force_flu = -f_site
        torque_flu = -(t_site + np.cross(r_flu, f_site))
        return MountWrench(self.time_us, flu_to_frd(force_flu), flu_to_frd(torque_flu))

    def arm_state(self) -> ArmState:
        d = self.data
        th = d.qpos[self._hinge_qpos[self._independent]] * self._independent_sign
        th_dot = d.qvel[self._hinge_dof[self._independent]] * self._independent_sign
        travel = self.vehicle.gripper.finger_travel_m / 2
        return ArmState(th.copy(), th_dot.copy(), float(d.qpos[self._finger_qpos] / travel))

    def coupling_error_rad(self) -> float:
        """Largest violation of the virtual-joint couplings (q2 = q1, q5 = q4, q6 = -q3)."""
        q = self.data.qpos[self._hinge_qpos]
        links = self.vehicle.arm.links
        err = 0.0
        for i, lk in enumerate(links):
            j = self._independent[lk.theta_source]
            err = max(err, abs(q[i] * lk.theta_sign - q[j] * links[j].theta_sign))
        return err

    def rotor_state(self) -> RotorState:
        return RotorState(self.rotors.omega_rad_s.copy(), self.rotors.thrust_n(), self.rotors.yaw_moment_frd_n_m())

    def tendon_state(self) -> TendonState | None:
        if self.transmission is None:
            return None
        d = self.data
        th = d.qpos[self._hinge_qpos[self._independent]] * self._independent_sign
        th_dot = d.qvel[self._hinge_dof[self._independent]] * self._independent_sign
        psi, psi_dot = d.qpos[self._cap_qpos], d.qvel[self._cap_dof]
        broken = tuple(self.transmission.broken)
        f = self.transmission.forces(th, th_dot, psi, psi_dot, latch=False)  # only stepping latches a break
        return TendonState(CABLE_NAMES, np.asarray(f.tensions_n), broken, psi.copy())

    def shaft_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Drive shaft angles and rates (capstans in atdm; joint shafts in serial)."""
        d = self.data
        if self.transmission is not None:
            return d.qpos[self._cap_qpos].copy(), d.qvel[self._cap_dof].copy()
        st = self.arm_state()
        return SERIAL_SHAFT_RATIO * st.angles_rad, SERIAL_SHAFT_RATIO * st.rates_rad_s

    def hover_command(self) -> float:
        """The rotor command that holds the whole vehicle in a level hover."""
        return self.rotors.hover_command(
            float(np.sum(self.model.body_mass)) - self._world_object_mass(), self.vehicle.environment.gravity_m_s2
        )

    def _world_object_mass(self) -> float:
        return float(sum(ob[3] for ob in self.scene.objects))  # (name, half, pos, mass[, yaw])

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised so far (name -> count); a healthy run has none."""
        out = {}
        for i, w in enumerate(self.data.warning):
            if w.number:
                out[mujoco.mjtWarning(i).name] = int(w.number)
        return out
