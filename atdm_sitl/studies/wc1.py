"""Working condition 1 (docs/model.md §8.2): the coupling disturbance with the UAV held fixed.

Both arms (``atdm``: every actuator on the base; ``serial``: actuators in the links) run the motion of
:func:`atdm_sitl.studies.motions.working_condition_1` on a welded UAV. The TRUE disturbance is the
wrench the mount force/torque sensor measures (turned into the wrench on the UAV, about its COM, FRD);
the complete analytic model of :mod:`atdm_sitl.studies.disturbance`, fed the ACTUAL hinge motion, is
computed beside it, and so is the paper's formula as printed (docs/model.md §7.1).

**Sampling.** The plant's sensors and accelerations after ``mj_step`` describe the state before that
step (docs/toolchain.md §1.2). So each sample k pairs the state (qpos, qvel) saved just before step k with
the sensor readings, qacc and subtree COM that step computed from it: one consistent instant, with no
second ``mj_forward`` per step.

**What "the disturbance" includes** (``gravity``; the paper is about the coupling, not the weight):

``rest`` (default)
    Gravity included, the static wrench of the rest pose (the arm hanging at th = 0, at rest: its
    weight, and the small moment of the weight about the UAV COM) subtracted. This is the change of the mount wrench the hovering UAV has to reject: the
    inertial coupling plus the moment of the arm's weight as its COM moves (the paper's tau_dis
    has that term, m r_oc x g; at the rest pose r_oc lies under the UAV COM, so the subtracted torque
    is nearly zero and the subtracted force is exactly the weight).
``inertial``
    Gravity excluded: the pure inertial coupling -sum m_i a_i, -sum (r_i x m_i a_i + dH_i/dt). The
    measured series is the sensor minus the arm's weight wrench, computed from MuJoCo's own subtree
    mass and COM at each sample (the weight is exactly what gravity adds to the sensor).
``total``
    Everything the sensor measures, the constant weight included.

Metrics (MAV and RMSV of |F| and |tau|, :mod:`.wc1_report`) are taken over motion time
[0, duration), i.e. whole periods of the pure sinusoid after the smooth start
(:mod:`atdm_sitl.studies.motions`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import mujoco
import numpy as np

from atdm_sitl.errors import UsageError
from atdm_sitl.frames import flu_to_frd
from atdm_sitl.plant.mjcf import CAPSTAN_ROLES, FIXED_UAV_HEIGHT_M, VARIANTS
from atdm_sitl.plant.plant import Plant
from atdm_sitl.studies import motions
from atdm_sitl.studies.disturbance import (
    ArmMassModel,
    CouplingWrench,
    HingeMotion,
    ReferenceDisturbance,
    UavMotion,
    WrenchSeries,
    arm_mass_model,
    capstan_motion,
    capstan_reaction_share,
    coupling_and_reference,
    coupling_wrench,
    hinge_motion_from_angles,
    reference_disturbance,
)
from atdm_sitl.studies.wc1_report import SweepResult, SweepRow, Wc1Result, summarize
from atdm_sitl.vehicle.config import ACTUATOR_ROLES, VehicleConfig

GravityMode = Literal["rest", "inertial", "total"]
GRAVITY_MODES: dict[GravityMode, str] = {
    "rest": "gravity included; the static wrench of the arm hanging at rest at th = 0 subtracted",
    "inertial": "gravity excluded: the inertial coupling of the motion only",
    "total": "everything the mount sensor measures, the arm's constant weight included",
}
_HINGES = tuple(f"j{i}" for i in range(1, 8))


@dataclass(frozen=True, slots=True)
class Wc1Options:
    duration_s: float = 20.0
    physics_dt_s: float = 0.001
    lead_in_s: float = motions.DEFAULT_LEAD_IN_S
    settle_s: float = motions.DEFAULT_SETTLE_S
    gravity: GravityMode = "rest"
    #: Write one Rerun recording per arm here (``wc1_atdm.rrd``, ``wc1_serial.rrd``); None = none.
    record_dir: Path | None = None

    def __post_init__(self) -> None:
        if not self.duration_s > 0:
            raise UsageError(f"duration must be > 0 s, got {self.duration_s}")
        if self.gravity not in GRAVITY_MODES:
            raise UsageError(f"gravity mode must be one of {', '.join(GRAVITY_MODES)}; got {self.gravity!r}")


# ---- one arm's run -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ArmRun:
    """One simulated run of one arm: what was commanded, what moved, what the sensor measured, and the
    analytic models evaluated on it (each once; the gravity modes are arithmetic on these)."""

    variant: str
    mass_model: ArmMassModel
    time_s: np.ndarray  # motion time of each sample; the lead-in is t < 0
    window: np.ndarray  # samples the metrics use (t in [0, duration))
    commanded: motions.MotionSample
    angles_rad: np.ndarray  # actual independent angles (n x 4)
    actual_motion: HingeMotion
    measured_total: WrenchSeries  # the mount sensor, as the UAV feels it (gravity included)
    measured_weight: WrenchSeries  # the arm subtree's weight, from MuJoCo's subtree mass and COM
    measured_rest: WrenchSeries  # that weight wrench with the arm at rest at th = 0 (one sample)
    model_actual: CouplingWrench  # the complete model on the actual hinge and capstan motion
    model_commanded: CouplingWrench  # ... on the commanded trajectory (perfect tracking, rigid cables)
    reference_actual: (
        ReferenceDisturbance  # the paper's formula as printed (docs/model.md §7.1), actual motion, gravity included
    )
    model_rest: WrenchSeries  # the complete model's weight wrench at th = 0 (one sample)
    reference_rest: ReferenceDisturbance  # the printed formula at rest at th = 0 (one sample)
    coupling_error_max_rad: float
    tracking_error_max_rad: float

    def measured(self, gravity: GravityMode) -> WrenchSeries:
        if gravity == "inertial":
            return self.measured_total.minus(self.measured_weight)
        return self.measured_total.minus(self.measured_rest) if gravity == "rest" else self.measured_total

    def model(self, gravity: GravityMode, *, commanded: bool = False) -> WrenchSeries:
        """The complete analytic model on the actual (or the commanded) motion."""
        w = (self.model_commanded if commanded else self.model_actual).with_gravity(gravity != "inertial")
        return w.minus(self.model_rest) if gravity == "rest" else w

    def reference(self, gravity: GravityMode) -> ReferenceDisturbance:
        """The paper's formula as printed (docs/model.md §7.1), on the actual motion (``force_completed`` adds -m r_oc_ddot)."""
        r = self.reference_actual
        if gravity == "inertial":
            return dataclasses.replace(r, torque_printed_frd_n_m=r.torque_printed_frd_n_m - r.torque_gravity_frd_n_m)
        if gravity == "rest":
            z = self.reference_rest
            return dataclasses.replace(
                r,
                force_printed_frd_n=r.force_printed_frd_n - z.force_printed_frd_n,
                force_completed_frd_n=r.force_completed_frd_n - z.force_completed_frd_n,
                torque_printed_frd_n_m=r.torque_printed_frd_n_m - z.torque_printed_frd_n_m,
            )
        return r

    def capstan_reaction_n_m(self) -> np.ndarray:
        return capstan_reaction_share(self.mass_model, self.actual_motion)


