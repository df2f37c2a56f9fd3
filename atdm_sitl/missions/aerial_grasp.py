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
- The hover wanders by centimetres; the arm compensates: at ``arm_rate_hz`` the script reads
  the vehicle's CURRENT estimated position (``position``, relative to home) and heading (roll and
  pitch too with ``use_estimated_tilt``) from telemetry, and solves the arm's inverse kinematics
  (:meth:`atdm_sitl.arm.mounted.MountedArm.solve`: damped least squares, position only, with a
  posture term, within the joint limits) so the finger tips stay on the object's known position.
- The vertical search is carried by the VEHICLE (:meth:`.grasp_tracker.ArmTracker.descend`): from a hover where
  the tips hang well above the object, the hover setpoint goes down at descent_speed_m_s while the
  arm keeps the tips over the object at its nominal posture, until the tips stand on the pedestal
  beside the object (the open fingers straddle it); the gripper closes right there, the vehicle
  pressing the hand onto the pedestal (pick_press_m) and the tips' height held relative to the
  vehicle, once the tips are over the object (close_within_m). From a fixed
  hover the arm reaches only ~+-5 cm up or down with the hand vertical, less than the altitude
  estimate's error (4-7 cm measured); an arm-only search saturated the IK at the wrist limit and put
  the tips 3-8 cm short horizontally (bench/grasp_decomposition.py, which splits the tips' error
  into position estimate, attitude, joint reports and kinematics against MuJoCo's truth).
- Putting the object down is guarded (:func:`.grasp_put_down.put_down`): the arm holds its nominal
  posture (hand, and so the held box, vertical) while the vehicle lowers it at a rate set in
  simulation time; the touch is the vehicle stalling on it, then a press checks it is seated and the
  drives' reports that the hand is level before the gripper opens. (The IK-compensated search of the
  pick tilted the hand by up to 25 deg there, and a box released beyond 31 deg falls on its side.)
- The hold is verified from the gripper servo's position over the TTL bus (it stalls at the
  object's width, current-based position mode: ``ArmController.configure``).

Poses: the scenario's poses are local NED relative to home on the GROUND; the autopilot's relative
altitude is that of the vehicle's centre of mass, which rests :func:`resting_height_m` above the
ground at home, so world down = -(relative altitude + resting height).

The script reads top to bottom in :func:`fly`; every number it uses is a field of
:class:`~atdm_sitl.missions.grasp_tuning.GraspTuning` (with where it comes from). The links to the
vehicle and the arm are :mod:`.grasp_link`, the arm loop :mod:`.grasp_tracker`, the put-down
:mod:`.grasp_put_down`; the arm's kinematics and IK are :mod:`atdm_sitl.arm`.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from atdm_sitl.arm.mounted import PAD_FACE_AT_CLOSED_M, PALM_ABOVE_TIPS_M, MountedArm
from atdm_sitl.errors import LimitError
from atdm_sitl.missions import grasp_link as link
from atdm_sitl.missions.common import (
    CONNECT_TIMEOUT_S,
    DEFAULT_URL,
    MissionError,
    connected,
    distance_m,
    first_value,
    wait_landed_and_disarmed,
    wait_ready,
)
from atdm_sitl.missions.grasp_put_down import put_down
from atdm_sitl.missions.grasp_tracker import ArmTracker, TraceSample
from atdm_sitl.missions.grasp_tuning import CLOSED, OPEN, GraspTuning

__all__ = [
    "STEPS",
    "GraspResult",
    "GraspTuning",
    "TraceSample",
    "check_graspable",
    "expected_grip_opening",
    "fly",
    "grasp_arm",
    "run",
]

log = logging.getLogger(__name__)

#: The mission's steps in order, as ``fly(on_step=...)`` names them.
STEPS = (
    "connect",
    "arm link",
    "take-off",
    "approach",
    "search",
    "grasp",
    "lift",
    "carry",
    "put down",
    "return and land",
)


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


