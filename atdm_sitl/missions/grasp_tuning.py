"""The aerial grasp's tuning: every number the mission script uses, in one frozen dataclass.

Each default says where it comes from: a geometric margin, a measurement (of the mission flown
against the simulator, most with bench/grasp_decomposition.py), or our choice. The script
(:mod:`atdm_sitl.missions.aerial_grasp`) and its arm loop (:mod:`.grasp_tracker`,
:mod:`.grasp_put_down`) read them from one :class:`GraspTuning` instance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Gripper openings (0 closed .. 1 = finger_travel_m).
OPEN, CLOSED = 1.0, 0.0


@dataclass(frozen=True, slots=True)
class GraspTuning:
    """The mission's numbers (SI units, as the names say); ``GraspTuning()`` is what the mission flies."""

    #: Our choice: the tips grasp this far above where they touched the surface the object stands on:
    #: on it (the pads cover the object's whole height and the push of the first finger to touch acts
    #: at its foot, so the object slides to the hand's centre instead of tipping; see grasp.toml).
    grasp_above_surface_m: float = 0.0
    #: The search by touch (ArmTracker.descend) starts with the tips this far above the nominal grasp
    #: height (m): 13 cm above the surface by the estimate, clear of the 5 cm object's top even with the
    #: altitude estimate 6 cm high (4-6 cm measured: the tips are then lower than the estimate says) ...
    approach_above_grasp_m: float = 0.12
    #: ... and ends this far below it (m; an estimate too LOW makes the contact come later) ...
    seek_below_surface_m: float = 0.06
    #: ... with the vehicle's hover setpoint going down at this speed (m/s; the arm compensates the
    #: vehicle's lag behind it), a new goto every hover_step_m.
    descent_speed_m_s: float = 0.02
    hover_step_m: float = 0.005
    #: A contact: the tips as the drives report them (motor positions through the tendons, FK) stay this
    #: far (m) above the tips commanded, on contact_ticks arm ticks in a row (one tick of drive lag
    #: during a compensating move is not a contact). The drives' currents were tried first: during a
    #: move their dynamics swing the force they imply by +-50-100 N, far more than a touch (measured).
    contact_lift_m: float = 0.008
    contact_ticks: int = 2
    #: ... or the tips this far (m) above their target: on the object's pedestal the stiff arm (tendons
    #: ~3000 N m/rad) props the vehicle up rather than bending, so the vehicle stops following its
    #: descending setpoint and the tips stop following the target (measured: the hand stood on the
    #: pedestal while the joints tracked their commands to 1 mm). The arm moves near its nominal posture
    #: here (within its reach), so the IK's own shortfall is small.
    contact_short_m: float = 0.010
    #: In the search, the arm's command gives up waiting for the drives after this long (s): held, that
    #: is a contact when the tips are also contact_blocked_m above their command or target (the hand
    #: on the pedestal props the vehicle and holds the drives back); else the loop goes on.
    blocked_s: float = 1.0
    contact_blocked_m: float = 0.003
    #: The put-down (grasp_put_down.put_down). The arm holds its NOMINAL posture (hand vertical) and the
    #: VEHICLE lowers the object. The search by touch with the arm compensating by IK (as at the pick)
    #: put the box down tilted: the IK is position only and the arm has no redundancy in its plane, so
    #: every cm the vehicle is off its nominal offset tilts the hand (and the held box with it, to
    #: 0.1 deg) by ~2.5-3 deg (MountedArm.solve: 6 cm of stretch = 16 deg, 3 cm forward = 9 deg). The
    #: wall-clock descent ran at ~7 cm/s of simulation time on a quiet machine (2 cm/s x the real-time
    #: factor) and the vehicle lagged its setpoint by 5-7 cm; after the touch the IK turned the push into
    #: more stretch (the arm on the pedestal props the vehicle up, the IK reaches further down: measured
    #: on seed 20, the vehicle rose 3.4 cm and the hand tilted from 12 to 19 deg in the 2 s before the
    #: touch was declared). A 30 x 50 mm cross-section released on its edge beyond atan(15/25) = 31 deg
    #: falls on its side.
    #:
    #: First the vehicle settles at the start: over settle_s of simulation time its estimate moved less
    #: than settle_drift_m (after the arm's move to the nominal posture and a 0.3 m descent it hovered
    #: 3-7 cm off its setpoint, drifting ~0.5 cm/s for ~8 s: measured). At most settle_max_s.
    settle_s: float = 1.0
    settle_drift_m: float = 0.005
    settle_max_s: float = 15.0
    #: Then the setpoint goes down at put_down_speed_m_s of SIMULATION time, never more than
    #: put_down_lead_m further below the estimate than it was at the start (a propped vehicle is pushed
    #: down by the position controller's few-cm error only, ~1 N) ...
    put_down_speed_m_s: float = 0.015
    put_down_lead_m: float = 0.03
    #: ... from this far above the expected touch (m; the pick's touch measured the altitude estimate's
    #: error, and the box may hang up to ~2 cm below the tips in the grip) ...
    put_down_above_m: float = 0.08
    #: ... down to at most this far below it (m): the estimate drifts by ~1 cm within a press, and a
    #: seated box that a drift made look unseated lowers on (pressing no harder: put_down_lead_m); with
    #: 6 cm the seek's end came first once (measured, seed 1).
    put_down_below_m: float = 0.12
    #: ... until the vehicle STALLS: over stall_s of simulation time its estimate went down less than
    #: stall_descent_m while its setpoint stayed at least stall_gap_m further below it than at the start
    #: (following freely it goes down ~2 cm in that time; the estimate's vertical noise on RTK is a few
    #: mm, but the vehicle may also bob by +-1.5-2 cm with a 4-5 s period: measured, seed 0 -- a stall
    #: is only a candidate, the press below decides). Simulation-time windows, not ticks: the script's
    #: loop runs at 4-8 Hz of wall clock whatever the simulation's speed, so a count of ticks is a
    #: different time span on a quiet and on a loaded machine.
    stall_s: float = 1.5
    stall_descent_m: float = 0.005
    stall_gap_m: float = 0.01
    #: A stall is a seat only if the object holds the vehicle up: its setpoint at least seat_press_m
    #: below it for seat_s of simulation time, the estimate went down less than seat_sink_m (free, the
    #: autopilot brings its estimate onto the setpoint: 2-2.5 cm in that time, bobbing or not; the stalls
    #: in the air on a bobbing vehicle sank 0.8-2.4 cm in 2 s under a 1.5 cm press: measured); else it
    #: lowers on.
    #: (Not the arm reaching down as a probe: pushed up by the stiff arm, the vehicle's height estimate
    #: lagged the truth by 1-2 cm for 2-3 s, measured; the vehicle following its own setpoint is what
    #: the estimate tracks.)
    seat_press_m: float = 0.025
    seat_s: float = 2.5
    seat_sink_m: float = 0.01
    #: Level: the hand (the drives' reported angles) within this of the body's vertical before opening
    #: (rad; our margin: a sixth of the 31 deg at which the box would fall on its side).
    level_tol_rad: float = math.radians(5.0)
    #: Before opening, the vehicle settles this long (s of simulation time) with the press off; after
    #: opening, the arm raises the open hand this far (m, in the body frame: the hand tilts ~10 deg) above
    #: the object's top before the vehicle climbs (the box is 5 cm tall, the tips at most ~1 cm above
    #: its bottom once seated).
    release_settle_s: float = 1.5
    release_clear_m: float = 0.07
    #: Put-down attempts: stalls that are not seats before the mission gives up (each costs ~3 s of
    #: simulation time; the lowering goes on during the press).
    put_down_attempts: int = 8
    #: At the pick's touch the hover setpoint goes this far below the propped vehicle (m): the hand stays
    #: pressed on the pedestal (the stiff arm carries it) while the fingers close. After a touch the
    #: vehicle's height rang by +-2-3 cm with a ~4.5 s period (the arm's push before the touch kicks it;
    #: measured, seeds 0 and 6): with 1 cm of press it still rose 4 cm during the close and the fingers
    #: closed on the box's top 3 mm; with 3 cm the hand left the pedestal by 1.5-3 cm at the ringing's
    #: tops (the box then held by its top 3 cm). 4 cm: the controller's mean push (~1-2 N) on the hand.
    pick_press_m: float = 0.04
    #: The close waits (ArmTracker.move tips_within_m) while the tips are further than close_within_m
    #: from the object horizontally (the fingers' margin is +-41 mm: half of it), at most gate_max_s.
    close_within_m: float = 0.015
    gate_max_s: float = 8.0
    #: Grasp attempts at the pick (a miss: the gripper closed on nothing; then the search again).
    pick_attempts: int = 2
    #: After the lift by the arm, the UAV climbs this much before it flies (m): the object clears the
    #: pedestals' edges with room to swing.
    carry_climb_m: float = 0.3
    #: The carry: cruise speed (MPC_XY_CRUISE, m/s) while the object hangs in the hand: a moderate pace
    #: keeps the tilt (and so the swing of the arm) to a few degrees.
    carry_speed_m_s: float = 1.5
    #: The object is lifted off its pedestal by the arm this far before the UAV moves (m; within the
    #: arm's +-5 cm of vertical reach from a fixed hover, the grasp itself being ~1 cm above nominal) ...
    lift_height_m: float = 0.03
    #: ... and the hold counts as verified when the gripper stops within this of the object's thickness
    #: (fraction of the opening; the fingers squeeze a little into the pads' soft contact).
    hold_tolerance: float = 0.12
    #: The gripper runs on simulation time, the mission's holds on wall time: where the simulation
    #: runs slower than real time (a loaded machine: 0.45-0.5x measured with four sessions on 2 cores)
    #: the close's fixed hold ended while the fingers were still closing (read at 0.42-0.88, not the
    #: box's 0.18: "missed it"). Before judging, the hand is held on in steps of grip_settle_step_s
    #: until the opening moves less than grip_settle_moved between two reads, for at most grip_settle_s.
    grip_settle_s: float = 10.0
    grip_settle_step_s: float = 0.25
    grip_settle_moved: float = 0.005
    #: The nominal grasp pose (th1..th4): elbow bent 1.1 rad forward, the wrist bent back as much, so the fingers
    #: point straight down 0.36 m ahead of and 0.81 m below the vehicle's centre. At a fixed hover the
    #: tips go only ~+-5 cm up or down with the hand within ~12 deg of vertical (the arm has no
    #: redundancy in its plane: depth tilts the hand), so the vertical search by touch is done by the arm
    #: and the grasp itself from a hover corrected by what the touch found. The elbow keeps 0.24 rad
    #: from its limit and 0.4 rad from the branch near the straight (singular) arm.
    nominal_angles_rad: tuple[float, float, float, float] = (0.55, 0.0, -0.55, 0.0)
    #: The IK's accepted branch: the elbow bent at least this much (rad; th1, half the elbow angle)
    #: and the wrist bent backwards (th3 < 0). Near full extension a second solution (elbow straight,
    #: wrist unbent) exists; following it swings the hand through the object.
    min_elbow_rad: float = 0.15
    min_wrist_bend_rad: float = 0.2
    #: The IK's range of the wrist's bending direction th2 (rad; see grasp_arm()).
    wrist_direction_limit_rad: float = 0.15
    #: Weight of the sideways tip error in the IK (MountedArm.solve): the object is long that way.
    lateral_weight: float = 0.5
    #: The arm moves the tips towards the object only while the vehicle is this close (horizontally) to
    #: its hover point (m): beyond it the arm would run out of reach. Our choice.
    descend_within_m: float = 0.05
    #: Largest rate of any joint target (rad/s), applied to the wall time since the previous tick (at
    #: most max_tick_s of it). Per tick it was 0.03 rad, and the loop, paced by the CAN and TTL round
    #: trips on a loaded machine, ran at ~8 Hz rather than 20: 0.23 rad/s, too slow to follow the
    #: hover's wander, so the tips landed 4-6 cm off (measured, bench/grasp_decomposition.py).
    max_joint_rate_rad_s: float = 0.8
    max_tick_s: float = 0.15
    #: Rate of the arm compensation loop (wall clock, like the telemetry that feeds it).
    arm_rate_hz: float = 20.0

    #: With an RTK fix, GPS height is better than the barometer by an order of magnitude: PX4's usual RTK
    #: set-up is GPS as the height reference (EKF2_HGT_REF 1) with EKF2_GPS_P_NOISE lowered to the
    #: receiver's few cm (measured with the embedded EKF2: height error 0.4 cm mean / 2.3 cm max, against
    #: ~4 cm max on the baro reference, tests/test_ap_estimator_arm.py).
    rtk_gps_p_noise_m: float = 0.02
    rtk_settle_s: float = 3.0

    @property
    def nominal_rad(self) -> np.ndarray:
        """:attr:`nominal_angles_rad` as an array."""
        return np.array(self.nominal_angles_rad, dtype=float)

    def comfortable(self, th: np.ndarray) -> bool:
        """The IK's branch we accept: elbow bent by at least min_elbow_rad, wrist bent backwards by at
        least min_wrist_bend_rad (a straight wrist is singular: its bending direction th2 is then
        undefined and the IK swings it, measured 0.48 rad with the wrist at -0.1 rad)."""
        return bool(th[0] >= self.min_elbow_rad and th[2] <= -self.min_wrist_bend_rad)