#: What a study reports as it goes: what it is simulating now and the whole study's fraction done, 0..1.
StudyProgress = Callable[[str, float], None]
#: Physics steps between two progress reports of one arm run (a second of simulation at 1 kHz).
PROGRESS_STEPS = 1000


def simulate_arm(
    vehicle: VehicleConfig,
    variant: str,
    motion: motions.ArmMotion,
    options: Wc1Options,
    mass_model: ArmMassModel | None = None,
    progress: Callable[[float], None] | None = None,
) -> ArmRun:
    """Run ``motion`` on one arm with the UAV welded in the air, sampling every physics step.

    ``mass_model`` (default: :func:`arm_mass_model` of ``vehicle``) is what the analytic models use.
    ``progress``, if given, is called with the fraction of the steps done every :data:`PROGRESS_STEPS`.
    """
    if variant not in VARIANTS:
        raise UsageError(f"variant must be one of {', '.join(VARIANTS)}; got {variant!r}")
    plant = Plant(vehicle, variant, fix_uav=True, physics_dt_s=options.physics_dt_s)
    m, d = plant.model, plant.data
    base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "base")
    uav = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "uav")
    plant.reset(np.zeros(4))  # the rest pose whose static wrench "rest" subtracts
    com_rest = d.subtree_com[base].copy()
    plant.reset(motion.start_angles_rad())
    dt = plant.physics_dt_s
    n_lead = round(-motion.start_time_s / dt)
    n = n_lead + round(options.duration_s / dt)
    t = (np.arange(n) - n_lead) * dt
    cmd = motion.sample(t)

    def ids(kind, names):
        return [mujoco.mj_name2id(m, kind, x) for x in names]

    hinge = ids(mujoco.mjtObj.mjOBJ_JOINT, _HINGES)
    hq, hv = m.jnt_qposadr[hinge], m.jnt_dofadr[hinge]
    site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "arm_mount")
    s_f = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "mount_force")]
    s_t = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, "mount_torque")]

    qpos, qvel, qacc = np.empty((n, m.nq)), np.empty((n, m.nv)), np.empty((n, m.nv))
    sens, com = np.empty((n, m.nsensordata)), np.empty((n, 3))
    shafts = shaft_targets(plant, cmd.angles_rad).tolist()
    set_shafts, step = plant.drive.set_shaft_targets, plant.step
    # MjData's arrays are views of its buffers for its lifetime: resolve them once.
    d_qpos, d_qvel, d_qacc, d_sens, d_com = d.qpos, d.qvel, d.qacc, d.sensordata, d.subtree_com
    chunk = n if progress is None else PROGRESS_STEPS  # the step loop itself stays free of reporting
    with _recorder(plant, options, variant) as rec:
        for first in range(0, n, chunk):
            for k in range(first, min(first + chunk, n)):
                set_shafts(shafts[k])  # = plant.set_arm_targets(cmd.angles_rad[k]), precomputed for speed
                qpos[k] = d_qpos
                qvel[k] = d_qvel
                step()
                # mj_step's forward pass was evaluated at the state saved above (see module docstring).
                qacc[k] = d_qacc
                sens[k] = d_sens
                com[k] = d_com[base]
                # After this step's reads: a due sample refreshes MuJoCo's derived quantities (it does
                # not change the trajectory, recording/recorder.py), which the next step recomputes anyway.
                if rec is not None and rec.sample(plant):
                    rec.log_arm_targets(plant.time_us, cmd.angles_rad[k])
            if progress is not None:
                progress(min(first + chunk, n) / n)

    # Welded UAV: the site and body frames are constant; take them from the last forward pass.
    r_uav = d.xmat[uav].reshape(3, 3)
    r_site = r_uav.T @ d.site_xmat[site].reshape(3, 3)
    p_site = r_uav.T @ (d.site_xpos[site] - d.xpos[uav])
    f_site = sens[:, s_f : s_f + 3] @ r_site.T  # what the UAV exerts on the arm, body axes
    t_site = sens[:, s_t : s_t + 3] @ r_site.T
    measured = WrenchSeries(flu_to_frd(-f_site), flu_to_frd(-(t_site + np.cross(p_site, f_site))))
    g = vehicle.environment.gravity_m_s2
    weight_flu = np.array([0.0, 0.0, -g]) * float(m.body_subtreemass[base])

    def weight_at(subtree_com: np.ndarray) -> WrenchSeries:
        r_com = (np.atleast_2d(subtree_com) - d.xpos[uav]) @ r_uav
        return WrenchSeries(
            flu_to_frd(np.broadcast_to(weight_flu, r_com.shape)), flu_to_frd(np.cross(r_com, weight_flu))
        )

    mass_model = arm_mass_model(vehicle, variant) if mass_model is None else mass_model
    q = qpos[:, hq]
    qd = qvel[:, hv]
    qdd = qacc[:, hv]
    th = q[:, _independent(vehicle)] * _independent_sign(vehicle)
    if variant == "atdm":
        cap = ids(mujoco.mjtObj.mjOBJ_JOINT, [f"capstan_{r}" for r in CAPSTAN_ROLES])
        cv = m.jnt_dofadr[cap]
        actual = HingeMotion(q, qd, qdd, qvel[:, cv], qacc[:, cv])
    else:
        actual = HingeMotion(q, qd, qdd)
    commanded = hinge_motion_from_angles(mass_model, cmd.angles_rad, cmd.rates_rad_s, cmd.accelerations_rad_s2)
    uav_still = UavMotion.fixed(n, g)
    zero = np.zeros((1, 4))
    rest = hinge_motion_from_angles(mass_model, zero, zero, zero)
    window = t >= -0.5 * dt
    model_actual, reference_actual = coupling_and_reference(mass_model, actual, uav_still)
    return ArmRun(
        variant,
        mass_model,
        t,
        window,
        cmd,
        th,
        actual,
        measured,
        weight_at(com),
        weight_at(com_rest),
        model_actual,
        coupling_wrench(mass_model, commanded, uav_still),
        reference_actual,
        coupling_wrench(mass_model, rest, UavMotion.fixed(1, g)).weight,
        reference_disturbance(mass_model, rest, UavMotion.fixed(1, g)),
        _coupling_error(vehicle, q),
        float(np.abs(th - cmd.angles_rad)[window].max()),
    )


