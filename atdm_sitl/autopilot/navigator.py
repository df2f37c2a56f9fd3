"""The navigator: turns the active mode (and the mission) into one position/velocity/yaw Setpoint per
step. Simulation time only; single-threaded (the commander owns it and serialises access).

What each mode flies (PX4 ``src/modules/navigator`` and ``flight_mode_manager`` behaviour,
simplified; the flight tasks are in :mod:`.flight_tasks`):

- Hold / Posctl: hold the position and heading captured on entry (or a DO_REPOSITION target).
- Takeoff: climb vertically at MPC_TKO_SPEED to the take-off altitude above home, then report
  :class:`TakeoffDone` (the commander switches to Hold, as PX4 does).
- Land: hold x/y, descend by velocity (MPC_Z_VEL_MAX_DN above MPC_LAND_ALT1 above home,
  MPC_LAND_SPEED below), ``landing`` flag set; the commander's landing detector ends it.
- RTL: climb to max(current altitude, RTL_RETURN_ALT above home), fly to home, land there.
- Mission: items in order (see :mod:`atdm_sitl.autopilot.mission`); a waypoint is reached when the
  estimate is within its acceptance radius (p2, or NAV_ACC_RAD) horizontally and NAV_MC_ALT_RAD
  vertically, then its hold time runs; each finished item emits :class:`ItemReached`. A
  NAV_RETURN_TO_LAUNCH item completes the mission and asks for RTL (PX4 >= 1.14 switches to RTL);
  a NAV_LAND item completes it on touchdown. Started on the ground, the mission first takes off
  to MIS_TAKEOFF_ALT.

Motion between points follows a straight segment with a trapezoidal speed profile (acceleration
MPC_ACC_HOR, :mod:`.trajectory`), so the position setpoint moves smoothly and carries the matching velocity
feed-forward: the controller never sees a step. Yaw moves at most MPC_YAWRAUTO_MAX; without an
explicit yaw a waypoint leg faces its direction of travel (PX4 MPC_YAW_MODE 0).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from atdm_sitl.autopilot import mission as ms
from atdm_sitl.autopilot.flight_tasks import (
    FlightTask,
    GotoTask,
    LandTask,
    ManualInput,
    PosctlTask,
    RtlTask,
    TakeoffTask,
)
from atdm_sitl.autopilot.geo import geo_to_ned
from atdm_sitl.autopilot.interfaces import EstimatorOutput, GeoOrigin, ParamReader, Setpoint
from atdm_sitl.autopilot.px4_modes import FlightMode
from atdm_sitl.autopilot.trajectory import PATH_ACCEL_M_S2, PathSegment, wrap_pi


@dataclass(frozen=True, slots=True)
class HomePosition:
    """Home in the local frame (about the estimator origin) and geodetically."""

    position_ned_m: np.ndarray
    lat_deg: float
    lon_deg: float
    alt_msl_m: float
    yaw_rad: float


class MissionState(enum.IntEnum):
    """MISSION_CURRENT.mission_state (MAVLink MISSION_STATE)."""

    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


@dataclass(frozen=True, slots=True)
class MissionProgress:
    seq: int
    total: int
    state: MissionState


# ---- events the navigator reports to the commander ---------------------------------------------


@dataclass(frozen=True, slots=True)
class TakeoffDone:
    pass


@dataclass(frozen=True, slots=True)
class ItemReached:
    seq: int


@dataclass(frozen=True, slots=True)
class MissionFinished:
    """The mission completed; ``then_rtl`` if it ended in a NAV_RETURN_TO_LAUNCH item."""

    then_rtl: bool


NavEvent = TakeoffDone | ItemReached | MissionFinished


@dataclass(frozen=True, slots=True)
class NavStep:
    setpoint: Setpoint
    events: tuple[NavEvent, ...] = ()


class Navigator:
    """One per vehicle; driven by the commander (see the module docstring)."""

    def __init__(self, params: ParamReader) -> None:
        self.params = params
        self._items: tuple[ms.NavItem, ...] = ()
        self._mission_seq = 0
        self._mission_state = MissionState.NO_MISSION
        self._cruise_override: float | None = None
        self._mode: FlightMode | None = None
        self._task: FlightTask | None = None
        self._yaw_sp = math.nan
        self._last_time_us: int | None = None
        self._last_pos_sp: np.ndarray | None = None
        self.manual: ManualInput | None = None

    # ---- mission ---------------------------------------------------------------------------------
    def set_mission(self, plan: ms.MissionPlan) -> None:
        self._items = tuple(ms.nav_item(i) for i in plan.items)
        self._mission_seq = 0
        self._mission_state = MissionState.NOT_STARTED if self._items else MissionState.NO_MISSION
        self._cruise_override = None
        if self._mode is FlightMode.MISSION:
            self._task = None  # re-plan from the new item 0 on the next step

    @property
    def has_mission(self) -> bool:
        return bool(self._items)

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self._items):
            return False
        self._mission_seq = seq
        if self._mission_state is MissionState.COMPLETE:
            self._mission_state = MissionState.NOT_STARTED
        if self._mode is FlightMode.MISSION:
            self._task = None
        return True

    def mission_progress(self, mode: FlightMode) -> MissionProgress:
        total = len(self._items)
        state = self._mission_state
        if state is MissionState.ACTIVE and mode is not FlightMode.MISSION:
            state = MissionState.PAUSED
        seq = min(self._mission_seq, max(0, total - 1))
        return MissionProgress(seq, total, state)

    def set_cruise_speed(self, speed_m_s: float) -> None:
        """DO_CHANGE_SPEED: <= 0 or NaN returns to MPC_XY_CRUISE."""
        ok = math.isfinite(speed_m_s) and speed_m_s > 0
        self._cruise_override = min(speed_m_s, self.params.get("MPC_XY_VEL_MAX")) if ok else None

    # ---- modes -----------------------------------------------------------------------------------
    def enter(
        self,
        mode: FlightMode,
        est: EstimatorOutput,
        home: HomePosition | None,
        *,
        on_ground: bool,
        target_ned_m: np.ndarray | None = None,
        yaw_rad: float = math.nan,
        takeoff_alt_rel_m: float | None = None,
    ) -> None:
        """Start ``mode`` from the current estimate. ``target_ned_m`` is a Hold/reposition target;
        ``takeoff_alt_rel_m`` the take-off altitude above home (default MIS_TAKEOFF_ALT)."""
        self._mode = mode
        if not math.isfinite(self._yaw_sp):
            self._yaw_sp = est.yaw_rad
        pos = np.asarray(est.position_ned_m, dtype=float)
        if mode is FlightMode.POSCTL:
            self._task = PosctlTask(self, pos.copy(), self._yaw_sp)
        elif mode in (FlightMode.HOLD, FlightMode.OFFBOARD):
            target = pos.copy() if target_ned_m is None else np.asarray(target_ned_m, dtype=float).copy()
            target = np.where(np.isfinite(target), target, pos)
            self._task = GotoTask(self, target, yaw_rad, hold_forever=True)
        elif mode is FlightMode.TAKEOFF:
            alt = self.params.get("MIS_TAKEOFF_ALT") if takeoff_alt_rel_m is None else takeoff_alt_rel_m
            self._task = TakeoffTask(self, pos, self._home_z(home, pos) - alt)
        elif mode is FlightMode.LAND:
            self._task = LandTask(self, pos[:2].copy())
        elif mode is FlightMode.RTL:
            self._task = RtlTask(self, home)
        elif mode is FlightMode.MISSION:
            self._task = None
            if self._mission_state is MissionState.COMPLETE:
                self._mission_seq = 0
            if self._items:
                self._mission_state = MissionState.ACTIVE
            if on_ground:
                self._task = TakeoffTask(
                    self, pos, self._home_z(home, pos) - self.params.get("MIS_TAKEOFF_ALT"), implicit=True
                )

    def restart_clock(self) -> None:
        self._last_time_us = None
        self._last_pos_sp = None
        self._task = None
        self._mode = None
        self._yaw_sp = math.nan
        if self._mission_state in (MissionState.ACTIVE, MissionState.COMPLETE):
            self._mission_state = MissionState.NOT_STARTED
            self._mission_seq = 0

    def on_landed(self) -> tuple[NavEvent, ...]:
        """The commander detected touchdown: a mission ending in NAV_LAND completes now."""
        if (
            self._mode is FlightMode.MISSION
            and isinstance(self._task, LandTask)
            and self._mission_state is MissionState.ACTIVE
        ):
            seq = self._mission_seq
            self._mission_state = MissionState.COMPLETE
            self._mission_seq = len(self._items)
            return (ItemReached(seq), MissionFinished(then_rtl=False))
        return ()

    def step(self, est: EstimatorOutput, home: HomePosition | None, *, idle: bool) -> NavStep:
        """The setpoint for this step. ``idle``: armed on the ground, waiting (motors at idle)."""
        dt = 0.0 if self._last_time_us is None else max(0.0, (est.time_us - self._last_time_us) * 1e-6)
        self._last_time_us = est.time_us
        self.step_home = home
        if not math.isfinite(self._yaw_sp):
            self._yaw_sp = est.yaw_rad
        if idle:
            self._yaw_sp = est.yaw_rad
            self._last_pos_sp = None
            return NavStep(Setpoint(est.time_us, yaw_rad=self._yaw_sp, idle_on_ground=True))
        events: list[NavEvent] = []
        if self._mode is FlightMode.MISSION and self._task is None:
            self._task = self._next_mission_task(est, home, events)
        if self._task is None:
            # Nothing to fly (an empty or finished mission): hold where we are.
            self._task = GotoTask(self, np.asarray(est.position_ned_m, dtype=float).copy(), math.nan, hold_forever=True)
        pos_sp, vel_sp, yaw_target, landing, done = self._task.step(est, dt)
        if done:
            events.extend(self._task_done(est, home))
        self._yaw_sp = self._rate_limited_yaw(yaw_target, dt)
        self._last_pos_sp = pos_sp
        return NavStep(Setpoint(est.time_us, pos_sp, vel_sp, self._yaw_sp, landing=landing), tuple(events))

    # ---- internals -------------------------------------------------------------------------------
    def _rate_limited_yaw(self, target: float, dt: float) -> float:
        if not math.isfinite(target):
            return self._yaw_sp
        max_step = math.radians(self.params.get("MPC_YAWRAUTO_MAX")) * dt
        err = wrap_pi(target - self._yaw_sp)
        return wrap_pi(self._yaw_sp + max(-max_step, min(max_step, err)))

    @staticmethod
    def _home_z(home: HomePosition | None, pos: np.ndarray) -> float:
        return float(home.position_ned_m[2]) if home is not None else float(pos[2])

    def cruise_m_s(self) -> float:
        return self._cruise_override if self._cruise_override is not None else self.params.get("MPC_XY_CRUISE")

    def start_point(self, pos: np.ndarray) -> np.ndarray:
        """Where a new segment starts: the last position setpoint if it is valid and close to the
        estimate (no setpoint jump between tasks), else the estimate itself."""
        last = self._last_pos_sp
        if last is not None and np.all(np.isfinite(last)) and float(np.linalg.norm(last - pos)) < 3.0:
            return last.copy()
        return np.asarray(pos, dtype=float).copy()

    def segment(self, start: np.ndarray, end: np.ndarray, *, vertical_speed_up: float | None = None) -> PathSegment:
        up = self.params.get("MPC_Z_VEL_MAX_UP") if vertical_speed_up is None else vertical_speed_up
        return PathSegment(start, end, self.cruise_m_s(), up, self.params.get("MPC_Z_VEL_MAX_DN"), PATH_ACCEL_M_S2)

    def _task_done(self, est: EstimatorOutput, home: HomePosition | None) -> list[NavEvent]:
        task = self._task
        if isinstance(task, TakeoffTask):
            if task.implicit and self._mode is FlightMode.MISSION:
                self._task = None  # go on with the mission items
            else:
                self._task = GotoTask(self, task.end_position(), math.nan, hold_forever=True)
            return [TakeoffDone()]
        if self._mode is FlightMode.MISSION and self._mission_state is MissionState.ACTIVE:
            seq = self._mission_seq
            self._mission_seq += 1
            self._task = None
            events: list[NavEvent] = [ItemReached(seq)]
            item = self._items[seq] if seq < len(self._items) else None
            if isinstance(item, ms.ReturnToLaunchItem) or self._mission_seq >= len(self._items):
                self._mission_state = MissionState.COMPLETE
                self._mission_seq = len(self._items)
                events.append(MissionFinished(then_rtl=isinstance(item, ms.ReturnToLaunchItem)))
                self._task = GotoTask(
                    self, np.asarray(est.position_ned_m, dtype=float).copy(), math.nan, hold_forever=True
                )
            return events
        return []

    def _next_mission_task(self, est: EstimatorOutput, home: HomePosition | None, events: list[NavEvent]):
        """The task for the current item; zero-duration items are consumed immediately."""
        while self._mission_state is MissionState.ACTIVE and self._mission_seq < len(self._items):
            item = self._items[self._mission_seq]
            pos = np.asarray(est.position_ned_m, dtype=float)
            if isinstance(item, ms.WaypointItem):
                target = self._local(item.target, est.origin, home, pos)
                radius = item.acceptance_radius_m if item.acceptance_radius_m > 0 else self.params.get("NAV_ACC_RAD")
                return GotoTask(self, target, math.radians(item.yaw_deg), hold_s=item.hold_s, acceptance_m=radius)
            if isinstance(item, ms.TakeoffItem):
                alt = item.target.alt_m if math.isfinite(item.target.alt_m) else self.params.get("MIS_TAKEOFF_ALT")
                z = (
                    self._home_z(home, pos) - alt
                    if item.target.alt_relative
                    else (-(alt - est.origin.alt_msl_m) if est.origin is not None else self._home_z(home, pos) - alt)
                )
                return GotoTask(
                    self,
                    np.array([pos[0], pos[1], min(z, pos[2])]),
                    math.radians(item.yaw_deg),
                    acceptance_m=self.params.get("NAV_ACC_RAD"),
                )
            if isinstance(item, ms.LandItem):
                xy = pos[:2].copy()
                if math.isfinite(item.target.lat_deg) and est.origin is not None:
                    xy = np.array(
                        geo_to_ned(est.origin.lat_deg, est.origin.lon_deg, item.target.lat_deg, item.target.lon_deg)
                    )
                return LandTask(self, xy)
            if isinstance(item, ms.DelayItem):
                return GotoTask(self, pos.copy(), math.nan, hold_s=item.delay_s, acceptance_m=math.inf)
            if isinstance(item, ms.ChangeSpeedItem):
                self.set_cruise_speed(item.speed_m_s)
            if isinstance(item, ms.ReturnToLaunchItem):
                # Reached as soon as it becomes current: the mission is done, the commander runs RTL.
                seq = self._mission_seq
                self._mission_state = MissionState.COMPLETE
                self._mission_seq = len(self._items)
                events.extend([ItemReached(seq), MissionFinished(then_rtl=True)])
                return None
            events.append(ItemReached(self._mission_seq))  # change speed / skipped items
            self._mission_seq += 1
        if self._mission_state is MissionState.ACTIVE:
            self._mission_state = MissionState.COMPLETE
            events.append(MissionFinished(then_rtl=False))
        return None

    @staticmethod
    def _local(
        target: ms.GlobalTarget, origin: GeoOrigin | None, home: HomePosition | None, pos: np.ndarray
    ) -> np.ndarray:
        if origin is None:
            return pos.copy()
        if math.isfinite(target.lat_deg):
            north, east = geo_to_ned(origin.lat_deg, origin.lon_deg, target.lat_deg, target.lon_deg)
        else:
            north, east = float(pos[0]), float(pos[1])
        if not math.isfinite(target.alt_m):
            down = float(pos[2])
        elif target.alt_relative:
            down = (float(home.position_ned_m[2]) if home is not None else 0.0) - target.alt_m
        else:
            down = -(target.alt_m - origin.alt_msl_m)
        return np.array([north, east, down])