async def settled_grip(tracker: ArmTracker, tip_ned: np.ndarray, vehicle_down_ref_m: float, tuning: GraspTuning):
    """The arm's state once the closing gripper has stopped (GraspTuning.grip_settle_s: the fingers
    move on simulation time, which may run slower than the mission's wall clock); the hand is held
    at ``tip_ned`` meanwhile."""
    arm = tracker.arm
    state = await asyncio.to_thread(arm.ctl.read)
    end = time.monotonic() + tuning.grip_settle_s
    while time.monotonic() < end:
        await tracker.hold(tip_ned, CLOSED, tuning.grip_settle_step_s, vehicle_down_ref_m=vehicle_down_ref_m)
        now = await asyncio.to_thread(arm.ctl.read)
        moved = abs(now.gripper_opening - state.gripper_opening)
        state = now
        if moved < tuning.grip_settle_moved:
            break
    return state


def grasp_arm(vehicle, tuning: GraspTuning = GraspTuning()) -> MountedArm:
    """The arm as the mission solves it: the IK pulls towards the nominal posture, weights the
    sideways error by ``lateral_weight``, and keeps the wrist's bending direction th2 within
    +-``wrist_direction_limit_rad``: th2 moves the tips sideways only weakly, and letting the IK use
    all of it (+-pi/4) for a few cm of lateral error swung the hand by 0.3-0.5 rad and bent it out of
    the closing plane (measured)."""
    lower = np.array(vehicle.arm.joints.lower_rad, dtype=float)
    upper = np.array(vehicle.arm.joints.upper_rad, dtype=float)
    lower[1] = max(lower[1], -tuning.wrist_direction_limit_rad)
    upper[1] = min(upper[1], tuning.wrist_direction_limit_rad)
    return MountedArm(
        vehicle, posture_rad=tuning.nominal_rad, lower_rad=lower, upper_rad=upper, lateral_weight=tuning.lateral_weight
    )


def expected_grip_opening(thickness_m: float, vehicle) -> float:
    """The gripper opening (fraction of finger_travel_m) at which the pads touch an object this thick."""
    return max(0.0, (thickness_m / 2 - PAD_FACE_AT_CLOSED_M) / (vehicle.gripper.finger_travel_m / 2))