def shaft_targets(plant: Plant, angles_rad: np.ndarray) -> np.ndarray:
    """Drive shaft targets (n x 4) for joint targets (n x 4), exactly what :meth:`Plant.set_arm_targets`
    computes per call (clamp to the joint limits, then the plant's shaft map), for a whole trajectory."""
    lo = np.asarray(plant.vehicle.arm.joints.lower_rad)
    hi = np.asarray(plant.vehicle.arm.joints.upper_rad)
    th = np.clip(np.asarray(angles_rad, dtype=float), lo, hi)
    if plant.transmission is None:
        return plant.shaft_targets_for(th)  # the serial map is a constant ratio: broadcasts over rows
    return capstan_motion(plant.vehicle.tendons, th, np.zeros_like(th), np.zeros_like(th))[0]


def _coupling_error(vehicle: VehicleConfig, q: np.ndarray) -> float:
    """Largest violation of the virtual-joint couplings over the run (as Plant.coupling_error_rad)."""
    links = vehicle.arm.links
    ind = _independent(vehicle)
    err = 0.0
    for i, lk in enumerate(links):
        j = ind[lk.theta_source]
        err = max(err, float(np.abs(q[:, i] * lk.theta_sign - q[:, j] * links[j].theta_sign).max()))
    return err


def _independent(vehicle: VehicleConfig) -> list[int]:
    links = vehicle.arm.links
    return [next(i for i, lk in enumerate(links) if lk.theta_source == k) for k in range(4)]


