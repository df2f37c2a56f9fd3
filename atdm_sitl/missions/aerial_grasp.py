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
- The last centimetres are arm motions (the UAV holds its hover point, and the arm moves only while
  it is within :data:`DESCEND_WITHIN_M` of it): a guarded move down onto the box that stops where a
  drive is blocked (the palm or a finger touching), backs off, and closes there; putting the box
  down stops likewise at the pedestal.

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

from atdm_sitl.can.arm import INNFOS_ROLES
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
#: The finger pads span 0..0.05 m above the tips and the palm starts 0.06 m above them (mjcf's
#: gripper). Our choice: the tips go 0.03 m below the box's top, so 3 cm of pad holds the box and the
#: palm clears the top by 3 cm: +-3 cm of vertical error is tolerated either way.
TIP_BELOW_TOP_M = 0.03
PALM_ABOVE_TIPS_M = 0.06
#: Our choice: the open fingers approach from this high above the grasp point (m) ...
APPROACH_HEIGHT_M = 0.05
#: ... and lift the box this far off its pedestal by the arm before the UAV moves (m).
LIFT_HEIGHT_M = 0.06
#: The nominal grasp pose: elbow bent 1.0 rad forward, the wrist bent back as much, so the fingers
#: point straight down 0.33 m ahead of and 0.84 m below the vehicle's centre. The arm can still
#: extend 0.16 m (straight it reaches 1.00 m down) and the bent wrist can swing its tips sideways:
#: a flatter pose (0.6 rad) left 6 cm, which the hover's vertical wander used up (a flight knocked
#: the box over with the arm straight and the wrist direction at its limit).
NOMINAL_ANGLES_RAD = np.array([0.5, 0.0, -0.5, 0.0])
#: Weight of the sideways tip error in the IK (see ArmGeometry.solve): the box's 8 cm length that
#: way tolerates +-2.8 cm, the fingers' closing axis only +-1.1 cm.
LATERAL_WEIGHT = 0.5
#: The arm moves the tips down to the box only while the vehicle is this close (horizontally) to
#: its hover point (m): beyond it the arm would run out of reach. Our choice.
DESCEND_WITHIN_M = 0.04
#: Putting the box down, a drive that cannot reach its target for this long (s) means the box
#: sits on the pedestal (the altitude estimate was high): the arm stops there and lets go.
CONTACT_TIMEOUT_S = 0.3
#: After a contact, the tips back off this far (m) before the fingers close or open.
CONTACT_BACKOFF_M = 0.015
#: Our choice: the box is let go this far above its resting height on the place pedestal, so an
#: altitude estimate a few cm high (3-6 cm measured in flight, baro-referenced) does not press it
#: into the pedestal through stiff tendons, which blocks the arm (m).
PLACE_DROP_M = 0.03
#: Largest change of any joint target per compensation tick (rad): 0.6 rad/s at ARM_RATE_HZ.
MAX_JOINT_STEP_RAD = 0.03
#: Rate of the arm compensation loop (wall clock, like the telemetry that feeds it).
ARM_RATE_HZ = 20.0
#: Our margin on the drive's 1 R position-step rule: trajectories are split so no command moves a
#: motor more than this (revolutions).
MAX_MOTOR_STEP_R = 0.7
#: Gripper openings (0 closed .. 1 = finger_travel_m).
OPEN, CLOSED = 1.0, 0.0

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class GraspResult:
    picked: str
    grasp_error_m: float  # tip-to-target distance (estimate) when the gripper closed
    place_error_m: float  # tip-to-target distance (estimate) when the gripper opened
    landed_distance_from_home_m: float


# ------------------------------------------------------------------------------------- geometry


