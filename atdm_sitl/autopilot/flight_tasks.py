"""The navigator's flight tasks: what each mode flies, one setpoint per step (PX4
``flight_mode_manager`` flight tasks, simplified). Each task's ``step`` returns (position_sp,
velocity_sp, yaw_target, landing, done); the navigator (:mod:`.navigator`) picks the task and rate-limits
the yaw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from atdm_sitl.autopilot.interfaces import EstimatorOutput
from atdm_sitl.autopilot.trajectory import PathSegment, wrap_pi

if TYPE_CHECKING:
    from atdm_sitl.autopilot.navigator import HomePosition, Navigator

#: Legs shorter than this keep the current heading instead of facing the travel direction (m).
MIN_LEG_FOR_YAW_M = 2.0


@dataclass(frozen=True, slots=True)
class ManualInput:
    """MANUAL_CONTROL sticks, normalised: ``x`` forward, ``y`` right, ``r`` yaw right in [-1, 1];
    ``z`` throttle in [0, 1] (0.5 = hold altitude), as MAVSDK's ManualControl plugin sends them."""

    x: float
    y: float
    z: float
    r: float


#: Stick deadband around centre (PX4 MAN_DEADZONE 0.1).
STICK_DEADBAND = 0.1
#: Posctl: throttle above this on the ground takes off (PX4 "MPC_TKO_RAMP" start at 65 % stick).
STICK_TAKEOFF = 0.65


class FlightTask:
    def step(self, est: EstimatorOutput, dt: float):  # pragma: no cover - interface
        raise NotImplementedError


class GotoTask(FlightTask):
    """Fly a straight segment to ``target``, be within ``acceptance_m``, hold ``hold_s``, done."""

    def __init__(
        self,
        nav: Navigator,
        target: np.ndarray,
        yaw_rad: float,
        *,
        hold_s: float = 0.0,
        acceptance_m: float = math.inf,
        hold_forever: bool = False,
    ) -> None:
        self.nav = nav
        self.target = np.asarray(target, dtype=float)
        self.yaw = yaw_rad
        self.hold_s = hold_s
        self.acceptance_m = acceptance_m
        self.hold_forever = hold_forever
        self.segment: PathSegment | None = None
        self.held_s = 0.0
        self.reached = False

    def step(self, est, dt):
        pos = np.asarray(est.position_ned_m, dtype=float)
        if self.segment is None:
            # Start from the current setpoint-free estimate; face the leg if no yaw was given.
            self.segment = self.nav.segment(self.nav.start_point(pos), self.target)
            leg = self.target[:2] - pos[:2]
            if not math.isfinite(self.yaw) and float(np.hypot(*leg)) >= MIN_LEG_FOR_YAW_M and not self.hold_forever:
                self.yaw = math.atan2(leg[1], leg[0])
        pos_sp, vel_sp = self.segment.step(dt)
        done = False
        if not self.hold_forever and self.segment.done:
            if not self.reached:
                err = self.target - pos
                self.reached = (
                    float(np.hypot(err[0], err[1])) <= self.acceptance_m
                    and abs(float(err[2])) <= self.nav.params.get("NAV_MC_ALT_RAD")
                ) or not math.isfinite(self.acceptance_m)
            if self.reached:
                self.held_s += dt
                done = self.held_s >= self.hold_s
        return pos_sp, vel_sp, self.yaw, False, done


class TakeoffTask(FlightTask):
    """Vertical climb at MPC_TKO_SPEED from ``start`` to local altitude ``target_z``."""

    def __init__(self, nav: Navigator, start: np.ndarray, target_z: float, *, implicit: bool = False) -> None:
        self.nav = nav
        self.implicit = implicit
        start = np.asarray(start, dtype=float)
        self.end = np.array([start[0], start[1], min(target_z, start[2])])
        self.segment = nav.segment(start, self.end, vertical_speed_up=nav.params.get("MPC_TKO_SPEED"))

    def end_position(self) -> np.ndarray:
        return self.end.copy()

    def step(self, est, dt):
        pos_sp, vel_sp = self.segment.step(dt)
        err_z = abs(float(est.position_ned_m[2]) - self.end[2])
        done = self.segment.done and err_z <= self.nav.params.get("NAV_MC_ALT_RAD")
        return pos_sp, vel_sp, math.nan, False, done