def _independent_sign(vehicle: VehicleConfig) -> np.ndarray:
    links = vehicle.arm.links
    return np.array([links[i].theta_sign for i in _independent(vehicle)], dtype=float)


def assumptions(vehicle: VehicleConfig, motion: motions.ArmMotion, options: Wc1Options) -> dict:
    """Every choice behind the numbers (JSON-ready; the CLI prints it with the results)."""
    return {
        "gravity": options.gravity,
        "gravity_meaning": GRAVITY_MODES[options.gravity],
        "link_com": vehicle.arm.link_com,
        "serial_actuator_placement": vehicle.serial_arm.actuator_placement,
        "actuator_kinds": {role: vehicle.actuator(role).kind for role in ACTUATOR_ROLES},
        "atdm_actuators": "all on the base (fixed to the UAV); joints moved by the TAT tendons",
        "capstan_reflected_inertia_kg_m2": {role: vehicle.reflected_inertia_kg_m2(role) for role in CAPSTAN_ROLES},
        "capstan_reacting_inertia_kg_m2": dict(
            zip(CAPSTAN_ROLES, arm_mass_model(vehicle, "atdm").capstan_inertias_kg_m2)
        ),
        "mount": {
            "uav": f"welded {FIXED_UAV_HEIGHT_M:g} m above the ground, level",
            "arm_frame0_position_flu_m": list(vehicle.arm.mount_position_m),
            "arm_frame0_x_axis_flu": list(vehicle.arm.mount_x_axis),
            "arm_frame0_z_axis_flu": list(vehicle.arm.mount_z_axis),
            "base_com_flu_m": list(vehicle.base.com_m),
        },
        "wrench": "the mount force/torque sensor, as the arm (base included) acts on the UAV, body FRD, "
        "torque about the UAV COM",
        "duration_s": options.duration_s,
        "physics_dt_s": options.physics_dt_s,
        "lead_in_s": motion.lead_in_s,
        "settle_s": motion.settle_s,
        "start_angles_rad": motion.start_angles_rad().tolist(),
        "metrics_window": f"motion time [0, {options.duration_s:g}) s, after the smooth start "
        "(rest at the start pose, then a C2 velocity ramp onto the sinusoid)",
        "motion": {
            "name": motion.name,
            "independent_amplitudes_rad": list(motion.amplitudes_rad),
            "physical_amplitudes_rad": list(motion.physical_amplitudes_rad()),
            "periods_s": list(motion.periods_s),
            "mapping": "elbow angle = 2 th1 and wrist bend = 2 th3, so the paper's pi/2 is pi/4 per "
            "virtual joint (= the limits); th2 (bending direction) swings to its pi/4 limit; "
            "th4 (roll) pi/2; th_k = A_k sin(2 pi t / T_k), all in phase",
        },
        "drives": "ideal position servos (20 Hz) on the capstans (atdm) or the joints (serial)",
    }


