"""The commander: arming, flight modes, landed state, landing detection, auto-disarm, failsafes and
the handling of MAVLink commands that change what the vehicle does.

Threads: the flight core calls :meth:`Commander.step` once per sensor frame (SIMULATION time, the
estimator's ``time_us``), which runs the commander and navigator on PX4's schedule and in between
returns the setpoint it holds (see :meth:`Commander.step`); the ground link calls :meth:`Commander.handle_command`,
:meth:`load_mission` etc. from its own thread (wall clock) and must get an answer at once even
while the simulation stalls. Every public method therefore takes one lock, held only for a short
computation, and decisions use the state of the latest step. The ground link reads
:meth:`status` (a frozen :class:`VehicleStatus` snapshot) and drains :meth:`drain_events`
(STATUSTEXTs and MISSION_ITEM_REACHED to send).

Behaviour follows PX4's commander where MAVSDK can observe it (``src/modules/commander``):
- Arming (:mod:`.arming`): refused with MAV_RESULT_TEMPORARILY_REJECTED and a STATUSTEXT with the
  reason ("Arming denied: ...") unless the pre-arm checks pass. Arming an armed vehicle is ACCEPTED
  (MAVSDK retries commands). Arming in Land/RTL switches to Hold first.
- Disarm is allowed on the ground; in the air only with param2 = 21196 (force), else DENIED.
- Auto-disarm COM_DISARM_LAND s after touchdown and COM_DISARM_PRFLT s after arming without
  taking off.
- Landed state: ON_GROUND -> TAKEOFF (take-off started) -> IN_AIR (take-off altitude reached) ->
  LANDING (Land / RTL descent) -> ON_GROUND (touchdown, :mod:`.land_detector`).
- Failsafe: local position or attitude invalid for COM_POS_FS_DELAY while in the air -> Land.
- Home: set at the first converged estimate on the ground and again at every arming.
"""

from __future__ import annotations

import math
import threading
from collections import deque

import numpy as np

from atdm_sitl.autopilot import commands as mav
from atdm_sitl.autopilot import mission as ms
from atdm_sitl.autopilot import navigator as nv
from atdm_sitl.autopilot.arming import arming_check
from atdm_sitl.autopilot.commands import (
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_TEMPORARILY_REJECTED,
    RESULT_UNSUPPORTED,
    SEVERITY_CRITICAL,
    SEVERITY_INFO,
    CommanderEvent,
    CommandRequest,
    CommandResult,
    LandedState,
    MissionItemReached,
    StatusText,
    VehicleStatus,
)
from atdm_sitl.autopilot.flight_tasks import STICK_TAKEOFF, ManualInput
from atdm_sitl.autopilot.geo import ned_to_geo
from atdm_sitl.autopilot.interfaces import AUX_COUNT, EstimatorOutput, ParamReader, Setpoint
from atdm_sitl.autopilot.land_detector import LandDetector
from atdm_sitl.autopilot.px4_modes import FlightMode, UnsupportedModeError, decode_do_set_mode

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (dis)arming (MAVSDK ActionImpl::kill / disarm).
FORCE_MAGIC = 21196.0
#: Offboard and Posctl have no take-off phase of their own: above this height over home the vehicle
#: counts as in the air (m).
OFFBOARD_IN_AIR_ALT_M = 1.0
#: Events kept for the ground link (older ones are dropped if nobody drains).
MAX_EVENTS = 64
#: PX4 Commander.hpp COMMANDER_MONITORING_INTERVAL (10 ms): the commander's checks run at least this
#: often (us of simulation time) when no local-position update comes (before the filter aligns).
MONITORING_INTERVAL_US = 10_000