class LandTask(FlightTask):
    """Hold x/y (if the position is valid), descend by velocity; never done by itself."""

    def __init__(self, nav: Navigator, xy: np.ndarray) -> None:
        self.nav = nav
        self.xy = np.asarray(xy, dtype=float)
        self.approach: PathSegment | None = None

    def step(self, est, dt):
        pos = np.asarray(est.position_ned_m, dtype=float)
        home = self.nav.step_home
        alt_above_home = (float(home.position_ned_m[2]) if home is not None else 0.0) - float(pos[2])
        p = self.nav.params
        speed = p.get("MPC_LAND_SPEED") if alt_above_home < p.get("MPC_LAND_ALT1") else p.get("MPC_Z_VEL_MAX_DN")
        if not est.health.local_position_ok:
            # Failsafe landing without a position: level, no horizontal drift command, descend.
            return np.full(3, np.nan), np.array([0.0, 0.0, speed]), math.nan, True, False
        if float(np.hypot(*(self.xy - pos[:2]))) > p.get("NAV_ACC_RAD") and self.approach is None:
            # Land somewhere else (NAV_LAND with a position): first fly there at this altitude.
            start = self.nav.start_point(pos)
            self.approach = self.nav.segment(start, np.array([self.xy[0], self.xy[1], start[2]]))
        if self.approach is not None and not self.approach.done:
            pos_sp, vel_sp = self.approach.step(dt)
            return pos_sp, vel_sp, math.nan, False, False
        return np.array([self.xy[0], self.xy[1], np.nan]), np.array([0.0, 0.0, speed]), math.nan, True, False


class RtlTask(FlightTask):
    """Climb to the return altitude, fly home, land (PX4 RTL without the loiter delays)."""

    def __init__(self, nav: Navigator, home: HomePosition | None) -> None:
        self.nav = nav
        self.home = home
        self.phase = "climb"
        self.segment: PathSegment | None = None
        self.land: LandTask | None = None

    def step(self, est, dt):
        pos = np.asarray(est.position_ned_m, dtype=float)
        home_pos = self.home.position_ned_m if self.home is not None else pos
        if self.phase == "climb" and self.segment is None:
            z = min(float(pos[2]), float(home_pos[2]) - self.nav.params.get("RTL_RETURN_ALT"))
            start = self.nav.start_point(pos)
            self.segment = self.nav.segment(start, np.array([start[0], start[1], z]))
        assert self.segment is not None  # the climb's segment exists from the first step on
        if self.phase == "climb" and self.segment.done:
            self.phase = "return"
            start = self.segment.end
            self.segment = self.nav.segment(start, np.array([home_pos[0], home_pos[1], start[2]]))
        if self.phase == "return" and self.segment.done:
            self.phase = "land"
            self.land = LandTask(self.nav, np.asarray(home_pos[:2], dtype=float))
        if self.phase == "land":
            assert self.land is not None  # made on entering the phase
            return self.land.step(est, dt)
        pos_sp, vel_sp = self.segment.step(dt)
        yaw = math.nan
        if self.phase == "return":
            leg = self.segment.end[:2] - self.segment.start[:2]
            if float(np.hypot(*leg)) >= MIN_LEG_FOR_YAW_M:
                yaw = math.atan2(leg[1], leg[0])
        return pos_sp, vel_sp, yaw, False, False


def _deadband(v: float) -> float:
    """Stick value with the centre deadband removed and rescaled to [-1, 1]."""
    if abs(v) <= STICK_DEADBAND:
        return 0.0
    return math.copysign((abs(v) - STICK_DEADBAND) / (1.0 - STICK_DEADBAND), v)


class PosctlTask(FlightTask):
    """Position control with sticks (PX4 Posctl): sticks command body-frame velocity, climb rate and
    yaw; centred sticks hold position, altitude and heading. No sticks (no MANUAL_CONTROL) = hold."""

    def __init__(self, nav: Navigator, hold: np.ndarray, yaw: float) -> None:
        self.nav = nav
        self.hold = np.asarray(hold, dtype=float)
        self.yaw = yaw

    def step(self, est, dt):
        p = self.nav.params
        pos = np.asarray(est.position_ned_m, dtype=float)
        sticks = self.nav.manual or ManualInput(0.0, 0.0, 0.5, 0.0)
        fwd, right = _deadband(sticks.x), _deadband(sticks.y)
        climb = _deadband(2.0 * sticks.z - 1.0)
        yaw_rate = _deadband(sticks.r) * math.radians(p.get("MPC_YAWRAUTO_MAX"))
        if not math.isfinite(self.yaw):
            self.yaw = est.yaw_rad
        self.yaw = wrap_pi(self.yaw + yaw_rate * dt)
        pos_sp = self.hold.copy()
        vel_sp = np.zeros(3)
        if fwd or right:
            c, s = math.cos(est.yaw_rad), math.sin(est.yaw_rad)
            v = p.get("MPC_VEL_MANUAL")
            vel_sp[0], vel_sp[1] = v * (c * fwd - s * right), v * (s * fwd + c * right)
            pos_sp[:2] = np.nan
            self.hold[:2] = pos[:2]
        if climb:
            vel_sp[2] = -climb * (p.get("MPC_Z_VEL_MAX_UP") if climb > 0 else p.get("MPC_Z_VEL_MAX_DN"))
            pos_sp[2] = np.nan
            self.hold[2] = pos[2]
        home = self.nav.step_home
        near_ground = home is not None and float(home.position_ned_m[2]) - float(pos[2]) < 1.0
        landing = climb < 0 and near_ground
        return pos_sp, vel_sp, self.yaw, landing, False