def _recorder(plant: Plant, options: Wc1Options, variant: str):
    """A FlightRecorder of this arm's run when ``options.record_dir`` asks for one, else a null context."""
    import contextlib

    if options.record_dir is None:
        return contextlib.nullcontext(None)
    from atdm_sitl.recording.recorder import FlightRecorder, RecorderOptions, RecordTarget

    path = Path(options.record_dir) / f"wc1_{variant}.rrd"
    path.parent.mkdir(parents=True, exist_ok=True)
    return FlightRecorder(plant, RecordTarget(path=path), RecorderOptions(recording_name=f"wc1 {variant}"))


def _share(progress: StudyProgress | None, label: str, index: int, count: int) -> Callable[[float], None] | None:
    """One arm run's progress as its share of a study of ``count`` runs."""
    if progress is None:
        return None
    return lambda fraction: progress(label, (index + fraction) / count)


def run_wc1(
    vehicle: VehicleConfig, options: Wc1Options = Wc1Options(), progress: StudyProgress | None = None
) -> Wc1Result:
    """Both arms through working condition 1; the disturbance per ``options.gravity``."""
    motion = motions.working_condition_1(options.lead_in_s, options.settle_s)
    variants = ("atdm", "serial")
    runs = tuple(
        simulate_arm(vehicle, v, motion, options, progress=_share(progress, v, i, len(variants)))
        for i, v in enumerate(variants)
    )
    return _result(vehicle, motion, options, runs)


def _result(vehicle, motion, options, runs) -> Wc1Result:
    atdm, serial = (summarize(r, options.gravity) for r in runs)
    info = assumptions(vehicle, motion, options)
    info["analytic_model_agreement"] = {
        r.variant: {
            "force_rel_rms_error": r.model_force_error,
            "torque_rel_rms_error": r.model_torque_error,
            "coupling_error_max_rad": r.coupling_error_max_rad,
            "tracking_error_max_rad": r.tracking_error_max_rad,
        }
        for r in (atdm, serial)
    }
    return Wc1Result(
        options, atdm, serial, atdm.force.ratio_to(serial.force), atdm.torque.ratio_to(serial.torque), info, runs
    )


