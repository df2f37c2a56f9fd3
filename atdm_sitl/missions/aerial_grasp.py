"""Aerial grasp: take off, hover beside an object, reach it with the arm over CAN, grasp, carry it to
a second spot, put it down, return and land.

Flight: MAVSDK only (arm, takeoff, ``goto_location`` hover points, land), so it flies the embedded
autopilot and real PX4 alike. Arm: the CAN host drivers in THIS process — ``InnfosDriver`` over
python-can's ``socketcand`` client for the elbow and wrist drives, ``DynamixelDriver`` on the TTL
bus's pty for roll and gripper, ``ArmController`` on top — with the endpoints from the run's
``buses.json`` (``atdm-sitl run --can``). Against hardware, the same drivers take real buses.

Precision (what it takes for a parallel gripper to close on a 30 mm box from a hovering UAV):

- The scenario flies an RTK-grade GPS (``grasp.toml``: ~1 cm, converged before arming), as outdoor
  aerial manipulation does; a standalone receiver's 0.1-0.2 m wander is more than the opening.
- The scenario widens the hand (``[vehicle.gripper] finger_travel_m = 0.10``: a 112 mm opening,
  +-41 mm of margin on the box) and makes the box long sideways (+-6.8 cm under the pads).
- The hover wanders by centimetres; the arm compensates: at :data:`ARM_RATE_HZ` the script reads
  the vehicle's CURRENT estimated position (``position``, relative to home) and heading (roll and
  pitch too with ``use_estimated_tilt``) from telemetry, and solves the arm's inverse kinematics
  (damped least squares on :func:`atdm_sitl.plant.kinematics.jacobian`, position only, with a
  posture term, within the joint limits) so the finger tips stay on the object's known position.
- The vertical search is carried by the VEHICLE (:meth:`ArmTracker.descend`): from a hover where
  the tips hang well above the object, the hover setpoint goes down at DESCENT_SPEED_M_S while the
  arm keeps the tips over the object at its nominal posture, until the tips stand on the pedestal
  beside the object (the open fingers straddle it); the gripper closes right there, the vehicle
  pressing the hand onto the pedestal (PICK_PRESS_M) and the tips' height held relative to the
  vehicle, once the tips are over the object (CLOSE_WITHIN_M). From a fixed
  hover the arm reaches only ~+-5 cm up or down with the hand vertical, less than the altitude
  estimate's error (4-7 cm measured); an arm-only search saturated the IK at the wrist limit and put
  the tips 3-8 cm short horizontally (bench/grasp_decomposition.py, which splits the tips' error
  into position estimate, attitude, joint reports and kinematics against MuJoCo's truth).
- Putting the object down is guarded (:meth:`ArmTracker.put_down`): the arm holds its nominal
  posture (hand, and so the held box, vertical) while the vehicle lowers it at a rate set in
  simulation time; the touch is the vehicle stalling on it, then a press checks it is seated and the
  drives' reports that the hand is level before the gripper opens. (The IK-compensated search of the
  pick tilted the hand by up to 25 deg there, and a box released beyond 31 deg falls on its side.)
- The hold is verified from the gripper servo's position over the TTL bus (it stalls at the
  object's width, current-based position mode: ``ArmController.configure``).

Poses: the scenario's poses are local NED relative to home on the GROUND; the autopilot's relative
altitude is that of the vehicle's centre of mass, which rests :func:`resting_height_m` above the
ground at home, so world down = -(relative altitude + resting height).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from atdm_sitl.can.arm import INNFOS_ROLES, ArmBlockedError
from atdm_sitl.errors import LimitError, UsageError
from atdm_sitl.missions.common import (
    DEFAULT_URL,
    MissionError,
    connected,
    distance_m,
    first_value,
    offset,
    wait_landed_and_disarmed,
    wait_ready,
)
from atdm_sitl.plant import kinematics

#: The finger tips (the ``end_effector`` site) in MD-H frame 7: the gripper is 0.08 m long along z7
#: (``atdm_sitl.plant.mjcf._GRIPPER_LENGTH_M``; a test checks this against the MuJoCo model).
TIP_IN_FRAME7_M = np.array([0.0, 0.0, 0.08])
#: mjcf's gripper: the pads span 0..0.05 m above the tips, the palm starts 0.06 m above them, and a
#: closed finger's pad face sits 6 mm from the hand's centre line (finger at +-6 mm, pad 0..8 mm out).
PAD_HEIGHT_M = 0.05
PALM_ABOVE_TIPS_M = 0.06
PAD_FACE_AT_CLOSED_M = 0.006
#: Our choice: the tips grasp this far above where they touched the surface the object stands on:
#: on it (the pads cover the object's whole height and the push of the first finger to touch acts
#: at its foot, so the object slides to the hand's centre instead of tipping; see grasp.toml).
GRASP_ABOVE_SURFACE_M = 0.0
#: The search by touch (ArmTracker.descend) starts with the tips this far above the nominal grasp
#: height (m): 13 cm above the surface by the estimate, clear of the 5 cm object's top even with the
#: altitude estimate 6 cm high (4-6 cm measured: the tips are then lower than the estimate says) ...
APPROACH_ABOVE_GRASP_M = 0.12
#: ... and ends this far below it (m; an estimate too LOW makes the contact come later) ...
SEEK_BELOW_SURFACE_M = 0.06
#: ... with the vehicle's hover setpoint going down at this speed (m/s; the arm compensates the
#: vehicle's lag behind it), a new goto every HOVER_STEP_M.
DESCENT_SPEED_M_S = 0.02
HOVER_STEP_M = 0.005
#: A contact: the tips as the drives report them (motor positions through the tendons, FK) stay this
#: far (m) above the tips commanded, on CONTACT_TICKS arm ticks in a row (one tick of drive lag
#: during a compensating move is not a contact). The drives' currents were tried first: during a
#: move their dynamics swing the force they imply by +-50-100 N, far more than a touch (measured).
CONTACT_LIFT_M = 0.008
CONTACT_TICKS = 2
#: ... or the tips this far (m) above their target: on the object's pedestal the stiff arm (tendons
#: ~3000 N m/rad) props the vehicle up rather than bending, so the vehicle stops following its
#: descending setpoint and the tips stop following the target (measured: the hand stood on the
#: pedestal while the joints tracked their commands to 1 mm). The arm moves near its nominal posture
#: here (within its reach), so the IK's own shortfall is small.
CONTACT_SHORT_M = 0.010
#: In the search, the arm's command gives up waiting for the drives after this long (s): held, that
#: is a contact when the tips are also CONTACT_BLOCKED_M above their command or target (the hand
#: on the pedestal props the vehicle and holds the drives back); else the loop goes on.
BLOCKED_S = 1.0
CONTACT_BLOCKED_M = 0.003
#: The put-down (ArmTracker.put_down). The arm holds its NOMINAL posture (hand vertical) and the
#: VEHICLE lowers the object. The search by touch with the arm compensating by IK (as at the pick)
#: put the box down tilted: the IK is position only and the arm has no redundancy in its plane, so
#: every cm the vehicle is off its nominal offset tilts the hand (and the held box with it, to
#: 0.1 deg) by ~2.5-3 deg (ArmGeometry.solve: 6 cm of stretch = 16 deg, 3 cm forward = 9 deg). The
#: wall-clock descent ran at ~7 cm/s of simulation time on a quiet machine (2 cm/s x the real-time
#: factor) and the vehicle lagged its setpoint by 5-7 cm; after the touch the IK turned the push into
#: more stretch (the arm on the pedestal props the vehicle up, the IK reaches further down: measured
#: on seed 20, the vehicle rose 3.4 cm and the hand tilted from 12 to 19 deg in the 2 s before the
#: touch was declared). A 30 x 50 mm cross-section released on its edge beyond atan(15/25) = 31 deg
#: falls on its side.
#:
#: First the vehicle settles at the start: over SETTLE_S of simulation time its estimate moved less
#: than SETTLE_DRIFT_M (after the arm's move to the nominal posture and a 0.3 m descent it hovered
#: 3-7 cm off its setpoint, drifting ~0.5 cm/s for ~8 s: measured). At most SETTLE_MAX_S.
SETTLE_S = 1.0
SETTLE_DRIFT_M = 0.005
SETTLE_MAX_S = 15.0
#: Then the setpoint goes down at PUT_DOWN_SPEED_M_S of SIMULATION time, never more than
#: PUT_DOWN_LEAD_M further below the estimate than it was at the start (a propped vehicle is pushed
#: down by the position controller's few-cm error only, ~1 N) ...
PUT_DOWN_SPEED_M_S = 0.015
PUT_DOWN_LEAD_M = 0.03
#: ... from this far above the expected touch (m; the pick's touch measured the altitude estimate's
#: error, and the box may hang up to ~2 cm below the tips in the grip) ...
PUT_DOWN_ABOVE_M = 0.08
#: ... down to at most this far below it (m): the estimate drifts by ~1 cm within a press, and a
#: seated box that a drift made look unseated lowers on (pressing no harder: PUT_DOWN_LEAD_M); with
#: 6 cm the seek's end came first once (measured, seed 1).
PUT_DOWN_BELOW_M = 0.12
#: ... until the vehicle STALLS: over STALL_S of simulation time its estimate went down less than
#: STALL_DESCENT_M while its setpoint stayed at least STALL_GAP_M further below it than at the start
#: (following freely it goes down ~2 cm in that time; the estimate's vertical noise on RTK is a few
#: mm, but the vehicle may also bob by +-1.5-2 cm with a 4-5 s period: measured, seed 0 -- a stall
#: is only a candidate, the press below decides). Simulation-time windows, not ticks: the script's
#: loop runs at 4-8 Hz of wall clock whatever the simulation's speed, so a count of ticks is a
#: different time span on a quiet and on a loaded machine.
STALL_S = 1.5
STALL_DESCENT_M = 0.005
STALL_GAP_M = 0.01
#: A stall is a seat only if the object holds the vehicle up: its setpoint at least SEAT_PRESS_M
#: below it for SEAT_S of simulation time, the estimate went down less than SEAT_SINK_M (free, the
#: autopilot brings its estimate onto the setpoint: 2-2.5 cm in that time, bobbing or not; the stalls
#: in the air on a bobbing vehicle sank 0.8-2.4 cm in 2 s under a 1.5 cm press: measured); else it
#: lowers on.
#: (Not the arm reaching down as a probe: pushed up by the stiff arm, the vehicle's height estimate
#: lagged the truth by 1-2 cm for 2-3 s, measured; the vehicle following its own setpoint is what
#: the estimate tracks.)
SEAT_PRESS_M = 0.025
SEAT_S = 2.5
SEAT_SINK_M = 0.01
#: Level: the hand (the drives' reported angles) within this of the body's vertical before opening
#: (rad; our margin: a sixth of the 31 deg at which the box would fall on its side).
LEVEL_TOL_RAD = math.radians(5.0)
#: Before opening, the vehicle settles this long (s of simulation time) with the press off; after
#: opening, the arm raises the open hand this far (m, in the body frame: the hand tilts ~10 deg) above
#: the object's top before the vehicle climbs (the box is 5 cm tall, the tips at most ~1 cm above
#: its bottom once seated).
RELEASE_SETTLE_S = 1.5
RELEASE_CLEAR_M = 0.07
#: Put-down attempts: stalls that are not seats before the mission gives up (each costs ~3 s of
#: simulation time; the lowering goes on during the press).
PUT_DOWN_ATTEMPTS = 8
#: At the pick's touch the hover setpoint goes this far below the propped vehicle (m): the hand stays
#: pressed on the pedestal (the stiff arm carries it) while the fingers close. After a touch the
#: vehicle's height rang by +-2-3 cm with a ~4.5 s period (the arm's push before the touch kicks it;
#: measured, seeds 0 and 6): with 1 cm of press it still rose 4 cm during the close and the fingers
#: closed on the box's top 3 mm; with 3 cm the hand left the pedestal by 1.5-3 cm at the ringing's
#: tops (the box then held by its top 3 cm). 4 cm: the controller's mean push (~1-2 N) on the hand.
PICK_PRESS_M = 0.04
#: The close waits (ArmTracker.move tips_within_m) while the tips are further than CLOSE_WITHIN_M
#: from the object horizontally (the fingers' margin is +-41 mm: half of it), at most GATE_MAX_S.
CLOSE_WITHIN_M = 0.015
GATE_MAX_S = 8.0
#: Grasp attempts at the pick (a miss: the gripper closed on nothing; then the search again).
PICK_ATTEMPTS = 2
#: After the lift by the arm, the UAV climbs this much before it flies (m): the object clears the
#: pedestals' edges with room to swing.
CARRY_CLIMB_M = 0.3
#: The carry: cruise speed (MPC_XY_CRUISE, m/s) while the object hangs in the hand: a moderate pace
#: keeps the tilt (and so the swing of the arm) to a few degrees.
CARRY_SPEED_M_S = 1.5
#: The object is lifted off its pedestal by the arm this far before the UAV moves (m; within the
#: arm's +-5 cm of vertical reach from a fixed hover, the grasp itself being ~1 cm above nominal) ...
LIFT_HEIGHT_M = 0.03
#: ... and the hold counts as verified when the gripper stops within this of the object's thickness
#: (fraction of the opening; the fingers squeeze a little into the pads' soft contact).
HOLD_TOLERANCE = 0.12
#: The nominal grasp pose: elbow bent 1.1 rad forward, the wrist bent back as much, so the fingers
#: point straight down 0.36 m ahead of and 0.81 m below the vehicle's centre. At a fixed hover the
#: tips go only ~+-5 cm up or down with the hand within ~12 deg of vertical (the arm has no
#: redundancy in its plane: depth tilts the hand), so the vertical search by touch is done by the arm
#: and the grasp itself from a hover corrected by what the touch found. The elbow keeps 0.24 rad
#: from its limit and 0.4 rad from the branch near the straight (singular) arm.
NOMINAL_ANGLES_RAD = np.array([0.55, 0.0, -0.55, 0.0])
#: The IK's accepted branch: the elbow bent at least this much (rad; th1, half the elbow angle)
#: and the wrist bent backwards (th3 < 0). Near full extension a second solution (elbow straight,
#: wrist unbent) exists; following it swings the hand through the object.
MIN_ELBOW_RAD = 0.15
MIN_WRIST_BEND_RAD = 0.2
#: The IK's range of the wrist's bending direction th2 (rad; see ArmGeometry).
WRIST_DIRECTION_LIMIT_RAD = 0.15
#: Weight of the sideways tip error in the IK (see ArmGeometry.solve): the object is long that way.
LATERAL_WEIGHT = 0.5
#: The arm moves the tips towards the object only while the vehicle is this close (horizontally) to
#: its hover point (m): beyond it the arm would run out of reach. Our choice.
DESCEND_WITHIN_M = 0.05
#: Largest rate of any joint target (rad/s), applied to the wall time since the previous tick (at
#: most MAX_TICK_S of it). Per tick it was 0.03 rad, and the loop, paced by the CAN and TTL round
#: trips on a loaded machine, ran at ~8 Hz rather than 20: 0.23 rad/s, too slow to follow the
#: hover's wander, so the tips landed 4-6 cm off (measured, bench/grasp_decomposition.py).
MAX_JOINT_RATE_RAD_S = 0.8
MAX_TICK_S = 0.15
#: Rate of the arm compensation loop (wall clock, like the telemetry that feeds it).
ARM_RATE_HZ = 20.0
#: Gripper openings (0 closed .. 1 = finger_travel_m).
OPEN, CLOSED = 1.0, 0.0

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class GraspResult:
    """What the script measured (estimates and CAN feedback; the plant's truth is not visible to it)."""

    picked: str
    #: Where the touch put the pick surface relative to the scenario's (m, + = lower): the altitude
    #: estimate's error plus the hover's vertical wander at that moment.
    pick_surface_offset_m: float
    #: Gripper opening (fraction) after closing and after the lift, vs the one the object's
    #: thickness predicts: the hold verified over the TTL bus.
    grip_opening: float
    expected_grip_opening: float
    #: Where the put-down's stall put the tips relative to the scenario's place surface (m, + = lower;
    #: the altitude estimate's error, and the held box's bottom a little below the tips).
    place_surface_offset_m: float
    landed_distance_from_home_m: float


@dataclass(frozen=True, slots=True)
class TraceSample:
    """One tick of the arm loop as the script saw it (for comparison with the plant's truth offline:
    bench/grasp_decomposition.py). ``time_us``: the autopilot's time stamp of the attitude in use
    (simulation time in lockstep)."""

    time_us: int
    # "track" every tick; "touch" where a search by touch stopped; "closed" after closing; in the
    # put-down "stall" (the vehicle stopped following), "seated", "opened"
    event: str
    position_ned_m: np.ndarray  # the estimate (scenario frame)
    quat_wxyz_ned_frd: np.ndarray  # the estimated attitude as received (before use_estimated_tilt)
    angles_rad: np.ndarray  # th1..th4 as the drives report them
    command_rad: np.ndarray  # th1..th4 as last commanded (the IK's output)
    gripper_opening: float
    tip_target_ned_m: np.ndarray


# ------------------------------------------------------------------------------------- geometry


def quat_to_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation matrix of a unit quaternion; for MAVLink's attitude: body FRD -> NED."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


_FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


class ArmGeometry:
    """The arm in the world: finger tips from joint angles and vehicle pose, and the inverse.

    ``vehicle_ned_m`` = the vehicle's centre of mass in the scenario's frame (local NED, home on the
    ground); ``r_ned_frd`` = its attitude. Frame 0 (the mount) sits at ``arm.mount_position_m`` in FLU.
    """

    def __init__(self, vehicle) -> None:
        arm = vehicle.arm
        self.arm = arm
        self.lower = np.array(arm.joints.lower_rad, dtype=float)
        self.upper = np.array(arm.joints.upper_rad, dtype=float)
        # The wrist's bending direction th2 moves the tips sideways only weakly; letting the IK use
        # all of it (+-pi/4) for a few cm of lateral error swung the hand by 0.3-0.5 rad and bent it
        # out of the closing plane (measured). Our limit: +-WRIST_DIRECTION_LIMIT_RAD.
        self.lower[1] = max(self.lower[1], -WRIST_DIRECTION_LIMIT_RAD)
        self.upper[1] = min(self.upper[1], WRIST_DIRECTION_LIMIT_RAD)
        self.mount_frd = _FLU_TO_FRD @ np.asarray(arm.mount_position_m, dtype=float)
        self.r_frd_0 = _FLU_TO_FRD @ arm.mount_rotation()

    def tip_in_frame0(self, th: np.ndarray) -> np.ndarray:
        t = kinematics.forward(self.arm, th)
        return (t @ np.append(TIP_IN_FRAME7_M, 1.0))[:3]

    def tip_body_frd(self, th: np.ndarray) -> np.ndarray:
        return self.mount_frd + self.r_frd_0 @ self.tip_in_frame0(th)

    def tip_ned(self, th: np.ndarray, vehicle_ned_m: np.ndarray, r_ned_frd: np.ndarray) -> np.ndarray:
        return np.asarray(vehicle_ned_m) + r_ned_frd @ self.tip_body_frd(th)

    def solve(
        self,
        target_ned_m: np.ndarray,
        vehicle_ned_m: np.ndarray,
        r_ned_frd: np.ndarray,
        seed_rad: np.ndarray,
        *,
        iterations: int = 30,
        damping: float = 0.03,
        posture: float = 0.01,
        lateral_weight: float = LATERAL_WEIGHT,
        tolerance_m: float = 1e-4,
    ) -> tuple[np.ndarray, float]:
        """Joint angles (th1..th4, within the limits) putting the tips on ``target_ned_m``, and the
        residual (m).

        Damped least squares, position only, on the linear 3x4 Jacobian in frame 0, each iteration
        minimising |W (e - J d)|^2 + damping^2 |d|^2 + posture^2 |th + d - nominal|^2, i.e.
        d = (J^T W J + (damping^2 + posture^2) I)^-1 (J^T W e + posture^2 (nominal - th)), clipped to
        the joint limits. The posture term keeps the redundant arm near NOMINAL_ANGLES_RAD (the
        wrist bent, the elbow with room to extend) instead of drifting to a straight, singular arm;
        W weights the sideways error (along z0, the elbow axis) by ``lateral_weight``: only the
        wrist's bending direction moves the tips that way, weakly, and the box is long that way."""
        r_0_ned = (r_ned_frd @ self.r_frd_0).T
        target_0 = r_0_ned @ (np.asarray(target_ned_m) - np.asarray(vehicle_ned_m) - r_ned_frd @ self.mount_frd)
        th = np.clip(np.asarray(seed_rad, dtype=float), self.lower, self.upper)
        w = np.diag([1.0, 1.0, lateral_weight * lateral_weight])
        reg = (damping * damping + posture * posture) * np.eye(4)
        p2 = posture * posture
        err = target_0 - self.tip_in_frame0(th)
        for _ in range(iterations):
            if float(np.linalg.norm(err)) < tolerance_m:
                break
            j = kinematics.jacobian(self.arm, th, TIP_IN_FRAME7_M)[:3]
            d = np.linalg.solve(j.T @ w @ j + reg, j.T @ w @ err + p2 * (NOMINAL_ANGLES_RAD - th))
            th = np.clip(th + d, self.lower, self.upper)
            err = target_0 - self.tip_in_frame0(th)
        return th, float(np.linalg.norm(err))

    def hover_point_ned(self, tip_target_ned_m: np.ndarray, yaw_rad: float) -> np.ndarray:
        """Where to hover (level, heading ``yaw_rad``) so the nominal pose puts the tips on the target."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return np.asarray(tip_target_ned_m) - r @ self.tip_body_frd(NOMINAL_ANGLES_RAD)

    def hand_tilt_rad(self, th: np.ndarray) -> float:
        """How far (rad) the hand's axis (z7, mount to tips) is from the body's down axis at these joint
        angles: the tilt of a held object's vertical on a level vehicle (the object turns with the hand,
        measured: the box's tilt equals the hand's to 0.1 deg while held)."""
        z7 = self.r_frd_0 @ kinematics.forward(self.arm, th)[:3, 2]
        return math.acos(max(-1.0, min(1.0, float(z7[2]) / float(np.linalg.norm(z7)))))

    @staticmethod
    def comfortable(th: np.ndarray) -> bool:
        """The branch we accept: elbow bent by at least MIN_ELBOW_RAD, wrist bent backwards by at
        least MIN_WRIST_BEND_RAD (a straight wrist is singular: its bending direction th2 is then
        undefined and the IK swings it, measured 0.48 rad with the wrist at -0.1 rad)."""
        return bool(th[0] >= MIN_ELBOW_RAD and th[2] <= -MIN_WRIST_BEND_RAD)


# ------------------------------------------------------------------------------------- the arm over CAN


class CanArm:
    """The arm's host side over the run's buses (``buses.json``): one socketcand client per CAN
    channel with an :class:`InnfosDriver`, the TTL pty with a :class:`DynamixelDriver`, and the
    :class:`ArmController` on top (its ``approach`` turns every target into a trajectory that
    respects the drives' 1 R step rule from their PRESENT positions)."""

    def __init__(self, vehicle, buses_json: Path, *, timeout_s: float = 0.1) -> None:
        import can

        from atdm_sitl.can.arm import ArmController
        from atdm_sitl.can.drivers.dynamixel import DynamixelDriver
        from atdm_sitl.can.drivers.innfos import InnfosDriver

        try:
            buses = json.loads(Path(buses_json).read_text(encoding="utf-8"))
            ep, devices = buses["socketcand"], buses["devices"]
            tty = buses["ptys"][devices["gripper"]["bus"]]
        except (OSError, ValueError, KeyError) as exc:
            raise UsageError(f"{buses_json}: not a buses.json of atdm-sitl run --can ({exc})") from exc
        self._buses: list = []
        self.dxl = None
        try:
            drivers = {}
            for role in INNFOS_ROLES:
                ch = devices[role]["bus"]
                if ch not in drivers:
                    # tcp_tune: TCP_NODELAY. Without it a setpoint and the request behind it meet Nagle and
                    # delayed ACK: ~50 ms per cycle instead of ~1 ms (measured).
                    bus = can.Bus(interface="socketcand", host=ep["host"], port=ep["port"], channel=ch, tcp_tune=True)
                    self._buses.append(bus)
                    drivers[ch] = InnfosDriver(bus, timeout_s=timeout_s, retries=3)
            # retries: the SDK waits 34 ms for a status; on a loaded machine the simulator (which
            # answers in simulation time) stalls longer now and then (a flight ended on a lost status).
            self.dxl = DynamixelDriver(tty, retries=8)
            innfos = {r: drivers[devices[r]["bus"]] for r in INNFOS_ROLES}
            self.ctl = ArmController(vehicle, innfos, self.dxl)
            self.ctl.configure()
            self.state = self.ctl.read()  # the last joint state the drives and servos reported
            self.q = np.append(self.state.angles_rad, self.state.gripper_opening)  # the last command
        except BaseException:
            self.close()
            raise

    def command(self, angles_rad: np.ndarray, gripper_opening: float, *, timeout_s: float = 10.0):
        """Move to (th1..th4, gripper opening); the joint state read in the last cycle. LimitError when
        the target is not reachable, ArmBlockedError when not reached within ``timeout_s``."""
        target = np.append(np.asarray(angles_rad, dtype=float), gripper_opening)
        self.state = self.ctl.approach(target, timeout_s=timeout_s)
        self.q = target
        return self.state

    def drive_lag_r(self) -> float:
        """How far the drive furthest behind the last target is (motor R), from the last replies."""
        return self.ctl.lag_r(self.q)

    def close(self) -> None:
        if self.dxl is not None:
            self.dxl.close()
        for bus in self._buses:
            bus.shutdown()
        self._buses.clear()


# ------------------------------------------------------------------------------------- telemetry


class PoseFeed:
    """The latest estimated pose from telemetry (background tasks), in the scenario's frame."""

    def __init__(self, telemetry, home, resting_height_m: float, *, use_estimated_tilt: bool = False) -> None:
        self._t, self._home, self._h0 = telemetry, home, resting_height_m
        self._tilt = use_estimated_tilt
        self.position_ned_m: np.ndarray | None = None
        self.r_ned_frd: np.ndarray | None = None
        self.quat_wxyz: np.ndarray | None = None  # the estimated attitude as received (FRD -> NED)
        self.attitude_time_us = 0  # the autopilot's time stamp of the attitude in use
        #: Simulation time of the latest position (us): MAVSDK's Position carries no time stamp, so it is
        #: the latest attitude's (that stream runs at 50 Hz, the position's at 20 Hz, both in wall time:
        #: within ~20 ms of wall clock, a few tens of ms of simulation time at the usual 2-4x real time).
        self.position_time_us = 0
        self._tasks: list[asyncio.Task] = []

    def start(self) -> None:
        self._tasks = [asyncio.create_task(self._positions()), asyncio.create_task(self._attitudes())]

    async def _positions(self) -> None:
        from atdm_sitl.autopilot.geo import geo_to_ned

        async for p in self._t.subscribe_position():
            n, e = geo_to_ned(self._home.latitude_deg, self._home.longitude_deg, p.latitude_deg, p.longitude_deg)
            self.position_ned_m = np.array([n, e, -(p.relative_altitude_m + self._h0)])
            self.position_time_us = self.attitude_time_us

    async def _attitudes(self) -> None:
        async for q in self._t.subscribe_attitude_quaternion():
            self.quat_wxyz = np.array([q.w, q.x, q.y, q.z])
            r = quat_to_matrix(q.w, q.x, q.y, q.z)
            if not self._tilt:  # heading only: see fly()'s use_estimated_tilt
                yaw = math.atan2(r[1, 0], r[0, 0])
                c, s = math.cos(yaw), math.sin(yaw)
                r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            self.r_ned_frd = r
            self.attitude_time_us = q.timestamp_us

    async def ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self.position_ned_m is None or self.r_ned_frd is None:
            if time.monotonic() > deadline:
                raise MissionError(f"no position/attitude telemetry within {timeout_s:g} s")
            await asyncio.sleep(0.05)

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)