class Commander:
    """See the module docstring. ``params`` must hold :data:`params.NAVIGATION_PARAMS`."""

    def __init__(self, params: ParamReader) -> None:
        self._params = params
        self._lock = threading.Lock()
        self._nav = nv.Navigator(params)
        self._armed = False
        self._mode = FlightMode.HOLD
        self._landed = LandedState.ON_GROUND
        self._est: EstimatorOutput | None = None
        self._home: nv.HomePosition | None = None
        self._events: deque[CommanderEvent] = deque(maxlen=MAX_EVENTS)
        self._aux = [0.0] * AUX_COUNT
        self._time_us = 0
        self._armed_at_us = 0
        self._landed_since_us: int | None = None
        self._estimate_bad_since_us: int | None = None
        self._land = LandDetector(params)
        self._failsafe_active = False
        self._pending_mode: tuple[FlightMode, dict] | None = None
        self._offboard_target: tuple[np.ndarray, np.ndarray, float] | None = None
        self._setpoint: Setpoint | None = None
        self._last_run_us: int | None = None

    # ================================================================= flight core side (sim time)
    def step(self, est: EstimatorOutput) -> Setpoint:
        """One frame on the estimator's clock; returns the setpoint for the controller.

        The checks, mode logic and navigator run on the frames with a local-position update
        (``est.local_position_updated``, the filter rate, 125 Hz) and otherwise at least every
        :data:`MONITORING_INTERVAL_US`; on the frames between, the setpoint of the last run is
        returned as it is. That is PX4's schedule or faster: its commander checks every 10 ms, its
        flight tasks (the setpoint trajectory, FlightModeManager) run on vehicle_local_position
        updates limited to 16-20 ms, its navigator slower; mc_pos_control holds the setpoint between
        them, as our controller reads position setpoints only on local-position updates (the frames
        between use the held yaw and flags). A MAVLink command is acted on at the next run (within
        8 ms of simulation time); arming and disarming themselves take effect at once (``armed``).
        """
        last = self._last_run_us
        if (
            last is not None
            and self._setpoint is not None
            and not est.local_position_updated
            and 0 <= est.time_us - last < MONITORING_INTERVAL_US
        ):
            return self._setpoint
        with self._lock:
            self._last_run_us = est.time_us
            self._est = est
            self._time_us = est.time_us
            self._land.update_rest(est)
            if self._home is None and est.converged and est.origin is not None and not self._armed:
                self._set_home(est)
            if self._pending_mode is not None:
                mode, kwargs = self._pending_mode
                self._pending_mode = None
                self._enter(mode, **kwargs)
            self._failsafe_check(est)
            self._manual_takeoff()
            if (
                self._mode in (FlightMode.OFFBOARD, FlightMode.POSCTL)
                and self._landed is LandedState.TAKEOFF
                and self._home is not None
                and float(self._home.position_ned_m[2] - est.position_ned_m[2]) > OFFBOARD_IN_AIR_ALT_M
            ):
                self._landed = LandedState.IN_AIR
            idle = not self._armed or self._landed is LandedState.ON_GROUND
            if self._mode is FlightMode.OFFBOARD and self._offboard_target is not None and not idle:
                setpoint = self._offboard_setpoint(est)
                events: tuple = ()
            else:
                nav_step = self._nav.step(est, self._home, idle=idle)
                setpoint, events = nav_step.setpoint, nav_step.events
            for event in events:
                self._on_nav_event(event)
            self._landing_detector(est, setpoint)
            self._auto_disarm()
            self._setpoint = setpoint
            return setpoint

    @property
    def armed(self) -> bool:
        """Lock-free read of one bool (atomic in CPython): the flight core asks every step."""
        return self._armed

    @property
    def aux(self) -> tuple[float, ...]:
        """The DO_SET_ACTUATOR channels (a copy; read without the lock like ``armed``)."""
        return tuple(self._aux)

    def restart_clock(self) -> None:
        """The simulator restarted its clock (a new plant): like a reboot of the flight core's
        timing — disarm, on the ground, all sim-time timers cleared. Mission and params stay."""
        with self._lock:
            if self._armed:
                self._disarm("Disarmed: simulator clock restarted")
            self._landed = LandedState.ON_GROUND
            self._est = None
            self._home = None
            self._time_us = 0
            self._estimate_bad_since_us = None
            self._land.reset()
            self._pending_mode = None
            self._mode = FlightMode.HOLD
            self._last_run_us = None
            self._setpoint = None
            self._nav.restart_clock()

    # ================================================================= ground link side (wall clock)
    def status(self) -> VehicleStatus:
        with self._lock:
            ready, reason = arming_check(self._est, self._home, self._land.at_rest_since_us, self._params)
            return VehicleStatus(
                self._time_us,
                self._armed,
                self._mode,
                self._landed,
                self._est,
                self._home,
                self._nav.mission_progress(self._mode),
                ready,
                reason,
                tuple(self._aux),
                self._setpoint,
            )

    def drain_events(self) -> list[CommanderEvent]:
        with self._lock:
            out = list(self._events)
            self._events.clear()
            return out

    def load_mission(self, plan: ms.MissionPlan) -> None:
        with self._lock:
            self._nav.set_mission(plan)

    def set_mission_current(self, seq: int) -> bool:
        with self._lock:
            return self._nav.set_mission_current(seq)

    def set_offboard_target(
        self, position_ned_m: np.ndarray, velocity_ned_m_s: np.ndarray, yaw_rad: float, *, body_velocity: bool = False
    ) -> None:
        """SET_POSITION_TARGET_LOCAL_NED content (NaN = not controlled); needed before Offboard.

        ``body_velocity``: the velocity is in MAV_FRAME_BODY_NED (MAVSDK ``set_velocity_body``):
        forward/right/down about the current heading; it is turned into NED with the latest yaw.
        """
        with self._lock:
            vel = np.asarray(velocity_ned_m_s, dtype=float).copy()
            if body_velocity and self._est is not None:
                c, s = math.cos(self._est.yaw_rad), math.sin(self._est.yaw_rad)
                vel[0], vel[1] = c * vel[0] - s * vel[1], s * vel[0] + c * vel[1]
            self._offboard_target = (np.asarray(position_ned_m, dtype=float).copy(), vel, float(yaw_rad))

    def set_manual_input(self, sticks: ManualInput | None) -> None:
        """MANUAL_CONTROL from the ground link (None when it went stale: sticks centred)."""
        with self._lock:
            self._nav.manual = sticks

    def handle_command(self, cmd: CommandRequest) -> CommandResult:
        """Decide at once; idempotent (the same command twice leaves the same state)."""
        with self._lock:
            handler = _HANDLERS.get(cmd.command)
            if handler is None:
                return CommandResult(RESULT_UNSUPPORTED)
            return handler(self, cmd)

    # ================================================================= command handlers
    def _cmd_arm_disarm(self, cmd: CommandRequest) -> CommandResult:
        force = cmd.param2 == FORCE_MAGIC
        if cmd.param1 >= 0.5:
            if self._armed:
                return CommandResult(RESULT_ACCEPTED)
            ready, reason = arming_check(self._est, self._home, self._land.at_rest_since_us, self._params)
            if not ready and not force:
                return CommandResult(RESULT_TEMPORARILY_REJECTED, f"Arming denied: {reason}", SEVERITY_CRITICAL)
            if self._landed is not LandedState.ON_GROUND:
                return CommandResult(RESULT_DENIED, "Arming denied: not landed", SEVERITY_CRITICAL)
            self._arm()
            return CommandResult(RESULT_ACCEPTED)
        if not self._armed:
            return CommandResult(RESULT_ACCEPTED)
        if self._landed is not LandedState.ON_GROUND and not force:
            return CommandResult(RESULT_DENIED, "Disarming denied: not landed", SEVERITY_CRITICAL)
        self._disarm("Disarmed by command")
        return CommandResult(RESULT_ACCEPTED)

    def _cmd_takeoff(self, cmd: CommandRequest) -> CommandResult:
        if not self._armed:
            return CommandResult(RESULT_TEMPORARILY_REJECTED, "Takeoff denied: disarmed", SEVERITY_CRITICAL)
        if self._mode is FlightMode.TAKEOFF and self._landed in (LandedState.TAKEOFF, LandedState.ON_GROUND):
            return CommandResult(RESULT_ACCEPTED)  # a retry of the same take-off
        # param7 is the altitude AMSL (MAVLink MAV_CMD_NAV_TAKEOFF); NaN = MIS_TAKEOFF_ALT above home.
        alt_rel = None
        if math.isfinite(cmd.param7) and self._home is not None:
            alt_rel = max(0.5, cmd.param7 - self._home.alt_msl_m)
        self._request_mode(FlightMode.TAKEOFF, takeoff_alt_rel_m=alt_rel)
        return CommandResult(RESULT_ACCEPTED)

    def _cmd_land(self, cmd: CommandRequest) -> CommandResult:
        self._request_mode(FlightMode.LAND)
        return CommandResult(RESULT_ACCEPTED)

    def _cmd_rtl(self, cmd: CommandRequest) -> CommandResult:
        if self._home is None:
            return CommandResult(RESULT_TEMPORARILY_REJECTED, "RTL denied: no home position", SEVERITY_CRITICAL)
        self._request_mode(FlightMode.RTL)
        return CommandResult(RESULT_ACCEPTED)

    def _cmd_set_mode(self, cmd: CommandRequest) -> CommandResult:
        try:
            mode = decode_do_set_mode(cmd.param1, cmd.param2, cmd.param3)
        except UnsupportedModeError as exc:
            return CommandResult(RESULT_UNSUPPORTED, f"Mode change denied: {exc}")
        return self._change_mode(mode)

    def _change_mode(self, mode: FlightMode) -> CommandResult:
        if mode is self._mode and self._pending_mode is None:
            return CommandResult(RESULT_ACCEPTED)
        if mode is FlightMode.MISSION and not self._nav.has_mission:
            return CommandResult(RESULT_DENIED, "Mission denied: no valid mission", SEVERITY_CRITICAL)
        if mode is FlightMode.OFFBOARD and self._offboard_target is None:
            return CommandResult(
                RESULT_TEMPORARILY_REJECTED, "Offboard denied: no setpoint received", SEVERITY_CRITICAL
            )
        if mode is FlightMode.RTL and self._home is None:
            return CommandResult(RESULT_TEMPORARILY_REJECTED, "RTL denied: no home position", SEVERITY_CRITICAL)
        if (
            mode in (FlightMode.MISSION, FlightMode.TAKEOFF)
            and self._armed
            and (self._est is None or not self._est.converged)
        ):
            return CommandResult(
                RESULT_TEMPORARILY_REJECTED, "Mode change denied: no position estimate", SEVERITY_CRITICAL
            )
        self._request_mode(mode)
        return CommandResult(RESULT_ACCEPTED)

    def _cmd_mission_start(self, cmd: CommandRequest) -> CommandResult:
        if math.isfinite(cmd.param1) and cmd.param1 >= 0 and not self._nav.set_mission_current(int(cmd.param1)):
            return CommandResult(RESULT_DENIED, "Mission start denied: invalid item")
        return self._change_mode(FlightMode.MISSION)

    def _cmd_set_mission_current(self, cmd: CommandRequest) -> CommandResult:
        if not math.isfinite(cmd.param1) or not self._nav.set_mission_current(int(cmd.param1)):
            return CommandResult(RESULT_DENIED, "Set mission current denied: invalid item")
        return CommandResult(RESULT_ACCEPTED)

    def _cmd_change_speed(self, cmd: CommandRequest) -> CommandResult:
        self._nav.set_cruise_speed(cmd.param2)
        return CommandResult(RESULT_ACCEPTED)

    def _cmd_set_actuator(self, cmd: CommandRequest) -> CommandResult:
        values = mav.actuator_values(cmd, AUX_COUNT)
        if values is None:
            return CommandResult(RESULT_DENIED, "DO_SET_ACTUATOR: only index 0 exists")
        for i, v in values:
            self._aux[i] = v
        return CommandResult(RESULT_ACCEPTED)

    def _cmd_reposition(self, cmd: CommandRequest) -> CommandResult:
        est = self._est
        if est is None or est.origin is None or not est.converged:
            return CommandResult(RESULT_TEMPORARILY_REJECTED, "Reposition denied: no position estimate")
        if not self._armed or self._landed is LandedState.ON_GROUND:
            return CommandResult(RESULT_TEMPORARILY_REJECTED, "Reposition denied: not flying")
        target, yaw_rad = mav.reposition_target(cmd, est)
        if math.isfinite(cmd.param1) and cmd.param1 > 0:
            self._nav.set_cruise_speed(cmd.param1)
        self._request_mode(FlightMode.HOLD, target_ned_m=target, yaw_rad=yaw_rad, force_reenter=True)
        return CommandResult(RESULT_ACCEPTED)

    # ================================================================= internals (lock held)
    def _arm(self) -> None:
        self._armed = True
        self._armed_at_us = self._time_us
        self._landed = LandedState.ON_GROUND
        self._landed_since_us = None
        self._failsafe_active = False
        if self._est is not None and self._est.origin is not None:
            self._set_home(self._est)
        if self._mode in (FlightMode.LAND, FlightMode.RTL):
            self._request_mode(FlightMode.HOLD)
        elif self._mode in (FlightMode.MISSION, FlightMode.TAKEOFF, FlightMode.OFFBOARD):
            # PX4: arming in an auto mode that leaves the ground starts it (take-off first).
            self._request_mode(self._mode, force_reenter=True)
        self._events.append(StatusText(SEVERITY_INFO, "Armed"))

    def _disarm(self, why: str) -> None:
        self._armed = False
        self._landed = LandedState.ON_GROUND
        self._landed_since_us = None
        self._events.append(StatusText(SEVERITY_INFO, why))

    def _set_home(self, est: EstimatorOutput) -> None:
        pos = np.asarray(est.position_ned_m, dtype=float).copy()
        assert est.origin is not None  # home is set once the estimate has its origin
        lat, lon = ned_to_geo(est.origin.lat_deg, est.origin.lon_deg, float(pos[0]), float(pos[1]))
        self._home = nv.HomePosition(pos, lat, lon, est.origin.alt_msl_m - float(pos[2]), est.yaw_rad)

    def _request_mode(self, mode: FlightMode, force_reenter: bool = False, **kwargs) -> None:
        """Mode changes take effect at the next step (with the freshest estimate)."""
        if mode is self._mode and not force_reenter and not kwargs:
            return  # already in (or already switching to) this mode: a retry changes nothing
        self._pending_mode = (mode, kwargs)
        # Report the new mode at once: the ground station sees it in the next heartbeat.
        self._mode = mode

    def _enter(self, mode: FlightMode, **kwargs) -> None:
        est = self._est
        self._mode = mode
        if est is None:
            return
        on_ground = self._landed is LandedState.ON_GROUND
        if self._armed and on_ground and mode in (FlightMode.TAKEOFF, FlightMode.MISSION, FlightMode.OFFBOARD):
            self._landed = LandedState.TAKEOFF
        if self._armed and mode is FlightMode.LAND and not on_ground:
            self._landed = LandedState.LANDING
        self._nav.enter(mode, est, self._home, on_ground=on_ground and self._armed, **kwargs)

    def _on_nav_event(self, event: nv.NavEvent) -> None:
        if isinstance(event, nv.TakeoffDone):
            if self._landed is LandedState.TAKEOFF:
                self._landed = LandedState.IN_AIR
            if self._mode is FlightMode.TAKEOFF:
                self._mode = FlightMode.HOLD  # PX4: Takeoff ends in Hold (loiter)
                assert self._est is not None  # the navigator reports only while it steps on an estimate
                self._nav.enter(
                    FlightMode.HOLD,
                    self._est,
                    self._home,
                    on_ground=False,
                    target_ned_m=self._setpoint_position_or_none(),
                )
        elif isinstance(event, nv.ItemReached):
            self._events.append(MissionItemReached(event.seq))
        elif isinstance(event, nv.MissionFinished):
            self._events.append(StatusText(SEVERITY_INFO, "Mission finished"))
            if event.then_rtl:
                self._enter(FlightMode.RTL)

    def _setpoint_position_or_none(self) -> np.ndarray | None:
        sp = self._setpoint
        if sp is None or not np.all(np.isfinite(sp.position_ned_m)):
            return None
        return sp.position_ned_m

    def _offboard_setpoint(self, est: EstimatorOutput) -> Setpoint:
        assert self._offboard_target is not None  # offboard setpoints follow a target only
        pos, vel, yaw = self._offboard_target
        return Setpoint(est.time_us, pos.copy(), np.where(np.isfinite(vel), vel, np.nan), yaw)

    def _manual_takeoff(self) -> None:
        """Posctl on the ground: throttle above STICK_TAKEOFF takes off (PX4's manual take-off)."""
        sticks = self._nav.manual
        if (
            self._mode is FlightMode.POSCTL
            and self._armed
            and self._landed is LandedState.ON_GROUND
            and self._landed_since_us is None
            and sticks is not None
            and sticks.z > STICK_TAKEOFF
        ):
            self._landed = LandedState.TAKEOFF
            assert self._est is not None  # manual sticks are read on an estimate's tick
            self._nav.enter(FlightMode.POSCTL, self._est, self._home, on_ground=False)

    def _failsafe_check(self, est: EstimatorOutput) -> None:
        healthy = est.health.local_position_ok and est.health.attitude_ok
        if healthy:
            self._estimate_bad_since_us = None
            return
        if self._estimate_bad_since_us is None:
            self._estimate_bad_since_us = est.time_us
        flying = self._armed and self._landed is not LandedState.ON_GROUND
        lost_for_s = (est.time_us - self._estimate_bad_since_us) * 1e-6
        if flying and not self._failsafe_active and lost_for_s >= self._params.get("COM_POS_FS_DELAY"):
            self._failsafe_active = True
            self._events.append(StatusText(SEVERITY_CRITICAL, "Failsafe: position estimate lost, landing"))
            self._pending_mode = None
            self._enter(FlightMode.LAND)

    def _landing_detector(self, est: EstimatorOutput, setpoint: Setpoint) -> None:
        if (
            self._mode in (FlightMode.LAND, FlightMode.RTL, FlightMode.POSCTL)
            and setpoint.landing
            and self._landed in (LandedState.IN_AIR, LandedState.TAKEOFF)
        ):
            self._landed = LandedState.LANDING
        descending = self._armed and self._landed is not LandedState.ON_GROUND and setpoint.landing
        if self._land.touchdown(est, descending):
            self._landed = LandedState.ON_GROUND
            self._landed_since_us = est.time_us
            self._events.append(StatusText(SEVERITY_INFO, "Landing detected"))
            for event in self._nav.on_landed():
                self._on_nav_event(event)

    def _auto_disarm(self) -> None:
        if not self._armed:
            return
        if self._landed_since_us is not None:
            delay = self._params.get("COM_DISARM_LAND")
            if delay >= 0 and (self._time_us - self._landed_since_us) * 1e-6 >= delay:
                self._disarm("Disarmed after landing")
            return
        if self._landed is LandedState.ON_GROUND:
            delay = self._params.get("COM_DISARM_PRFLT")
            if delay >= 0 and (self._time_us - self._armed_at_us) * 1e-6 >= delay:
                self._disarm("Disarmed: no take-off after arming")


_HANDLERS = {
    mav.CMD_COMPONENT_ARM_DISARM: Commander._cmd_arm_disarm,
    mav.CMD_NAV_TAKEOFF: Commander._cmd_takeoff,
    mav.CMD_NAV_LAND: Commander._cmd_land,
    mav.CMD_NAV_RETURN_TO_LAUNCH: Commander._cmd_rtl,
    mav.CMD_DO_SET_MODE: Commander._cmd_set_mode,
    mav.CMD_MISSION_START: Commander._cmd_mission_start,
    mav.CMD_DO_SET_MISSION_CURRENT: Commander._cmd_set_mission_current,
    mav.CMD_DO_CHANGE_SPEED: Commander._cmd_change_speed,
    mav.CMD_DO_SET_ACTUATOR: Commander._cmd_set_actuator,
    mav.CMD_DO_REPOSITION: Commander._cmd_reposition,
}