# ---- the sweep over what the paper leaves open -------------------------------------------------


@dataclass(frozen=True, slots=True)
class SweepCase:
    wrist_drive: Literal["qdd_ne30_36", "xm430_w350"]  # the wrist pitch and yaw actuators
    placement: Literal["link_com", "joint"]  # the serial arm's actuators
    link_com: Literal["midpoint", "origin"]
    gravity: GravityMode

    def vehicle(self, base: VehicleConfig) -> VehicleConfig:
        acts = tuple(
            dataclasses.replace(a, kind=self.wrist_drive) if a.role in ("wrist_pitch", "wrist_yaw") else a
            for a in base.actuators
        )
        return dataclasses.replace(
            base,
            actuators=acts,
            arm=dataclasses.replace(base.arm, link_com=self.link_com),
            serial_arm=dataclasses.replace(base.serial_arm, actuator_placement=self.placement),
        )


def sweep_cases() -> tuple[SweepCase, ...]:
    """Every combination; the first is the packaged vehicle's default with the default gravity mode."""
    return tuple(
        SweepCase(w, p, c, g)
        for w in ("qdd_ne30_36", "xm430_w350")
        for p in ("link_com", "joint")
        for c in ("midpoint", "origin")
        for g in ("rest", "inertial")
    )


def _arm_key(case: SweepCase, variant: str) -> tuple:
    """What makes an arm run distinct in the sweep: the serial placement does not change the atdm arm."""
    return (variant, case.wrist_drive, case.link_com, case.placement if variant == "serial" else None)


def run_sweep(
    vehicle: VehicleConfig,
    options: Wc1Options = Wc1Options(),
    cases: tuple[SweepCase, ...] | None = None,
    progress: StudyProgress | None = None,
) -> SweepResult:
    """The study over :func:`sweep_cases`. Each distinct arm model is simulated once (the gravity mode
    is a way of reading the same run; the serial placement does not change the atdm arm)."""
    motion = motions.working_condition_1(options.lead_in_s, options.settle_s)
    cases = cases or sweep_cases()
    count = len({_arm_key(c, v) for c in cases for v in ("atdm", "serial")})
    cache: dict[tuple, ArmRun] = {}
    rows = []
    for case in cases:
        v = case.vehicle(vehicle)
        results = []
        for variant in ("atdm", "serial"):
            key = _arm_key(case, variant)
            if key not in cache:
                label = f"{variant}, wrist {case.wrist_drive}, link COM {case.link_com}"
                if variant == "serial":
                    label += f", actuators at {case.placement}"
                share = _share(progress, label, len(cache), count)
                cache[key] = simulate_arm(v, variant, motion, options, progress=share)
            results.append(summarize(cache[key], case.gravity))
        a, s = results
        rows.append(SweepRow(case, a, s, a.force.ratio_to(s.force), a.torque.ratio_to(s.torque)))
    info = assumptions(vehicle, motion, options)
    for key in ("gravity", "gravity_meaning", "link_com", "serial_actuator_placement", "actuator_kinds"):  # type: ignore[assignment]  # a name reused for the info keys
        info.pop(key)
    info["swept"] = {
        "wrist_drive": "kind of the wrist pitch and yaw actuators (roll and gripper stay XM430)",
        "placement": "serial arm: actuators at the COM of the preceding link, or at the joint",
        "link_com": "link COM at the segment midpoint, or at the MD-H frame origin",
        "gravity": GRAVITY_MODES,
    }
    return SweepResult(tuple(rows), info)


__all__ = [
    "GRAVITY_MODES",
    "ArmRun",
    "StudyProgress",
    "SweepCase",
    "Wc1Options",
    "assumptions",
    "run_sweep",
    "run_wc1",
    "simulate_arm",
    "sweep_cases",
]
