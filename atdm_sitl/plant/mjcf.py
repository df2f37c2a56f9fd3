"""MJCF of the ATDM hexrotor and its arm, generated from the vehicle file.

Two variants share every link (docs/model.md §6.1):

``atdm``
    Every arm and gripper actuator sits on the base, fixed to the UAV. The joints are moved only
    through tendons: four capstan hinges on the base (elbow, wrist pitch, wrist yaw, roll) carry the
    motors' rotor inertia reflected through their gearboxes (J_rotor G^2), of which the rotor's own
    angular momentum (J_rotor G psi_dot) reacts on the UAV. The cable forces themselves are computed by :mod:`atdm_sitl.plant.cables` and applied
    as generalised forces each step (MuJoCo's tendons are linear in joint space; these are not).
``serial``
    The conventional arm: the mass and inertia of each joint's actuator, and of the gripper's,
    move into the arm (at the COM of the link preceding the joint, the paper's conservative
    placement, or at the joint), and the joints are driven directly.

Both have the same total mass: in ``serial`` the base keeps its structure but loses the actuators.

Structure (names are the contract with :mod:`atdm_sitl.plant.plant`; resolved once there)::

    world (NWU)
    ├─ ground (plane)
    └─ uav (freejoint, or welded with fix_uav) — sites imu, thrust0..5, arm_mount
       └─ base (welded)  — force/torque sensors "mount_force"/"mount_torque" at site arm_mount
          ├─ capstan_<dof> (hinge, atdm only)
          └─ link1 … link7 (MD-H chain, hinges j1..j7) ─ fingers (slides)

Coupled virtual joints (docs/model.md §3.4): q2 = q1 (rolling elbow), q5 = q4 (wrist bend) and
q6 = -q3 (wrist direction, theta_6 = -th2 per docs/paper-inconsistencies.md §1) are joint equality constraints with a stiff
``solref`` (time constant 2 physics steps, the fastest MuJoCo integrates stably, impedance 0.9999), which
keeps the coupling error near 2e-5 rad in the WC1 motion (tested: below 1e-3 rad).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Literal

import numpy as np

from atdm_sitl.arm.mounted import GRIPPER_LENGTH_M
from atdm_sitl.plant.mjcf_arm import build_chain as _build_chain
from atdm_sitl.plant.mjcf_arm import link_com_in_frame
from atdm_sitl.plant.mjcf_xml import VEHICLE_COLLISION as _VEHICLE
from atdm_sitl.plant.mjcf_xml import combine as _combine
from atdm_sitl.plant.mjcf_xml import fmt as _fmt
from atdm_sitl.plant.mjcf_xml import inertial as _inertial
from atdm_sitl.plant.mjcf_xml import inertial_full as _inertial_full
from atdm_sitl.plant.mjcf_xml import sub as _sub
from atdm_sitl.rotations import from_matrix
from atdm_sitl.vehicle.config import VehicleConfig

Variant = Literal["atdm", "serial"]
VARIANTS: tuple[Variant, ...] = ("atdm", "serial")

#: Independent angle k (th1..th4) -> the MuJoCo hinge that carries it directly.
INDEPENDENT_JOINTS = ("j1", "j3", "j4", "j7")
#: The capstans of the atdm variant, in the order of :data:`atdm_sitl.vehicle.config.ACTUATOR_ROLES`
#: minus the gripper (whose XM430 drives the fingers through a position actuator).
CAPSTAN_ROLES = ("elbow", "wrist_pitch", "wrist_yaw", "wrist_roll")

# Collision filtering: vehicle geoms never collide with each other (the arm may pass the base in
# simulation: self-collision is not what the studies are about), but collide with the world.
_WORLD = {"contype": "1", "conaffinity": "2"}
#: Free objects (grasp targets) collide with everything.
OBJECT_COLLISION = {"contype": "1", "conaffinity": "3"}

#: Landing gear: the feet's contact is a compliant, overdamped leg, not a rigid ball. MuJoCo solref
#: (time constant 40 ms, damping ratio 2): stiffness 1/(0.04*2)^2 = 156 s^-2 (a ~2 Hz leg), damping
#: 2/0.04 = 50 s^-1, so an impact is absorbed over ~8 cm of stroke at 4.4 m/s (a 1 m fall) and
#: ~12 cm at 7 m/s (2.5 m) without a rebound; the statics are untouched (the impedance keeps it
#: within 1 mm of its resting height). Why it matters: the vehicle stands tall on a narrow gear (COM
#: 0.40 m above the feet and 4.7 cm ahead of their centre with the arm stowed: it tips over past
#: ~27 deg forward, ~37 deg back). With the default stiff contact (5 ms, ratio 1) a fall with the
#: rotors stopped lands on one pair of feet first (2 deg of pitch is 2 cm of height across the gear,
#: 5 ms at 4 m/s), which stops that side within a few ms; the impulse, 0.2-0.3 m from the COM, spins
#: the vehicle up to ~3 rad/s and rebounds it by up to 10-20 cm, more than the ~5 J that lift the
#: COM over the rear feet. The hard stop also swings the stowed arm into the ground (its gripper
#: hangs 6 cm above it), and the elbow cable snaps at its 270 N breaking load. Free fall itself adds
#: no moment: spin-down scales all six thrusts and yaw reactions by the same factor, so the hover's
#: zero net moment about the COM stays zero.
#: Measured with tests/test_plant_gear.py's drops (2 deg tilt, 0.15 rad/s, 0.3 m/s drift, rotors
#: stopped), 40 each: upright after a fall of 1 / 2 / 3 m in 12 / 4 / 3 with the stiff contact, 40 /
#: 40 / 40 with this one (max rebound 101-195 mm vs 9-21 mm). From a hover (30 each): a cable broken
#: after a 0.2 / 0.3 / 0.4 / 0.6 m fall in 27 / 29 / 29 / 30 with the stiff contact, 0 / 0 / 7 / 21
#: with this one. priority 1: the feet's solref and friction govern their contacts (MuJoCo otherwise
#: averages solref with the ground's).
GEAR_SOLREF = "0.04 2"

FIXED_UAV_HEIGHT_M = 3.0
_CAPSTAN_MASS_KG = 1e-3  # capstan bodies carry inertia, not mass: the motor mass is in the base
_GRIPPER_LENGTH_M = GRIPPER_LENGTH_M  # finger length beyond frame 7 (the arm's tips: atdm_sitl.arm.mounted)


@dataclass(frozen=True, slots=True)
class SceneOptions:
    """What besides the vehicle goes into the scene."""

    variant: Variant = "atdm"
    physics_dt_s: float = 0.001
    fix_uav: bool = False
    #: UAV start position in the world (NWU, m); None = resting on its landing gear at the origin
    #: (or FIXED_UAV_HEIGHT_M above it when the UAV is welded).
    start_position_nwu_m: tuple[float, float, float] | None = None
    start_angles_rad: tuple[float, float, float, float] | None = None  # None = the stow pose
    #: (name, size_m (half extents), position_nwu_m, mass_kg[, yaw_rad]) of free boxes to grasp; the
    #: optional yaw turns the box about the world's up axis (counter-clockwise, NWU).
    objects: tuple[tuple, ...] = ()
    #: (name, size_m (half extents), position_nwu_m[, friction]) of static boxes (tables, pedestals).
    #: The optional sliding friction governs every contact with the fixture (geom priority 1; MuJoCo
    #: otherwise takes the larger of the two geoms' coefficients); without it, the default 1.0.
    fixtures: tuple[tuple, ...] = ()


def serial_actuator_sites(vehicle: VehicleConfig) -> dict[str, tuple[int, np.ndarray]]:
    """Where the serial arm carries each actuator: role -> (link index, or -1 for the base, point in
    that link's frame).

    "link_com" (the paper's conservative placement): at the COM of the link preceding the joint, the
    link its stator is fixed to. The elbow's preceding link is the fixed upper-arm segment (a_0 of
    frame 0, on the base); the wrist drives sit on the forearm (link 2); the roll drive on link 6;
    the gripper drive on link 7 (the end-effector's own link). "joint": at the joint axis origin.
    """
    arm = vehicle.arm
    if vehicle.serial_arm.actuator_placement == "link_com":
        upper_arm_mid = np.array([arm.links[0].a_m / 2, 0.0, 0.0])  # in frame 0 (base)
        return {
            "elbow": (-1, upper_arm_mid),
            "wrist_pitch": (1, link_com_in_frame(vehicle, 1)),
            "wrist_yaw": (1, link_com_in_frame(vehicle, 1)),
            "wrist_roll": (5, link_com_in_frame(vehicle, 5)),
            "gripper": (6, link_com_in_frame(vehicle, 6)),
        }
    return {
        "elbow": (0, np.zeros(3)),
        "wrist_pitch": (2, np.zeros(3)),
        "wrist_yaw": (3, np.zeros(3)),
        "wrist_roll": (6, np.zeros(3)),
        "gripper": (6, np.array([0.0, 0.0, _GRIPPER_LENGTH_M / 2])),
    }


def build_mjcf(vehicle: VehicleConfig, options: SceneOptions = SceneOptions()) -> str:
    """The complete scene (vehicle + ground + objects) as an MJCF string."""
    if options.variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {options.variant!r}")
    dt = options.physics_dt_s
    root = ET.Element("mujoco", model=f"atdm_{options.variant}")
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    # implicitfast: stable with the stiff joint damping/gear of the capstans at 1 kHz.
    ET.SubElement(
        root,
        "option",
        timestep=f"{dt:.6g}",
        gravity=_fmt([0, 0, -vehicle.environment.gravity_m_s2]),
        integrator="implicitfast",
    )
    vis = ET.SubElement(root, "visual")
    _sub(vis, "global", offwidth="1280", offheight="720")
    asset = ET.SubElement(root, "asset")
    _sub(
        asset,
        "texture",
        name="grid",
        type="2d",
        builtin="checker",
        rgb1=".25 .3 .35",
        rgb2=".35 .4 .45",
        width="512",
        height="512",
    )
    _sub(asset, "material", name="grid", texture="grid", texrepeat="8 8", reflectance="0.1")
    default = ET.SubElement(root, "default")
    _sub(default, "geom", friction="1.0 0.02 0.001", solref="0.005 1")
    _sub(default, "joint", damping=f"{vehicle.arm.joints.damping_n_m_s_rad:.6g}")

    world = ET.SubElement(root, "worldbody")
    _sub(world, "light", pos="0 0 6", dir="0 0 -1", directional="true")
    _sub(world, "geom", name="ground", type="plane", size="50 50 0.1", material="grid", **_WORLD)
    for name, half, pos, *friction in options.fixtures:
        # priority 2: above the finger pads' 1, so a pad on a fixture slides with the fixture's friction.
        mu = {"friction": f"{friction[0]:.6g} 0.02 0.001", "priority": "2"} if friction else {}
        _sub(world, "geom", name=name, type="box", size=_fmt(half), pos=_fmt(pos), rgba=".6 .5 .4 1", **mu, **_WORLD)
    for name, half, pos, mass, *yaw in options.objects:
        turn = {"quat": _fmt([math.cos(yaw[0] / 2), 0.0, 0.0, math.sin(yaw[0] / 2)])} if yaw else {}
        ob = _sub(world, "body", name=name, pos=_fmt(pos), **turn)
        _sub(ob, "freejoint", name=f"{name}_free")
        _sub(
            ob,
            "geom",
            name=f"{name}_geom",
            type="box",
            size=_fmt(half),
            mass=f"{mass:.6g}",
            rgba=".9 .3 .2 1",
            condim="4",
            friction="1.5 0.05 0.001",
            **OBJECT_COLLISION,
        )

    _build_vehicle(world, vehicle, options)
    _build_equalities_actuators_sensors(root, vehicle, options)
    ET.indent(root)
    return ET.tostring(root, encoding="unicode")


def resting_height_m(vehicle: VehicleConfig) -> float:
    """UAV COM height (m) at which its landing-gear feet touch the ground."""
    lowest = min(f[2] for f in vehicle.uav.gear_foot_positions_m)
    return -lowest + vehicle.uav.gear_foot_radius_m


def _build_vehicle(world: ET.Element, v: VehicleConfig, opt: SceneOptions) -> None:
    # A welded UAV (working condition 1) is held in the air, clear of the ground for any arm pose.
    default_start = (0.0, 0.0, FIXED_UAV_HEIGHT_M if opt.fix_uav else resting_height_m(v))
    start = opt.start_position_nwu_m or default_start
    uav = _sub(world, "body", name="uav", pos=_fmt(start))
    if not opt.fix_uav:
        _sub(uav, "freejoint", name="uav_free")
    _inertial(uav, (0, 0, 0), v.uav.mass_kg, v.uav.inertia_kg_m2)
    # Visual/collision shapes carry no mass (mass is in the inertial element).
    _sub(
        uav,
        "geom",
        name="uav_body",
        type="box",
        size=_fmt(v.uav.body_half_size_m),
        rgba=".2 .2 .25 1",
        mass="0",
        **_VEHICLE,
    )
    _sub(uav, "site", name="imu", pos="0 0 0", size="0.01")
    for i, p in enumerate(v.rotors.positions_flu_m()):
        _sub(
            uav,
            "geom",
            name=f"rotor_arm{i}",
            type="capsule",
            fromto=_fmt([0, 0, 0, *p]),
            size="0.012",
            rgba=".3 .3 .3 1",
            mass="0",
            contype="0",
            conaffinity="0",
        )
        color = ".2 .6 .9 0.5" if v.rotors.directions[i] > 0 else ".9 .6 .2 0.5"
        _sub(
            uav,
            "geom",
            name=f"prop{i}",
            type="cylinder",
            pos=_fmt(p),
            size=f"{v.rotors.propeller_radius_m:.4g} 0.004",
            rgba=color,
            mass="0",
            contype="0",
            conaffinity="0",
        )
        _sub(uav, "site", name=f"thrust{i}", pos=_fmt(p), size="0.01")
    for i, f in enumerate(v.uav.gear_foot_positions_m):
        _sub(
            uav,
            "geom",
            name=f"gear_leg{i}",
            type="capsule",
            fromto=_fmt([0, 0, -v.uav.body_half_size_m[2], *f]),
            size="0.008",
            rgba=".3 .3 .3 1",
            mass="0",
            contype="0",
            conaffinity="0",
        )
        _sub(
            uav,
            "geom",
            name=f"gear_foot{i}",
            type="sphere",
            pos=_fmt(f),
            size=f"{v.uav.gear_foot_radius_m:.4g}",
            rgba=".1 .1 .1 1",
            mass="0",
            condim="3",
            friction="1.2 0.02 0.001",
            priority="1",
            solref=GEAR_SOLREF,
            **_VEHICLE,
        )

    # The base hangs below the UAV; its top face is the arm mount (the F/T sensor site).
    mount_top = np.array(v.base.com_m) + np.array([0, 0, v.base.half_size_m[2]])
    base = _sub(uav, "body", name="base", pos=_fmt(mount_top))
    _sub(base, "site", name="arm_mount", pos="0 0 0", size="0.015")
    base_com = np.array(v.base.com_m) - mount_top
    serial = opt.variant == "serial"
    placements = serial_actuator_sites(v) if serial else {}
    moved = sum(v.actuator_mass_kg(r) for r in placements)  # actuator mass that leaves the base
    base_inertia = np.diag(v.base.inertia_kg_m2)
    # In atdm the capstan bodies carry _CAPSTAN_MASS_KG each; it comes out of the base so both
    # variants weigh the same.
    base_mass = v.base.mass_kg - moved - (0.0 if serial else len(CAPSTAN_ROLES) * _CAPSTAN_MASS_KG)
    # Actuators placed on frame-0 points stay on the base (the serial elbow drive on the upper arm).
    frame0_pos = np.array(v.arm.mount_position_m) - mount_top
    frame0_rot = v.arm.mount_rotation()
    base_mc = (base_mass, base_com, base_inertia * (base_mass / v.base.mass_kg))
    for role, (link_index, point) in placements.items():
        if link_index == -1:
            m_a = v.actuator_mass_kg(role)
            i_a = np.diag(v.actuator_inertia_kg_m2(role))
            base_mc = _combine(*base_mc, m_a, frame0_pos + frame0_rot @ point, frame0_rot @ i_a @ frame0_rot.T)
    _inertial_full(base, base_mc[1], base_mc[0], base_mc[2])
    _sub(
        base,
        "geom",
        name="base_box",
        type="box",
        pos=_fmt(base_com),
        size=_fmt(v.base.half_size_m),
        rgba=".4 .45 .5 1",
        mass="0",
        **_VEHICLE,
    )

    if not serial:
        _build_capstans(base, v, base_com)

    # MD-H frame 0 (the arm's fixed upper-arm segment a_0 hangs from it).
    frame0 = _sub(base, "body", name="arm_frame0", pos=_fmt(frame0_pos), quat=_fmt(from_matrix(frame0_rot)))
    _sub(
        frame0,
        "geom",
        name="upper_arm",
        type="capsule",
        fromto=_fmt([0, 0, 0, v.arm.links[0].a_m, 0, 0]),
        size="0.02",
        rgba=".7 .7 .75 1",
        mass="0",
        **_VEHICLE,
    )
    # A massless body is not allowed in MuJoCo; frame0 is welded to base, give it a negligible mass.
    _inertial(frame0, (0, 0, 0), 1e-6, (1e-10, 1e-10, 1e-10))
    _build_chain(frame0, v, placements)


def _build_capstans(base: ET.Element, v: VehicleConfig, base_com: np.ndarray) -> None:
    """One capstan hinge per tendon-driven DOF, on the base, axis along body y (any fixed axis works;
    the reaction torque on the UAV is about that axis, as on the real base where the motor shafts
    lie in the base plane)."""
    for k, role in enumerate(CAPSTAN_ROLES):
        # The capstan shaft must accelerate the rotor reflected through the gearbox, J_rotor G^2 (QDD:
        # 1.2e-6 * 36^2 = 1.6e-3 kg m^2), but the rotor's angular momentum, what reacts on the base,
        # is only J_rotor G psi_dot (it spins G times faster). So the body carries J_rotor G and the
        # hinge's armature (pure joint-space inertia, no reaction) the remaining J_rotor (G^2 - G).
        j_body = v.drive_reaction_inertia_kg_m2(role)
        j_armature = v.reflected_inertia_kg_m2(role) - j_body
        pos = base_com + np.array([-0.05 + 0.033 * k, 0.0, -0.01])
        cb = _sub(base, "body", name=f"capstan_{role}", pos=_fmt(pos))
        _inertial(cb, (0, 0, 0), _CAPSTAN_MASS_KG, (j_body, j_body, j_body))
        _sub(
            cb, "joint", name=f"capstan_{role}", type="hinge", axis="0 1 0", damping="0", armature=f"{j_armature:.10g}"
        )
        _sub(
            cb,
            "geom",
            name=f"capstan_{role}_geom",
            type="cylinder",
            size="0.011 0.006",
            zaxis="0 1 0",
            rgba=".8 .7 .2 1",
            mass="0",
            contype="0",
            conaffinity="0",
        )


def _build_equalities_actuators_sensors(root: ET.Element, v: VehicleConfig, opt: SceneOptions) -> None:
    # Coupling constraint stiffness: time constant 2 dt (the smallest MuJoCo integrates stably), damping
    # ratio 1, and an impedance of 0.9999 (default 0.9-0.95): with solimp 0.99/0.999 the wrist direction
    # pair drifted 1.2e-3 rad in the WC1 motion, with 0.9999 it stays near 2e-5 rad (measured).
    solref = f"{2 * opt.physics_dt_s:.6g} 1"
    solimp = "0.9999 0.9999 0.001"
    eq = ET.SubElement(root, "equality")
    _sub(eq, "joint", name="elbow_pair", joint1="j2", joint2="j1", polycoef="0 1 0 0 0", solref=solref, solimp=solimp)
    _sub(
        eq,
        "joint",
        name="wrist_bend_pair",
        joint1="j5",
        joint2="j4",
        polycoef="0 1 0 0 0",
        solref=solref,
        solimp=solimp,
    )
    sign6 = v.arm.links[5].theta_sign * v.arm.links[2].theta_sign
    _sub(
        eq,
        "joint",
        name="wrist_direction_pair",
        joint1="j6",
        joint2="j3",
        polycoef=f"0 {sign6} 0 0 0",
        solref=solref,
        solimp=solimp,
    )
    _sub(
        eq,
        "joint",
        name="finger_pair",
        joint1="finger_right",
        joint2="finger_left",
        polycoef="0 1 0 0 0",
        solref=solref,
        solimp=solimp,
    )

    act = ET.SubElement(root, "actuator")
    km = v.rotors.moment_coefficient_m
    for i, d in enumerate(v.rotors.directions):
        # Thrust along the rotor axis (site z = body up) and the reaction yaw moment: a CCW rotor (d=+1,
        # PX4 KM > 0) yaws the body clockwise seen from above, i.e. -z in FLU.
        _sub(
            act,
            "general",
            name=f"rotor{i}",
            site=f"thrust{i}",
            gear=_fmt([0, 0, 1, 0, 0, -d * km]),
            ctrlrange=f"0 {v.rotors.max_thrust_n * 1.05:.6g}",
        )
    # Gripper: a position servo on the fingers' opening, force-limited to the gripper's grip force.
    # kp = 3000 N/m saturates the 30 N limit once the fingers are 1 cm short of their target, so a
    # closed gripper squeezes an object with the full grip force (kv is integrated implicitly).
    travel = v.gripper.finger_travel_m / 2
    _sub(
        act,
        "position",
        name="gripper",
        joint="finger_left",
        kp="3000",
        kv="20",
        ctrlrange=f"0 {travel:.6g}",
        forcerange=f"{-v.gripper.max_force_n:.6g} {v.gripper.max_force_n:.6g}",
    )

    sens = ET.SubElement(root, "sensor")
    _sub(sens, "force", name="mount_force", site="arm_mount")
    _sub(sens, "torque", name="mount_torque", site="arm_mount")
    _sub(sens, "accelerometer", name="imu_accel", site="imu")
    _sub(sens, "gyro", name="imu_gyro", site="imu")