# ------------------------------------------------------------------------------------- the mission


async def _set_hover(action, home, point_ned: np.ndarray, yaw_deg: float, resting_height_m: float) -> None:
    """goto_location to a scenario-frame point (the setpoint only: returns once it is accepted)."""
    lat, lon = offset(home.latitude_deg, home.longitude_deg, float(point_ned[0]), float(point_ned[1]))
    alt = home.absolute_altitude_m + (-float(point_ned[2]) - resting_height_m)
    await action.goto_location(lat, lon, alt, yaw_deg)


async def _goto(
    action,
    feed: PoseFeed,
    home,
    point_ned: np.ndarray,
    yaw_deg: float,
    resting_height_m: float,
    *,
    tolerance_m: float,
    timeout_s: float,
    settle_s: float,
) -> None:
    """goto_location to a scenario-frame point, then wait until within tolerance for settle_s."""
    log.info("goto %s (scenario NED)", np.round(point_ned, 3).tolist())
    await _set_hover(action, home, point_ned, yaw_deg, resting_height_m)
    deadline = time.monotonic() + timeout_s
    inside_since = None
    while True:
        now = time.monotonic()
        if now > deadline:
            raise MissionError(
                f"did not hold {np.round(point_ned, 2).tolist()} within {tolerance_m} m "
                f"in {timeout_s:g} s (at {np.round(feed.position_ned_m, 2).tolist()})"
            )
        if float(np.linalg.norm(feed.position_ned_m - point_ned)) < tolerance_m:
            inside_since = inside_since or now
            if now - inside_since >= settle_s:
                return
        else:
            inside_since = None
        await asyncio.sleep(0.05)