def check_graspable(box, vehicle, tuning: GraspTuning = GraspTuning()) -> None:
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
    if 2 * box.half_size_m[2] > PALM_ABOVE_TIPS_M + tuning.grasp_above_surface_m - 0.005:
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
    tuning: GraspTuning = GraspTuning(),
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
    on_step: Callable[[str], None] | None = None,
    arm_variant: str = "atdm",
) -> GraspResult:
    """The whole mission; every step has a deadline of at most ``timeout_s`` (wall clock).

    ``use_estimated_tilt``: the arm compensation uses the estimated position and heading always, and
    the estimated roll and pitch only when True. Default False, measured: hovering with the arm
    reaching out, the embedded autopilot's attitude estimate pitched 3-6 deg nose-down while the
    true pitch stayed within ~1.3 deg of level; on the 0.84 m lever of the arm that is 5-9 cm at the
    fingers, so "level" is the better estimate there. With an estimator whose tilt is good to ~1 deg
    (PX4's EKF2) pass True.

    ``trace``: when given, every tick of the arm loop is appended to it (:class:`TraceSample`), also
    when the mission fails. ``tuning``: the mission's numbers (:class:`GraspTuning`). ``on_step(name)``
    hears each step as it begins (:data:`STEPS`), so a caller knows at which one a failure happened.
    ``arm_variant``: the arm the session simulates ("serial": the comparison arm's joint drives)."""
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from atdm_sitl.plant.mjcf import resting_height_m
    from atdm_sitl.vehicle.loader import load_vehicle

    vehicle = scenario.apply_to(vehicle or load_vehicle())  # the gripper the run's plant has
    h0 = resting_height_m(vehicle)
    geo = grasp_arm(vehicle, tuning)
    yaw = math.radians(yaw_deg)
    box = scenario.pick
    check_graspable(box, vehicle, tuning)
    up = np.array([0.0, 0.0, -1.0])
    heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    centre = np.array(box.position_ned_m)
    half_h = box.half_size_m[2]
    pick_surface = centre + half_h * -up  # the pedestal's top under the box's centre
    place_surface = np.array(scenario.place_position_ned_m) + half_h * -up
    grasp_nominal = pick_surface + tuning.grasp_above_surface_m * up
    hover_pick = geo.hover_point_ned(grasp_nominal, yaw)
    nominal_tip = grasp_nominal
    # Placing: the box's bottom touches the place surface with the tips where they hold it.
    hover_place = geo.hover_point_ned(place_surface + tuning.grasp_above_surface_m * up, yaw)
    clear = tuning.carry_climb_m * up
    stow = np.array(vehicle.arm.stow_angles_rad, dtype=float)
    expected_opening = expected_grip_opening(2 * box.half_size_m[0], vehicle)

    def holding(state) -> bool:
        return abs(state.gripper_opening - expected_opening) < tuning.hold_tolerance

    step = on_step or (lambda name: None)
    arm = None
    try:
        step("connect")
        async with connected(url, connect_timeout_s) as system:
            telemetry, action, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
            await wait_ready(system, timeout_s)
            step("arm link")
            # The arm's buses after the autopilot: the simulator steps (and its drives answer) only
            # once a flight stack is in lockstep with it.
            arm = await asyncio.to_thread(link.CanArm, vehicle, buses_json, arm=arm_variant)
            home = await first_value(telemetry.subscribe_home(), timeout_s=timeout_s, what="home position")
            feed = link.PoseFeed(telemetry, home, h0, use_estimated_tilt=use_estimated_tilt)
            feed.start()
            tracker = ArmTracker(arm, geo, feed, tuning, trace)

            async def set_hover(point: np.ndarray) -> None:
                await link.set_hover(action, home, point, yaw_deg, h0)

            async def goto(point: np.ndarray, tolerance_m: float = 0.05, settle_s: float = 2.0) -> None:
                await link.goto(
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
                await link.joint_move(arm, stow, OPEN, 0.5, tuning.arm_rate_hz)
                step("take-off")
                await param.set_param_float("MPC_XY_CRUISE", tuning.carry_speed_m_s)
                await param.set_param_float("MIS_TAKEOFF_ALT", float(-(hover_pick + clear)[2] - h0))
                await link.height_on_rtk(telemetry, param, timeout_s, tuning)
                await action.arm()
                await action.takeoff()
                await first_value(
                    telemetry.subscribe_position(),
                    lambda p: p.relative_altitude_m > -(hover_pick + clear)[2] - h0 - 0.3,
                    timeout_s=timeout_s,
                    what="take-off",
                )
                step("approach")
                # Pick: from behind and above, the arm unstowed there into its nominal posture (the
                # tips 0.5 m short of the object and carry_climb_m above it), then over the object.
                await goto(hover_pick + clear - 0.5 * heading, tolerance_m=0.2, settle_s=0.5)
                await link.joint_move(arm, tuning.nominal_rad, OPEN, 3.0, tuning.arm_rate_hz)
                await goto(hover_pick + clear, tolerance_m=0.1, settle_s=0.5)
                # Down to where the tips hang approach_above_grasp_m above the grasp height (clear of
                # the object's top whatever the altitude estimate's error), then the search by touch.
                tip_offset = nominal_tip - hover_pick  # the tips below the hover, nominal posture
                start = hover_pick + tuning.approach_above_grasp_m * up
                # (The arm holds its posture on the way: following a 0.3 m descent at the autopilot's
                # pace by IK outran the drives.)
                approach_tip = np.array([centre[0], centre[1], (start + tip_offset)[2]])
                for attempt in range(1, tuning.pick_attempts + 1):
                    step("search")
                    await goto(start, settle_s=1.0)
                    await tracker.hold(approach_tip, OPEN, 1.0)
                    found = await tracker.descend(
                        set_hover, centre, tip_offset, start, hover_pick + tuning.seek_below_surface_m * -up, OPEN
                    )
                    if found is None:
                        raise MissionError(
                            "no contact down to "
                            f"{np.round(pick_surface + tuning.seek_below_surface_m * -up, 3).tolist()}: the "
                            "pick surface is not where the scenario says (or the altitude estimate is off "
                            f"by more than {tuning.seek_below_surface_m} m)"
                        )
                    touch, hover_grasp = found
                    step("grasp")
                    # The surface as the estimate sees it (the tips stood on it beside the object).
                    pick_offset = float(touch[2] - pick_surface[2])
                    # Close at once, the tips where they touched: the altitude estimate's error drifts
                    # by 2-3 cm within the ~5 s a re-positioning took, and the grasp then held only the
                    # top few mm of the object (it slid out during the carry, measured). Close while
                    # still compensating: a fixed arm would be dragged by the hover's wander.
                    # The tips' height follows the vehicle's from here (ArmTracker.move's vehicle_down_ref_m).
                    grasp = np.array([centre[0], centre[1], touch[2]]) + tuning.grasp_above_surface_m * up
                    ref = float(hover_grasp[2]) - tuning.pick_press_m  # the vehicle's estimated down at the touch
                    await tracker.move(
                        grasp, grasp, (OPEN, CLOSED), 1.5, vehicle_down_ref_m=ref, tips_within_m=tuning.close_within_m
                    )
                    await tracker.hold(grasp, CLOSED, 0.5, vehicle_down_ref_m=ref)
                    state = arm.state = await settled_grip(tracker, grasp, ref, tuning)
                    tracker.record("closed", grasp)
                    if holding(state):
                        break
                    why = (
                        f"the gripper closed to {state.gripper_opening:.3f}, not on the {box.name} "
                        f"(expected {expected_opening:.3f}): missed it"
                    )
                    if attempt == tuning.pick_attempts:
                        raise MissionError(f"{why} ({attempt} attempts)")
                    # Open, the tips up a little, and the whole search again from above (a touch that
                    # was none, or a finger on the object: both measured).
                    log.warning("%s; again from above", why)
                    await tracker.move(grasp, grasp, (CLOSED, OPEN), 1.0, vehicle_down_ref_m=ref)
                    await tracker.move(grasp, grasp + 0.03 * up, OPEN, 0.5, vehicle_down_ref_m=ref)
                step("lift")
                # The press off (the vehicle holds where the hand holds it), then the arm lifts the box.
                await set_hover(np.array([hover_grasp[0], hover_grasp[1], feed.position_ned_m[2]]))
                lifted = grasp + tuning.lift_height_m * up
                await tracker.move(grasp, lifted, CLOSED, 1.5, vehicle_down_ref_m=ref)
                await tracker.hold(lifted, CLOSED, 0.5, vehicle_down_ref_m=ref)
                state = await asyncio.to_thread(arm.ctl.read)
                grip = state.gripper_opening
                if not holding(state):
                    raise MissionError(f"the {box.name} slipped out while lifting (gripper at {grip:.3f})")
                step("carry")
                # Carry: the arm holds its joint angles; the UAV climbs, flies, comes down.
                await goto(hover_grasp + clear, tolerance_m=0.1, settle_s=0.5)
                # The altitude estimate's error found at the pick is the estimator's, so it holds at the
                # place too (mostly): the box comes down to put_down_above_m above the expected touch.
                place_grasp = place_surface + tuning.grasp_above_surface_m * up + np.array([0.0, 0.0, pick_offset])
                start = place_grasp + tuning.put_down_above_m * up - tip_offset
                await goto(start + clear, tolerance_m=0.1, settle_s=0.5)
                # The arm into its nominal posture (hand vertical) high above the place, then down to the start.
                await link.joint_move(arm, tuning.nominal_rad, CLOSED, 1.5, tuning.arm_rate_hz)
                await goto(start, settle_s=1.0)
                state = arm.state = await asyncio.to_thread(arm.ctl.read)
                if not holding(state):
                    raise MissionError(
                        f"the {box.name} was lost during the carry (gripper at {state.gripper_opening:.3f})"
                    )
                step("put down")
                # Put it down (grasp_put_down.put_down): lowered by the vehicle with the hand vertical until the
                # vehicle stalls on it, seated, level, released.
                seek_end = place_grasp + tuning.put_down_below_m * -up - tip_offset
                found = await put_down(tracker, set_hover, start, seek_end)
                if found is None:
                    raise MissionError(
                        f"the {box.name} touched nothing down to {np.round(seek_end, 3).tolist()} (hover)"
                    )
                touch, hover_place = found
                place_offset = float(touch[2] - place_grasp[2]) + pick_offset
                step("return and land")
                # Away: the open fingers straight up (the vehicle climbs), then stow.
                await goto(hover_place + tuning.carry_climb_m * up, tolerance_m=0.1, settle_s=0.5)
                await link.joint_move(arm, stow, OPEN, 3.0, tuning.arm_rate_hz)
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