def quat_to_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """Rotation matrix of a unit quaternion; for MAVLink's attitude: body FRD -> NED."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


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
        self.mount_frd = _FLU_TO_FRD @ np.asarray(arm.mount_position_m, dtype=float)
        self.r_frd_0 = _FLU_TO_FRD @ arm.mount_rotation()

    def tip_in_frame0(self, th: np.ndarray) -> np.ndarray:
        t = kinematics.forward(self.arm, th)
        return (t @ np.append(TIP_IN_FRAME7_M, 1.0))[:3]

    def tip_body_frd(self, th: np.ndarray) -> np.ndarray:
        return self.mount_frd + self.r_frd_0 @ self.tip_in_frame0(th)

    def tip_ned(self, th: np.ndarray, vehicle_ned_m: np.ndarray, r_ned_frd: np.ndarray) -> np.ndarray:
        return np.asarray(vehicle_ned_m) + r_ned_frd @ self.tip_body_frd(th)

    def solve(self, target_ned_m: np.ndarray, vehicle_ned_m: np.ndarray, r_ned_frd: np.ndarray,
              seed_rad: np.ndarray, *, iterations: int = 30, damping: float = 0.03, posture: float = 0.01,
              lateral_weight: float = LATERAL_WEIGHT, tolerance_m: float = 1e-4) -> tuple[np.ndarray, float]:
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


# ------------------------------------------------------------------------------------- the arm over CAN


class ArmBlockedError(LimitError):
    """The drives did not get the arm to its target in time: something holds it (a contact)."""


class CanArm:
    """The arm's host side over the run's buses (``buses.json``): one socketcand client per CAN
    channel with an :class:`InnfosDriver`, the TTL pty with a :class:`DynamixelDriver`, and the
    :class:`ArmController`. Trajectories are split so no motor steps more than MAX_MOTOR_STEP_R."""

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
        self.cycles = 0  # CAN cycles of the step-limited approach (a figure for the report)
        try:
            drivers = {}
            for role in INNFOS_ROLES:
                ch = devices[role]["bus"]
                if ch not in drivers:
                    # tcp_tune: TCP_NODELAY. Without it a setpoint and the request behind it meet Nagle and
                    # delayed ACK: ~50 ms per cycle instead of ~1 ms (measured).
                    bus = can.Bus(interface="socketcand", host=ep["host"], port=ep["port"], channel=ch,
                                  tcp_tune=True)
                    self._buses.append(bus)
                    drivers[ch] = InnfosDriver(bus, timeout_s=timeout_s, retries=3)
            self.dxl = DynamixelDriver(tty)
            innfos = {r: drivers[devices[r]["bus"]] for r in INNFOS_ROLES}
            self.ctl = ArmController(vehicle, innfos, self.dxl)
            self.ctl.configure()
            state = self.ctl.read()
            self.q = np.append(state.angles_rad, state.gripper_opening)  # the last command (or reading)
            self.present_r = self._motor_r(self.q)  # the drives' positions in the last reply (R)
        except BaseException:
            self.close()
            raise

    def _motor_r(self, q: np.ndarray) -> np.ndarray:
        from atdm_sitl.can.transmission import ROLES

        phi = self.ctl.tr.capstan_angles(q)
        return np.array([self.ctl.motor_r(phi[ROLES.index(r)]) for r in INNFOS_ROLES])

    def _innfos_cycle(self, positions_r: np.ndarray) -> np.ndarray:
        """One position cycle on every CAN bus (started together, like ArmController's); the motors'
        present positions (R) from the replies."""
        ids = self.ctl.ids
        per_bus: dict[int, tuple] = {}
        for role, r in zip(INNFOS_ROLES, positions_r):
            drv = self.ctl.innfos[role]
            per_bus.setdefault(id(drv), (drv, {}))[1][ids[role]] = float(r)
        started = [(drv, drv.cycle_begin(targets)) for drv, targets in per_bus.values()]
        states = {}
        for drv, pending in started:
            states.update(drv.cycle_finish(pending))
        self.cycles += 1
        return np.array([states[ids[r]].position_r for r in INNFOS_ROLES])

    def command(self, angles_rad: np.ndarray, gripper_opening: float, *, timeout_s: float = 10.0) -> None:
        """Move to the joint target (th1..th4, gripper opening).

        The drive ignores a position target more than 1 R from its PRESENT position, so a far target
        is approached in motor space, each drive at most MAX_MOTOR_STEP_R ahead of its position
        in the previous cycle's reply, back to back (the CAN round trip paces them). This runs on
        the INNFOS drivers directly, so it also brings back an arm that hung outside its joint range
        while the drives were off (the controller refuses such targets, rightly). The final command,
        and any change of roll or gripper, goes through :class:`ArmController`. LimitError when the
        target is not reachable or not reached within ``timeout_s``."""
        target = np.append(np.asarray(angles_rad, dtype=float), gripper_opening)
        why = self.ctl.tr.check_reachable(target)
        if why is not None:
            raise LimitError(f"arm target refused: {why}")
        goal_r = self._motor_r(target)
        deadline = time.monotonic() + timeout_s
        servos = not np.array_equal(target[3:], self.q[3:])
        while True:
            while float(np.max(np.abs(goal_r - self.present_r))) > MAX_MOTOR_STEP_R:
                if time.monotonic() > deadline:
                    raise ArmBlockedError(f"the arm did not reach {np.round(target, 3).tolist()} within {timeout_s:g} s "
                                     f"(motors at {np.round(self.present_r, 2).tolist()} R, "
                                     f"target {np.round(goal_r, 2).tolist()} R)")
                step = np.clip(goal_r - self.present_r, -MAX_MOTOR_STEP_R, MAX_MOTOR_STEP_R)
                self.present_r = self._innfos_cycle(self.present_r + step)
            if not servos:
                self.present_r = self._innfos_cycle(goal_r)
                break
            # Roll or gripper change: through the controller, which checks the step against the motors'
            # positions it reads now (they may have moved since the last cycle: go round again if so).
            state = self.ctl.read()
            self.present_r = self._motor_r(np.append(state.angles_rad, state.gripper_opening))
            if float(np.max(np.abs(goal_r - self.present_r))) <= MAX_MOTOR_STEP_R:
                self.ctl.command(target)
                self.present_r = goal_r
                break
        self.q = target

    def joint_state(self):
        """The arm's joint state as the drives and servos report it."""
        state = self.ctl.read()
        self.present_r = self._motor_r(np.append(state.angles_rad, state.gripper_opening))
        return state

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
        self.attitude_time_us = 0  # the autopilot's time stamp of the attitude in use
        self._tasks: list[asyncio.Task] = []

    def start(self) -> None:
        self._tasks = [asyncio.create_task(self._positions()), asyncio.create_task(self._attitudes())]

    async def _positions(self) -> None:
        from atdm_sitl.autopilot.geo import geo_to_ned

        async for p in self._t.subscribe_position():
            n, e = geo_to_ned(self._home.latitude_deg, self._home.longitude_deg, p.latitude_deg, p.longitude_deg)
            self.position_ned_m = np.array([n, e, -(p.relative_altitude_m + self._h0)])

    async def _attitudes(self) -> None:
        async for q in self._t.subscribe_attitude_quaternion():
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


async def _goto(action, feed: PoseFeed, home, point_ned: np.ndarray, yaw_deg: float, resting_height_m: float,
                *, tolerance_m: float, timeout_s: float, settle_s: float) -> None:
    """goto_location to a scenario-frame point, then wait until within tolerance for settle_s."""
    lat, lon = offset(home.latitude_deg, home.longitude_deg, float(point_ned[0]), float(point_ned[1]))
    alt = home.absolute_altitude_m + (-float(point_ned[2]) - resting_height_m)
    log.info("goto %s (scenario NED)", np.round(point_ned, 3).tolist())
    await action.goto_location(lat, lon, alt, yaw_deg)
    deadline = time.monotonic() + timeout_s
    inside_since = None
    while True:
        now = time.monotonic()
        if now > deadline:
            raise MissionError(f"did not hold {np.round(point_ned, 2).tolist()} within {tolerance_m} m "
                               f"in {timeout_s:g} s (at {np.round(feed.position_ned_m, 2).tolist()})")
        if float(np.linalg.norm(feed.position_ned_m - point_ned)) < tolerance_m:
            inside_since = inside_since or now
            if now - inside_since >= settle_s:
                return
        else:
            inside_since = None
        await asyncio.sleep(0.05)


async def _track(arm: CanArm, geo: ArmGeometry, feed: PoseFeed, start_ned: np.ndarray, end_ned: np.ndarray,
                 gripper: float | tuple[float, float], duration_s: float, hover_ned: np.ndarray | None = None,
                 timeout_s: float = 60.0, stop_on_contact: bool = False) -> np.ndarray:
    """Move the tips from start to end (scenario frame) in duration_s while compensating the vehicle's
    motion by IK at ARM_RATE_HZ (the target advances only while the vehicle is within DESCEND_WITHIN_M of
    ``hover_ned``, when given). Returns the last target: ``end_ned``, or with ``stop_on_contact`` the
    target at which the arm was blocked (a drive short of its target for CONTACT_TIMEOUT_S)."""
    period = 1.0 / ARM_RATE_HZ
    g0, g1 = gripper if isinstance(gripper, tuple) else (gripper, gripper)
    last = time.monotonic()
    deadline = last + timeout_s
    progress_s = 0.0
    seed = arm.q[:4]
    residual = 0.0
    log.info("arm: tips %s -> %s in %.1f s, gripper %.1f; vehicle at %s", np.round(start_ned, 3).tolist(),
             np.round(end_ned, 3).tolist(), duration_s, g1, np.round(feed.position_ned_m, 3).tolist())
    while True:
        now = time.monotonic()
        if now > deadline:
            raise MissionError(f"the vehicle did not stay within {DESCEND_WITHIN_M} m of its hover point "
                               f"long enough to move the arm in {timeout_s:g} s")
        off = 0.0 if hover_ned is None else float(np.linalg.norm((feed.position_ned_m - hover_ned)[:2]))
        if off < DESCEND_WITHIN_M:  # the target advances only while the hover is good enough
            progress_s += now - last
        last = now
        s = min(1.0, progress_s / duration_s) if duration_s > 0 else 1.0
        target = start_ned + (end_ned - start_ned) * s
        th, residual = geo.solve(target, feed.position_ned_m, feed.r_ned_frd, seed)
        # No jumps: near full extension the IK can switch to another branch (the wrist unbending),
        # which the drives take long to follow and a guarded move would mistake for a contact.
        th = seed + np.clip(th - seed, -MAX_JOINT_STEP_RAD, MAX_JOINT_STEP_RAD)
        try:
            await asyncio.to_thread(arm.command, th, g0 + (g1 - g0) * s, timeout_s=CONTACT_TIMEOUT_S if stop_on_contact else 10.0)
        except ArmBlockedError as exc:
            if not stop_on_contact:
                raise
            # Where the tips are: the drives' joint state (the command went on below the contact).
            state = await asyncio.to_thread(arm.joint_state)
            arm.q = np.append(state.angles_rad, arm.q[4])
            at = geo.tip_ned(state.angles_rad, feed.position_ned_m, feed.r_ned_frd)
            log.info("arm: stopped by a contact at %s, target was %s (%s)", np.round(at, 3).tolist(),
                     np.round(target, 3).tolist(), exc)
            return at
        seed = th
        if s >= 1.0:
            log.info("arm: at %s rad, IK residual %.4f m, %d CAN cycles so far", np.round(th, 3).tolist(),
                     residual, arm.cycles)
            return target
        await asyncio.sleep(period)


async def _joint_move(arm: CanArm, angles: np.ndarray, gripper: float, duration_s: float) -> None:
    """A straight joint-space move (no compensation): stow and unstow, open and close."""
    period = 1.0 / ARM_RATE_HZ
    start = arm.q.copy()
    goal = np.append(np.asarray(angles, dtype=float), gripper)
    n = max(1, round(duration_s * ARM_RATE_HZ))
    for k in range(1, n + 1):
        q = start + (goal - start) * (k / n)
        await asyncio.to_thread(arm.command, q[:4], float(q[4]))
        await asyncio.sleep(period)


async def fly(scenario, buses_json: Path, url: str = DEFAULT_URL, *, vehicle=None, yaw_deg: float = 0.0,
              timeout_s: float = 120.0, use_estimated_tilt: bool = False) -> GraspResult:
    """The whole mission; every step has a deadline of at most ``timeout_s`` (wall clock).

    ``use_estimated_tilt``: the arm compensation uses the estimated position and heading always, and
    the estimated roll and pitch only when True. Default False, measured: hovering with the arm
    reaching out, the embedded autopilot's attitude estimate pitches 3-6 deg nose-down while the
    true pitch stays within ~1.3 deg of level; on the 0.84 m lever of the arm that is 5-9 cm at the
    fingers, so "level" is the better estimate there. With an estimator whose tilt is good to ~1 deg
    (PX4's EKF2) pass True."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from atdm_sitl.plant.mjcf import resting_height_m
    from atdm_sitl.vehicle.config import load_vehicle

    vehicle = scenario.apply_to(vehicle or load_vehicle())  # the gripper the run's plant has
    h0 = resting_height_m(vehicle)
    geo = ArmGeometry(vehicle)
    yaw = math.radians(yaw_deg)
    box = scenario.pick
    top = np.array(box.position_ned_m) - np.array([0.0, 0.0, box.half_size_m[2]])
    grasp_tip = top + np.array([0.0, 0.0, TIP_BELOW_TOP_M])
    # A guarded move finds the box's top: the tips are sent down to where the palm would be 1 cm
    # into the box, and stop where the palm touches it (the altitude estimate was measured 2-8 cm
    # high in flight, more than the 6 cm between the tips and the palm).
    seek_tip = top + np.array([0.0, 0.0, PALM_ABOVE_TIPS_M + 0.01])
    nominal_grasp_tip = grasp_tip
    up = np.array([0.0, 0.0, -1.0])
    # Placing: the box's centre on the place point; the tips hold it where they grasped it.
    place_tip = (np.array(scenario.place_position_ned_m) + (grasp_tip - np.array(box.position_ned_m))
                 + PLACE_DROP_M * np.array([0.0, 0.0, -1.0]))
    hover_pick = geo.hover_point_ned(grasp_tip, yaw)
    hover_place = geo.hover_point_ned(place_tip, yaw)
    stow = np.array(vehicle.arm.stow_angles_rad, dtype=float)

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
            try:
                await feed.ready(timeout_s)
                await _joint_move(arm, stow, OPEN, 0.5)
                await param.set_param_float("MIS_TAKEOFF_ALT", float(-hover_pick[2] - h0))
                await action.arm()
                await action.takeoff()
                await first_value(telemetry.subscribe_position(),
                                  lambda p: p.relative_altitude_m > -hover_pick[2] - h0 - 0.3,
                                  timeout_s=timeout_s, what="take-off")
                # Pick.
                await _goto(action, feed, home, hover_pick, yaw_deg, h0, tolerance_m=0.05, timeout_s=timeout_s,
                            settle_s=2.0)
                above = grasp_tip + APPROACH_HEIGHT_M * up
                th, _ = geo.solve(above, feed.position_ned_m, feed.r_ned_frd, NOMINAL_ANGLES_RAD)
                await _joint_move(arm, th, OPEN, 3.0)
                await _track(arm, geo, feed, above, above, OPEN, 2.0)
                # Down onto the box; if the estimate is high, the palm (or a finger, on the pedestal)
                # touches first: the arm stops there and grasps from 1 cm above that point.
                hold = await _track(arm, geo, feed, above, seek_tip, OPEN, 5.0, hover_pick, stop_on_contact=True)
                grasp_tip = hold + CONTACT_BACKOFF_M * up if hold is not seek_tip else grasp_tip
                # The fingers hold the box where they closed: that much higher or lower to put it down.
                place_tip = place_tip + np.array([0.0, 0.0, grasp_tip[2] - nominal_grasp_tip[2]])
                await _track(arm, geo, feed, grasp_tip, grasp_tip, OPEN, 1.0)
                grasp_error = float(np.linalg.norm(
                    geo.tip_ned(arm.q[:4], feed.position_ned_m, feed.r_ned_frd) - grasp_tip))
                # Close while still compensating: once the fingers hold the box on its pedestal, a
                # fixed arm would be dragged by the hover's wander. The XM430 turns 9 rad in ~2 s.
                await _track(arm, geo, feed, grasp_tip, grasp_tip, (OPEN, CLOSED), 2.0)
                await _track(arm, geo, feed, grasp_tip, grasp_tip, CLOSED, 0.5)
                lifted = grasp_tip + LIFT_HEIGHT_M * up
                await _track(arm, geo, feed, grasp_tip, lifted, CLOSED, 2.0)
                # Carry (the arm holds its joint angles; the UAV flies).
                await _goto(action, feed, home, hover_place, yaw_deg, h0, tolerance_m=0.05, timeout_s=timeout_s,
                            settle_s=2.0)
                above_place = place_tip + LIFT_HEIGHT_M * up
                await _track(arm, geo, feed, above_place, above_place, CLOSED, 2.0)
                await _track(arm, geo, feed, above_place, place_tip, CLOSED, 3.0, hover_place, stop_on_contact=True)
                # (a contact there means the box sits on the pedestal already: let go where the arm is)
                release = geo.tip_ned(arm.q[:4], feed.position_ned_m, feed.r_ned_frd)  # where it stopped
                place_error = float(np.linalg.norm(release - place_tip))
                await _track(arm, geo, feed, release, release, (CLOSED, OPEN), 1.5)
                await _track(arm, geo, feed, release, release + APPROACH_HEIGHT_M * up, OPEN, 2.0)
                await _joint_move(arm, stow, OPEN, 3.0)
                # Home.
                over_home = np.array([0.0, 0.0, hover_pick[2]])
                await _goto(action, feed, home, over_home, yaw_deg, h0, tolerance_m=0.3, timeout_s=timeout_s,
                            settle_s=1.0)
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
    return GraspResult(box.name, grasp_error, place_error,
                       distance_m(home.latitude_deg, home.longitude_deg, end.latitude_deg, end.longitude_deg))


def run(scenario, buses_json: Path, url: str = DEFAULT_URL, **kwargs) -> GraspResult:
    return asyncio.run(fly(scenario, buses_json, url, **kwargs))