class ArmTracker:
    """The arm compensation loop: keeps the finger tips on a target in the scenario's frame while the
    vehicle hovers, by IK on the estimated pose at ARM_RATE_HZ, through the CAN arm."""

    def __init__(self, arm: CanArm, geo: ArmGeometry, feed: PoseFeed, trace: list[TraceSample] | None = None) -> None:
        self.arm, self.geo, self.feed = arm, geo, feed
        self.trace = trace
        self._last_solve = time.monotonic()

    def record(self, event: str, target_ned: np.ndarray) -> None:
        """Append what the script sees now to the trace (when one was given)."""
        if self.trace is None:
            return
        f, st = self.feed, self.arm.state
        self.trace.append(
            TraceSample(
                int(f.attitude_time_us),
                event,
                f.position_ned_m.copy(),
                f.quat_wxyz.copy(),
                np.array(st.angles_rad, dtype=float),
                self.arm.q[:4].copy(),
                float(st.gripper_opening),
                np.array(target_ned, dtype=float),
            )
        )

    def tips_ned(self) -> np.ndarray:
        """Where the tips are: the drives' joint state and the estimated pose."""
        return self.geo.tip_ned(self.arm.state.angles_rad, self.feed.position_ned_m, self.feed.r_ned_frd)

    def _solve(self, target: np.ndarray, seed: np.ndarray) -> np.ndarray:
        now = time.monotonic()
        dt = min(MAX_TICK_S, now - self._last_solve)
        self._last_solve = now
        th, _ = self.geo.solve(target, self.feed.position_ned_m, self.feed.r_ned_frd, seed)
        if not self.geo.comfortable(th):
            # The other branch (near the straight arm): start again from the nominal posture; if that
            # too lands there, hold the previous angles rather than swing the hand through the object.
            th, _ = self.geo.solve(target, self.feed.position_ned_m, self.feed.r_ned_frd, NOMINAL_ANGLES_RAD)
            if not self.geo.comfortable(th):
                return seed
        # No jumps: the drives follow at most MAX_JOINT_RATE_RAD_S of any joint.
        step = MAX_JOINT_RATE_RAD_S * dt
        return seed + np.clip(th - seed, -step, step)

    async def move(
        self,
        start_ned: np.ndarray,
        end_ned: np.ndarray,
        gripper: float | tuple[float, float],
        duration_s: float,
        *,
        hover_ned: np.ndarray | None = None,
        timeout_s: float = 60.0,
        vehicle_down_ref_m: float | None = None,
        tips_within_m: float | None = None,
    ) -> None:
        """Move the tips from start to end (scenario frame) in duration_s of progress, compensating the
        vehicle's motion. Progress advances only while the vehicle is within DESCEND_WITHIN_M of
        ``hover_ned`` (when given). ArmBlockedError when the drives do not follow (a contact).

        ``vehicle_down_ref_m``: the vehicle's estimated down when start/end were taken; the tips' height
        then follows the vehicle's estimate (compensated horizontally only): on the pedestal the hand
        props the vehicle, whose height estimate drifted 1.5-2 cm off the truth within the few seconds
        of a close, and holding the tips at a height by that estimate lifted them 2-4.6 cm off the
        pedestal while the fingers closed: they squeezed the box's top and pushed it out (measured,
        seed 0).

        ``tips_within_m``: progress also waits while the tips (the drives' reports and the estimate)
        are further than this from the target horizontally, for at most GATE_MAX_S in all: the close
        starts only with the hand over the object. (With the script's loop slowed by a loaded machine
        the compensation lags the hover's wander: the hand stood 3-4 cm behind the box, as the script
        saw, for the first 1.5 s of a close, and the finger pushed the box away: measured, seed 24
        beside two busy processes.)"""
        period = 1.0 / ARM_RATE_HZ
        g0, g1 = gripper if isinstance(gripper, tuple) else (gripper, gripper)
        last = time.monotonic()
        deadline = last + timeout_s
        progress_s = 0.0
        blocked = 0
        seed = self.arm.q[:4].copy()
        gated_s = 0.0
        log.info(
            "arm: tips %s -> %s in %.1f s, gripper %.2f; vehicle at %s (autopilot time %.2f s)",
            np.round(start_ned, 3).tolist(),
            np.round(end_ned, 3).tolist(),
            duration_s,
            g1,
            np.round(self.feed.position_ned_m, 3).tolist(),
            self.feed.attitude_time_us * 1e-6,
        )
        while True:
            now = time.monotonic()
            if now > deadline:
                raise MissionError(
                    f"the vehicle did not stay within {DESCEND_WITHIN_M} m of its hover point "
                    f"long enough to move the arm in {timeout_s:g} s"
                )
            off = 0.0 if hover_ned is None else float(np.linalg.norm((self.feed.position_ned_m - hover_ned)[:2]))
            ahead = start_ned + (end_ned - start_ned) * (min(1.0, progress_s / duration_s) if duration_s > 0 else 1.0)
            behind = 0.0 if tips_within_m is None else float(np.linalg.norm((self.tips_ned() - ahead)[:2]))
            if off < DESCEND_WITHIN_M and (tips_within_m is None or behind < tips_within_m):
                progress_s += now - last
            elif off < DESCEND_WITHIN_M:
                gated_s += now - last
                if gated_s > GATE_MAX_S:
                    log.warning(
                        "arm: the tips stayed %.1f cm from the target for %.0f s; going on", behind * 100, GATE_MAX_S
                    )
                    tips_within_m = None
            last = now
            s = min(1.0, progress_s / duration_s) if duration_s > 0 else 1.0
            target = start_ned + (end_ned - start_ned) * s
            if vehicle_down_ref_m is not None:
                target = target + np.array([0.0, 0.0, float(self.feed.position_ned_m[2]) - vehicle_down_ref_m])
            th = self._solve(target, seed)
            try:
                await asyncio.to_thread(self.arm.command, th, g0 + (g1 - g0) * s, timeout_s=2.0)
                blocked = 0
            except ArmBlockedError:
                # Behind (a fast wander) or held: read where it is and go on; three in a row is a fault.
                blocked += 1
                if blocked >= 3:
                    raise
                self.arm.state = await asyncio.to_thread(self.arm.ctl.read)
            seed = th
            self.record("track", target)
            if s >= 1.0:
                return
            await asyncio.sleep(max(0.0, period - (time.monotonic() - now)))

    def contact_lift_m(self, commanded_rad: np.ndarray) -> float:
        """How far (m, up) the tips the drives report are above the tips they were commanded to: a
        contact holds the hand up while the motors, behind their stiff tendons, stall short of their
        targets. Unlike the distance to the IK's target it does not count the IK's own shortfall (a
        target beyond the arm's reach from the present hover)."""
        r, p = self.feed.r_ned_frd, self.feed.position_ned_m
        return float(self.geo.tip_ned(commanded_rad, p, r)[2] - self.geo.tip_ned(self.arm.state.angles_rad, p, r)[2])

    async def descend(
        self,
        set_hover,
        xy_ned: np.ndarray,
        tip_offset_ned: np.ndarray,
        start_hover: np.ndarray,
        end_hover: np.ndarray,
        gripper: float,
        *,
        speed_m_s: float = DESCENT_SPEED_M_S,
        timeout_s: float = 60.0,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The vertical search by touch, carried by the VEHICLE: its hover setpoint goes from
        ``start_hover`` to ``end_hover`` at ``speed_m_s`` (a new goto every HOVER_STEP_M) while the arm
        keeps the tips at ``tip_offset_ned`` below the setpoint, over ``xy_ned``, compensating the
        hover's wander by IK on the estimated pose. The arm so stays near its nominal posture, inside
        its reach (from a fixed hover the tips go only ~+-5 cm up or down: an arm-only search over
        the altitude estimate's error saturated the IK at the wrist limit and put the tips 3-8 cm
        short, measured with bench/grasp_decomposition.py). Stops at the first contact
        (:meth:`contact_lift_m` > CONTACT_LIFT_M, or the tips CONTACT_SHORT_M above their target,
        on CONTACT_TICKS ticks in a row): returns (tips
        where the drives report them, the hover setpoint then); None when ``end_hover`` was reached."""
        period = 1.0 / ARM_RATE_HZ
        length = float(np.linalg.norm(end_hover - start_hover))
        duration_s = max(length / speed_m_s, period)
        t0 = time.monotonic()
        deadline = t0 + max(timeout_s, 3 * duration_s)
        seed = self.arm.q[:4].copy()
        sent = start_hover.copy()
        hits = 0
        log.info(
            "descent: hover %s -> %s in %.1f s, tips %s below it",
            np.round(start_hover, 3).tolist(),
            np.round(end_hover, 3).tolist(),
            duration_s,
            np.round(tip_offset_ned, 3).tolist(),
        )
        await set_hover(sent)
        progress_s, last = 0.0, t0
        while True:
            now = time.monotonic()
            if now > deadline:
                raise MissionError(f"the descent to {np.round(end_hover, 3).tolist()} did not finish in time")
            off = float(np.linalg.norm((self.feed.position_ned_m - sent)[:2]))
            if off < DESCEND_WITHIN_M:
                progress_s += now - last
            last = now
            s = min(1.0, progress_s / duration_s)
            hover = start_hover + (end_hover - start_hover) * s
            if float(np.linalg.norm(hover - sent)) >= HOVER_STEP_M or (s >= 1.0 and not np.array_equal(hover, sent)):
                sent = hover
                await set_hover(sent)
            target = np.array([xy_ned[0], xy_ned[1], (hover + tip_offset_ned)[2]])
            th = self._solve(target, seed)
            blocked = False
            try:
                await asyncio.to_thread(self.arm.command, th, gripper, timeout_s=BLOCKED_S)
            except ArmBlockedError:
                self.arm.state = await asyncio.to_thread(self.arm.ctl.read)
                blocked = True
            seed = th
            lift = self.contact_lift_m(th)
            at = self.tips_ned()
            short = float(target[2] - at[2])
            self.record("track", target)
            # A drive held (still behind after BLOCKED_S) is a contact when the tips are held up at
            # all; alone it is not (on a loaded machine the drives lag that long now and then,
            # measured: a false touch 10 cm above the pedestal, the tips 6 mm BELOW their target).
            held = blocked and max(lift, short) > CONTACT_BLOCKED_M
            hits = CONTACT_TICKS if held else hits + 1 if lift > CONTACT_LIFT_M or short > CONTACT_SHORT_M else 0
            if blocked:
                log.info(
                    "descent: a drive lagged %.1f s (tips %.1f cm above the command, %.1f cm above the target)",
                    BLOCKED_S,
                    lift * 100,
                    short * 100,
                )
            if hits >= CONTACT_TICKS:
                log.info(
                    "descent: contact at %s (hand %.1f cm above its command, %.1f cm above its target), hover %s",
                    np.round(at, 3).tolist(),
                    lift * 100,
                    short * 100,
                    np.round(sent, 3).tolist(),
                )
                self.arm.q[:4] = self.arm.state.angles_rad  # hold where the arm is, not where it was sent
                # The vehicle hovers where it is now (propped by the arm, above its setpoint), pressing
                # PICK_PRESS_M: left at the setpoint it sank onto the hand as the push eased, and the IK
                # swung the arm to its limits to compensate (measured: tips 6 cm off, the grasp at the
                # object's top); set exactly where it was, it climbed 4-6 cm past it while the fingers
                # closed (its controller wound up while propped) and the hand, held at the vehicle's
                # height (fly()), closed above the box (measured, seed 0).
                sent = np.array([sent[0], sent[1], self.feed.position_ned_m[2] + PICK_PRESS_M])
                await set_hover(sent)
                self.record("touch", target)
                return at, sent
            if s >= 1.0:
                return None
            await asyncio.sleep(max(0.0, period - (time.monotonic() - now)))

    async def put_down(
        self, set_hover, start_hover: np.ndarray, end_hover: np.ndarray, *, timeout_s: float = 90.0
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Lower the held object onto the surface below it, check it is seated and the hand level,
        open the gripper (the guarded put-down). The arm holds NOMINAL_ANGLES_RAD (hand vertical: the
        object stands on its bottom, not on an edge); the VEHICLE settles at ``start_hover`` (SETTLE_S)
        and goes down towards ``end_hover`` at PUT_DOWN_SPEED_M_S of simulation time (PUT_DOWN_LEAD_M)
        until it stalls (STALL_S); a press (SEAT_PRESS_M) tells a seat from a stall in the air, which
        lowers on (at most PUT_DOWN_ATTEMPTS). Level: the hand's tilt from the drives' reports within
        LEVEL_TOL_RAD (else the posture is commanded again). The press is taken off and the gripper
        opens. Every decision is on simulation-time-stamped telemetry
        (:attr:`PoseFeed.position_time_us`), not on counts of this loop's ticks. Returns (the tips where
        the drives and the estimate put them at the seat, the hover setpoint then); None when
        ``end_hover`` was reached without a seat."""
        feed, arm, geo = self.feed, self.arm, self.geo
        period = 1.0 / ARM_RATE_HZ
        deadline = time.monotonic() + timeout_s
        await _joint_move(arm, NOMINAL_ANGLES_RAD, CLOSED, 0.2)
        sp = np.array(start_hover, dtype=float)
        await set_hover(sp)
        sent_z = float(sp[2])

        def tips_target() -> np.ndarray:
            return geo.tip_ned(NOMINAL_ANGLES_RAD, sp, feed.r_ned_frd)

        async def samples():
            """(simulation time in s, estimated down in m) at every new position, until the deadline."""
            last = feed.position_time_us
            while True:
                if time.monotonic() > deadline:
                    raise MissionError(
                        f"the put-down towards {np.round(end_hover, 3).tolist()} did not finish in {timeout_s:g} s"
                    )
                await asyncio.sleep(period)
                if feed.position_time_us != last:
                    last = feed.position_time_us
                    self.record("track", tips_target())
                    yield last * 1e-6, float(feed.position_ned_m[2])

        async def settle(span_s: float, drift_m: float, max_s: float) -> None:
            """Until the estimate moved less than drift_m over span_s of simulation time (at most max_s)."""
            window: list[tuple[float, float]] = []
            first = None
            async for t_s, z in samples():
                first = t_s if first is None else first
                window.append((t_s, z))
                while len(window) > 2 and window[1][0] <= t_s - span_s:
                    window.pop(0)
                zs = [w[1] for w in window]
                if window[0][0] <= t_s - span_s and max(zs) - min(zs) < drift_m:
                    return
                if t_s - first > max_s:
                    log.warning("put-down: the vehicle did not settle within %.0f s (simulation time)", max_s)
                    return

        log.info(
            "put-down: settle at %s, then down to %s at %.1f cm/s (simulation time), the arm at its nominal posture",
            np.round(start_hover, 3).tolist(),
            np.round(end_hover, 3).tolist(),
            PUT_DOWN_SPEED_M_S * 100,
        )
        await settle(SETTLE_S, SETTLE_DRIFT_M, SETTLE_MAX_S)
        offset0 = float(sp[2] - feed.position_ned_m[2])  # the vehicle's own standing error
        stalls = 0
        while True:
            window: list[tuple[float, float, float]] = []  # (t_s, estimate down, setpoint lead beyond offset0)
            t_prev = None
            stalled = False
            async for t_s, z in samples():
                if t_prev is not None:
                    sp[2] = min(
                        sp[2] + PUT_DOWN_SPEED_M_S * (t_s - t_prev), z + offset0 + PUT_DOWN_LEAD_M, end_hover[2]
                    )
                t_prev = t_s
                if abs(sp[2] - sent_z) >= HOVER_STEP_M or sp[2] >= end_hover[2] > sent_z:
                    sent_z = float(sp[2])
                    await set_hover(sp)
                window.append((t_s, z, sp[2] - z - offset0))
                while len(window) > 2 and window[1][0] <= t_s - STALL_S:
                    window.pop(0)
                if (
                    window[0][0] <= t_s - STALL_S
                    and all(g >= STALL_GAP_M for _, _, g in window)
                    and z - window[0][1] < STALL_DESCENT_M
                ):
                    stalled = True
                    break
                if sp[2] >= end_hover[2] and z + offset0 >= end_hover[2] - STALL_GAP_M:
                    break
            if not stalled:
                return None
            stalls += 1
            arm.state = await asyncio.to_thread(arm.ctl.read)
            touch = self.tips_ned()
            z_stall = float(feed.position_ned_m[2])
            self.record("stall", tips_target())
            # Seated? Press a little further: a seated object holds the vehicle up.
            sp[2] = max(sp[2], z_stall + offset0 + SEAT_PRESS_M)
            sent_z = float(sp[2])
            await set_hover(sp)
            t0 = None
            z_max = z_stall
            async for t_s, z in samples():
                t0 = t_s if t0 is None else t0
                z_max = max(z_max, z)
                if t_s - t0 >= SEAT_S:
                    break
            if z_max - z_stall < SEAT_SINK_M:
                log.info(
                    "put-down: seated at %s (pressed %.1f cm for %.1f s, the vehicle sank %.1f cm)",
                    np.round(touch, 3).tolist(),
                    (sp[2] - z_stall - offset0) * 100,
                    SEAT_S,
                    (z_max - z_stall) * 100,
                )
                break
            log.warning(
                "put-down: stalled but not seated (pressed, the vehicle sank %.1f cm); lowering on",
                (z_max - z_stall) * 100,
            )
            if stalls >= PUT_DOWN_ATTEMPTS:
                raise MissionError(f"the put-down found no seat in {stalls} stalls")
        # Level? The drives hold the nominal posture unless one was pushed off it or faulted.
        for _ in range(3):
            arm.state = await asyncio.to_thread(arm.ctl.read)
            tilt = geo.hand_tilt_rad(np.asarray(arm.state.angles_rad, dtype=float))
            if tilt <= LEVEL_TOL_RAD:
                break
            log.warning("put-down: the hand is %.1f deg off vertical; its posture again", math.degrees(tilt))
            arm.state = await asyncio.to_thread(arm.command, NOMINAL_ANGLES_RAD, CLOSED, timeout_s=2.0)
        else:
            raise MissionError(
                f"the hand stays {math.degrees(tilt):.1f} deg off vertical: the object would be set down on its edge"
            )
        self.record("seated", tips_target())
        log.info("put-down: level (hand %.1f deg off vertical); opening", math.degrees(tilt))
        # The press off before the fingers let go (the vehicle holds where the seated object holds it):
        # pressing on, it dropped 3.5 cm onto the open fingers' tips, 10-14 N on the pedestal (measured).
        # After several presses the controller had wound up to ~17 N on the hand: let it unwind.
        sp[2] = float(feed.position_ned_m[2]) + offset0
        await set_hover(sp)
        await settle(RELEASE_SETTLE_S, SETTLE_DRIFT_M, 2 * RELEASE_SETTLE_S)
        await _joint_move(arm, NOMINAL_ANGLES_RAD, OPEN, 1.5)
        arm.state = await asyncio.to_thread(arm.ctl.read)
        self.record("opened", tips_target())
        # The open hand up and clear of the object by the ARM before the vehicle moves: unloaded, the
        # vehicle lurched 10 cm forward as it climbed and the low hand swept the box over (measured,
        # seed 0 beside two busy processes).
        clear_rad, _ = geo.solve(
            geo.tip_body_frd(NOMINAL_ANGLES_RAD) - np.array([0.0, 0.0, RELEASE_CLEAR_M]),
            np.zeros(3),
            np.eye(3),
            NOMINAL_ANGLES_RAD,
            iterations=60,
        )
        await _joint_move(arm, clear_rad, OPEN, 1.0)
        return touch, sp.copy()

    async def hold(
        self,
        tip_ned: np.ndarray,
        gripper: float | tuple[float, float],
        duration_s: float,
        *,
        vehicle_down_ref_m: float | None = None,
    ) -> None:
        await self.move(tip_ned, tip_ned, gripper, duration_s, vehicle_down_ref_m=vehicle_down_ref_m)


#: With an RTK fix, GPS height is better than the barometer by an order of magnitude: PX4's usual RTK
#: set-up is GPS as the height reference (EKF2_HGT_REF 1) with EKF2_GPS_P_NOISE lowered to the
#: receiver's few cm (measured with the embedded EKF2: height error 0.4 cm mean / 2.3 cm max, against
#: ~4 cm max on the baro reference, tests/test_ap_estimator_arm.py).
RTK_GPS_P_NOISE_M = 0.02
RTK_SETTLE_S = 3.0


async def _height_on_rtk(telemetry, param, timeout_s: float) -> None:
    """Switch the height reference to GPS when the receiver reports an RTK fix (before arming)."""
    from mavsdk.asyncio.plugins.telemetry import FixType

    info = await first_value(telemetry.subscribe_gps_info(), timeout_s=timeout_s, what="GPS info")
    if info.fix_type not in (FixType.RTK_FIXED, FixType.RTK_FLOAT):
        return
    await param.set_param_int("EKF2_HGT_REF", 1)
    await param.set_param_float("EKF2_GPS_P_NOISE", RTK_GPS_P_NOISE_M)
    await asyncio.sleep(RTK_SETTLE_S)  # the height settles on the new reference on the ground


async def _joint_move(arm: CanArm, angles: np.ndarray, gripper: float, duration_s: float) -> None:
    """A straight joint-space move (no compensation): stow and unstow."""
    period = 1.0 / ARM_RATE_HZ
    start = arm.q.copy()
    goal = np.append(np.asarray(angles, dtype=float), gripper)
    n = max(1, round(duration_s * ARM_RATE_HZ))
    for k in range(1, n + 1):
        q = start + (goal - start) * (k / n)
        await asyncio.to_thread(arm.command, q[:4], float(q[4]))
        await asyncio.sleep(period)


def expected_grip_opening(thickness_m: float, vehicle) -> float:
    """The gripper opening (fraction of finger_travel_m) at which the pads touch an object this thick."""
    return max(0.0, (thickness_m / 2 - PAD_FACE_AT_CLOSED_M) / (vehicle.gripper.finger_travel_m / 2))


def check_graspable(box, vehicle) -> None:
    """The object fits the hand: thinner than the opening with room for the hover's error, and short
    enough that the palm stays above it at the grasp height (MissionError says which not)."""
    thickness = 2 * box.half_size_m[0]
    opening = vehicle.gripper.finger_travel_m + 2 * PAD_FACE_AT_CLOSED_M
    if thickness > opening - 0.04:
        raise MissionError(
            f"{box.name}: {thickness * 1000:.0f} mm thick, the open hand is {opening * 1000:.0f} mm: "
            "less than 2 cm of margin each side"
        )
    if thickness < 2 * PAD_FACE_AT_CLOSED_M + 0.004:
        raise MissionError(f"{box.name}: {thickness * 1000:.0f} mm thick: the closed fingers would not grip it")
    if 2 * box.half_size_m[2] > PALM_ABOVE_TIPS_M + GRASP_ABOVE_SURFACE_M - 0.005:
        raise MissionError(f"{box.name}: {2 * box.half_size_m[2] * 1000:.0f} mm tall: the palm would press on it")


async def fly(
    scenario,
    buses_json: Path,
    url: str = DEFAULT_URL,
    *,
    vehicle=None,
    yaw_deg: float = 0.0,
    timeout_s: float = 120.0,
    use_estimated_tilt: bool = False,
    trace: list[TraceSample] | None = None,
) -> GraspResult:
    """The whole mission; every step has a deadline of at most ``timeout_s`` (wall clock).

    ``use_estimated_tilt``: the arm compensation uses the estimated position and heading always, and
    the estimated roll and pitch only when True. Default False, measured: hovering with the arm
    reaching out, the embedded autopilot's attitude estimate pitched 3-6 deg nose-down while the
    true pitch stayed within ~1.3 deg of level; on the 0.84 m lever of the arm that is 5-9 cm at the
    fingers, so "level" is the better estimate there. With an estimator whose tilt is good to ~1 deg
    (PX4's EKF2) pass True.

    ``trace``: when given, every tick of the arm loop is appended to it (:class:`TraceSample`), also
    when the mission fails."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from atdm_sitl.plant.mjcf import resting_height_m
    from atdm_sitl.vehicle.loader import load_vehicle

    vehicle = scenario.apply_to(vehicle or load_vehicle())  # the gripper the run's plant has
    h0 = resting_height_m(vehicle)
    geo = ArmGeometry(vehicle)
    yaw = math.radians(yaw_deg)
    box = scenario.pick
    check_graspable(box, vehicle)
    up = np.array([0.0, 0.0, -1.0])
    heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    centre = np.array(box.position_ned_m)
    half_h = box.half_size_m[2]
    pick_surface = centre + half_h * -up  # the pedestal's top under the box's centre
    place_surface = np.array(scenario.place_position_ned_m) + half_h * -up
    grasp_nominal = pick_surface + GRASP_ABOVE_SURFACE_M * up
    hover_pick = geo.hover_point_ned(grasp_nominal, yaw)
    nominal_tip = grasp_nominal
    # Placing: the box's bottom touches the place surface with the tips where they hold it.
    hover_place = geo.hover_point_ned(place_surface + GRASP_ABOVE_SURFACE_M * up, yaw)
    clear = CARRY_CLIMB_M * up
    stow = np.array(vehicle.arm.stow_angles_rad, dtype=float)
    expected_opening = expected_grip_opening(2 * box.half_size_m[0], vehicle)

    def holding(state) -> bool:
        return abs(state.gripper_opening - expected_opening) < HOLD_TOLERANCE

    arm = None
    try:
        async with connected(url) as system:
            telemetry, action, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
            await wait_ready(system, timeout_s)
            # The arm's buses after the autopilot: the simulator steps (and its drives answer) only
            # once a flight stack is in lockstep with it.
            arm = await asyncio.to_thread(CanArm, vehicle, buses_json)
            home = await first_value(telemetry.subscribe_home(), timeout_s=timeout_s, what="home position")
            feed = PoseFeed(telemetry, home, h0, use_estimated_tilt=use_estimated_tilt)
            feed.start()
            tracker = ArmTracker(arm, geo, feed, trace)

            async def set_hover(point: np.ndarray) -> None:
                await _set_hover(action, home, point, yaw_deg, h0)

            async def goto(point: np.ndarray, tolerance_m: float = 0.05, settle_s: float = 2.0) -> None:
                await _goto(
                    action,
                    feed,
                    home,
                    point,
                    yaw_deg,
                    h0,
                    tolerance_m=tolerance_m,
                    timeout_s=timeout_s,
                    settle_s=settle_s,
                )

            try:
                await feed.ready(timeout_s)
                await _joint_move(arm, stow, OPEN, 0.5)
                await param.set_param_float("MPC_XY_CRUISE", CARRY_SPEED_M_S)
                await param.set_param_float("MIS_TAKEOFF_ALT", float(-(hover_pick + clear)[2] - h0))
                await _height_on_rtk(telemetry, param, timeout_s)
                await action.arm()
                await action.takeoff()
                await first_value(
                    telemetry.subscribe_position(),
                    lambda p: p.relative_altitude_m > -(hover_pick + clear)[2] - h0 - 0.3,
                    timeout_s=timeout_s,
                    what="take-off",
                )
                # Pick: from behind and above, the arm unstowed there into its nominal posture (the
                # tips 0.5 m short of the object and CARRY_CLIMB_M above it), then over the object.
                await goto(hover_pick + clear - 0.5 * heading, tolerance_m=0.2, settle_s=0.5)
                await _joint_move(arm, NOMINAL_ANGLES_RAD, OPEN, 3.0)
                await goto(hover_pick + clear, tolerance_m=0.1, settle_s=0.5)
                # Down to where the tips hang APPROACH_ABOVE_GRASP_M above the grasp height (clear of
                # the object's top whatever the altitude estimate's error), then the search by touch.
                tip_offset = nominal_tip - hover_pick  # the tips below the hover, nominal posture
                start = hover_pick + APPROACH_ABOVE_GRASP_M * up
                # (The arm holds its posture on the way: following a 0.3 m descent at the autopilot's
                # pace by IK outran the drives.)
                approach_tip = np.array([centre[0], centre[1], (start + tip_offset)[2]])
                for attempt in range(1, PICK_ATTEMPTS + 1):
                    await goto(start, settle_s=1.0)
                    await tracker.hold(approach_tip, OPEN, 1.0)
                    found = await tracker.descend(
                        set_hover, centre, tip_offset, start, hover_pick + SEEK_BELOW_SURFACE_M * -up, OPEN
                    )
                    if found is None:
                        raise MissionError(
                            "no contact down to "
                            f"{np.round(pick_surface + SEEK_BELOW_SURFACE_M * -up, 3).tolist()}: the "
                            "pick surface is not where the scenario says (or the altitude estimate is off "
                            f"by more than {SEEK_BELOW_SURFACE_M} m)"
                        )
                    touch, hover_grasp = found
                    # The surface as the estimate sees it (the tips stood on it beside the object).
                    pick_offset = float(touch[2] - pick_surface[2])
                    # Close at once, the tips where they touched: the altitude estimate's error drifts
                    # by 2-3 cm within the ~5 s a re-positioning took, and the grasp then held only the
                    # top few mm of the object (it slid out during the carry, measured). Close while
                    # still compensating: a fixed arm would be dragged by the hover's wander.
                    # The tips' height follows the vehicle's from here (ArmTracker.move's vehicle_down_ref_m).
                    grasp = np.array([centre[0], centre[1], touch[2]]) + GRASP_ABOVE_SURFACE_M * up
                    ref = float(hover_grasp[2]) - PICK_PRESS_M  # the vehicle's estimated down at the touch
                    await tracker.move(
                        grasp, grasp, (OPEN, CLOSED), 1.5, vehicle_down_ref_m=ref, tips_within_m=CLOSE_WITHIN_M
                    )
                    await tracker.hold(grasp, CLOSED, 0.5, vehicle_down_ref_m=ref)
                    state = arm.state = await asyncio.to_thread(arm.ctl.read)
                    tracker.record("closed", grasp)
                    if holding(state):
                        break
                    why = (
                        f"the gripper closed to {state.gripper_opening:.3f}, not on the {box.name} "
                        f"(expected {expected_opening:.3f}): missed it"
                    )
                    if attempt == PICK_ATTEMPTS:
                        raise MissionError(f"{why} ({attempt} attempts)")
                    # Open, the tips up a little, and the whole search again from above (a touch that
                    # was none, or a finger on the object: both measured).
                    log.warning("%s; again from above", why)
                    await tracker.move(grasp, grasp, (CLOSED, OPEN), 1.0, vehicle_down_ref_m=ref)
                    await tracker.move(grasp, grasp + 0.03 * up, OPEN, 0.5, vehicle_down_ref_m=ref)
                # The press off (the vehicle holds where the hand holds it), then the arm lifts the box.
                await set_hover(np.array([hover_grasp[0], hover_grasp[1], feed.position_ned_m[2]]))
                lifted = grasp + LIFT_HEIGHT_M * up
                await tracker.move(grasp, lifted, CLOSED, 1.5, vehicle_down_ref_m=ref)
                await tracker.hold(lifted, CLOSED, 0.5, vehicle_down_ref_m=ref)
                state = await asyncio.to_thread(arm.ctl.read)
                grip = state.gripper_opening
                if not holding(state):
                    raise MissionError(f"the {box.name} slipped out while lifting (gripper at {grip:.3f})")
                # Carry: the arm holds its joint angles; the UAV climbs, flies, comes down.
                await goto(hover_grasp + clear, tolerance_m=0.1, settle_s=0.5)
                # The altitude estimate's error found at the pick is the estimator's, so it holds at the
                # place too (mostly): the box comes down to PUT_DOWN_ABOVE_M above the expected touch.
                place_grasp = place_surface + GRASP_ABOVE_SURFACE_M * up + np.array([0.0, 0.0, pick_offset])
                start = place_grasp + PUT_DOWN_ABOVE_M * up - tip_offset
                await goto(start + clear, tolerance_m=0.1, settle_s=0.5)
                # The arm into its nominal posture (hand vertical) high above the place, then down to the start.
                await _joint_move(arm, NOMINAL_ANGLES_RAD, CLOSED, 1.5)
                await goto(start, settle_s=1.0)
                state = arm.state = await asyncio.to_thread(arm.ctl.read)
                if not holding(state):
                    raise MissionError(
                        f"the {box.name} was lost during the carry (gripper at {state.gripper_opening:.3f})"
                    )
                # Put it down (ArmTracker.put_down): lowered by the vehicle with the hand vertical until the
                # vehicle stalls on it, seated, level, released.
                seek_end = place_grasp + PUT_DOWN_BELOW_M * -up - tip_offset
                found = await tracker.put_down(set_hover, start, seek_end)
                if found is None:
                    raise MissionError(
                        f"the {box.name} touched nothing down to {np.round(seek_end, 3).tolist()} (hover)"
                    )
                touch, hover_place = found
                place_offset = float(touch[2] - place_grasp[2]) + pick_offset
                # Away: the open fingers straight up (the vehicle climbs), then stow.
                await goto(hover_place + CARRY_CLIMB_M * up, tolerance_m=0.1, settle_s=0.5)
                await _joint_move(arm, stow, OPEN, 3.0)
                # Home.
                await goto(hover_place + clear, tolerance_m=0.2, settle_s=0.5)
                await goto(np.array([0.0, 0.0, (hover_pick + clear)[2]]), tolerance_m=0.3, settle_s=1.0)
                await action.land()
                await wait_landed_and_disarmed(system, timeout_s)
                end = await first_value(telemetry.subscribe_position(), timeout_s=10, what="position")
            finally:
                await feed.stop()
    except LimitError as exc:
        raise MissionError(f"the arm refused a target: {exc}") from exc
    finally:
        if arm is not None:
            arm.close()
    return GraspResult(
        box.name,
        pick_offset,
        grip,
        expected_opening,
        place_offset,
        distance_m(home.latitude_deg, home.longitude_deg, end.latitude_deg, end.longitude_deg),
    )


def run(scenario, buses_json: Path, url: str = DEFAULT_URL, **kwargs) -> GraspResult:
    return asyncio.run(fly(scenario, buses_json, url, **kwargs))
