"""The embedded autopilot's flight log: what it estimated, commanded and said, as a PX4 ULog file.

One :class:`FlightLog` per app; :meth:`FlightLog.record` runs once per sensor frame after the HIL
reply (so the file never delays a reply) and writes each topic at its interval of SIMULATION time.
The intervals are PX4's default logger profile (``src/modules/logger/logged_topics.cpp``,
``add_default_topics``); the formats are :mod:`atdm_sitl.ulog.px4_messages`. Topics:

* estimator: ``vehicle_local_position``, ``vehicle_global_position`` (once the origin is set),
  ``vehicle_attitude``, ``vehicle_angular_velocity``, ``estimator_status`` (solution flags);
* sensors as the autopilot received them: ``sensor_combined``, ``vehicle_air_data``,
  ``vehicle_magnetometer``, ``vehicle_gps_position``;
* commander/navigator/controller: ``vehicle_local_position_setpoint``, and while armed
  ``vehicle_attitude_setpoint`` and ``vehicle_rates_setpoint``; ``actuator_motors`` (the motor
  commands sent), ``atdm_arm_status`` (the arm/gripper commands sent); ``vehicle_status``,
  ``vehicle_land_detected`` and ``home_position`` (the last two when they change);
* ``battery_status``: the battery simulator's readings (:mod:`.battery`);
* the arm as the simulator measures it, from its HIL arm telemetry when it sends one:
  ``arm_joints``, ``arm_tendons``, and in ``--can`` runs ``arm_drives`` and ``can_bus``
  (:mod:`.arm_log`; each array as it arrives);
* every parameter ('P', with 'Q' defaults for those that differ; a change in flight is logged when
  it happens), the STATUSTEXTs the ground link sends and the autopilot's log records ('L').

Timestamps are the HIL_SENSOR clock. When the simulator's clock goes back (a new plant) the log
continues where it was (the new clock plus an offset), so every topic's time keeps increasing.
The ground-link thread only appends to a deque; the flight core's thread does all the writing.
"""

from __future__ import annotations

import logging
import math
import os
import platform
from collections import deque
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version

from atdm_sitl.autopilot.arm_log import ArmTopics
from atdm_sitl.autopilot.battery import BatteryStatus
from atdm_sitl.autopilot.commands import LandedState
from atdm_sitl.autopilot.geo import ned_to_geo
from atdm_sitl.autopilot.interfaces import (
    ControlOutput,
    EstimatorHealth,
    EstimatorOutput,
    SensorFrame,
    Setpoint,
)
from atdm_sitl.autopilot.log_taps import CommanderTap, RecordTap
from atdm_sitl.autopilot.params import ParamStore
from atdm_sitl.autopilot.px4_modes import FlightMode
from atdm_sitl.mavlink.hil_messages import DebugFloatArray
from atdm_sitl.ulog import LogLevel, ULogWriter
from atdm_sitl.ulog import px4_messages as pm

log = logging.getLogger(__name__)

#: Logger intervals (us of simulation time), PX4 logged_topics.cpp defaults; sensor_combined has
#: none there (every sample is logged) and is written for every HIL_SENSOR (250 Hz) here.
INTERVAL_US = {
    "vehicle_local_position": 100_000,
    "vehicle_global_position": 200_000,
    "vehicle_attitude": 50_000,
    "vehicle_attitude_setpoint": 50_000,
    "vehicle_rates_setpoint": 20_000,
    "vehicle_local_position_setpoint": 100_000,
    "vehicle_angular_velocity": 20_000,
    "vehicle_air_data": 200_000,
    "vehicle_magnetometer": 200_000,
    "vehicle_gps_position": 100_000,
    "actuator_motors": 100_000,
    "vehicle_status": 500_000,  # PX4's commander publishes it at 2 Hz, and at once on arming
    "estimator_status": 200_000,
    "atdm_arm_status": 100_000,
    "battery_status": 200_000,
}
#: msg/VehicleStatus.msg NAVIGATION_STATE_* of our modes.
NAV_STATE = {
    FlightMode.POSCTL: 2,
    FlightMode.MISSION: 3,
    FlightMode.HOLD: 4,  # AUTO_LOITER
    FlightMode.RTL: 5,
    FlightMode.OFFBOARD: 14,
    FlightMode.TAKEOFF: 17,
    FlightMode.LAND: 18,
}
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2
HIL_STATE_ON = 1
VEHICLE_TYPE_ROTARY_WING = 1
MAV_TYPE_HEXAROTOR = 13  # what the ground link's HEARTBEAT says
MAV_COMP_ID_AUTOPILOT1 = 1
#: atdm_arm_status: HIL channels 6..10 = aux 0..4 (th1..th4, gripper).
ARM_CHANNELS = 5
#: estimator_status.solution_status_flags bits (EstimatorStatus.msg, = MAVLink ESTIMATOR_STATUS_FLAGS).
SOL_ATTITUDE, SOL_VEL_HORIZ, SOL_VEL_VERT, SOL_POS_HORIZ_REL = 1, 2, 4, 8
SOL_POS_HORIZ_ABS, SOL_POS_VERT_ABS, SOL_CONST_POS_MODE = 16, 32, 128
SOL_PRED_POS_HORIZ_REL, SOL_PRED_POS_HORIZ_ABS = 256, 512
#: After a simulator clock restart the log time resumes this much after its last value: one
#: HIL_SENSOR period (250 Hz).
RESTART_GAP_US = 4_000
#: The autopilot's own log records that go into the file (its Python loggers, INFO and up).
RECORD_LOGGER = "atdm_sitl.autopilot"


def _vertical_ok(h: EstimatorHealth) -> bool:
    """Height and vertical velocity are fused from the alignment on (baro until GPS is used)."""
    return h.local_position_ok or (h.attitude_ok and h.baro_ok)


def solution_status_flags(h: EstimatorHealth) -> int:
    """PX4's solution status bits from our health flags (before GPS the filter holds a constant
    position, EKF2's "no aiding" mode)."""
    flags = SOL_ATTITUDE if h.attitude_ok else 0
    if _vertical_ok(h):
        flags |= SOL_VEL_VERT | SOL_POS_VERT_ABS
    if h.local_position_ok:
        flags |= SOL_VEL_HORIZ | SOL_POS_HORIZ_REL | SOL_PRED_POS_HORIZ_REL
    elif h.attitude_ok:
        flags |= SOL_CONST_POS_MODE
    if h.global_position_ok:
        flags |= SOL_POS_HORIZ_ABS | SOL_PRED_POS_HORIZ_ABS
    return flags


def _typed(value: float, kind: str) -> int | float:
    return int(value) if kind == "int" else float(value)


class FlightLog:
    """The ULog file of one embedded autopilot (see the module docstring). Opens ``path`` now and
    writes the definitions section (formats, info, every parameter)."""

    def __init__(self, path: str | os.PathLike, params: ParamStore, *, instance: int = 0) -> None:
        self._params = params
        self._names = params.names()
        self._kinds = {n: params.spec(n).kind for n in self._names}
        self._param_values = {n: params.get(n) for n in self._names}
        self._param_version = params.version
        try:
            sw = version("atdm-sitl")
        except PackageNotFoundError:
            sw = "unknown"
        self._writer = ULogWriter(
            path,
            pm.AUTOPILOT_FORMATS,
            info={
                "sys_name": "ATDM-SITL",
                "ver_hw": "ATDM_SITL",
                "ver_sw": sw,
                "sys_toolchain": platform.python_implementation(),
                "sys_toolchain_ver": platform.python_version(),
                "time_ref_utc": 0,
            },
            parameters={n: _typed(v, self._kinds[n]) for n, v in self._param_values.items()},
            default_parameters={
                n: _typed(params.spec(n).default, self._kinds[n])
                for n, v in self._param_values.items()
                if v != params.spec(n).default
            },
        )
        w = self._writer
        self._enc = {fmt.name: w.subscribe(fmt.name) for fmt in pm.AUTOPILOT_FORMATS if fmt not in pm.ARM_FORMATS}
        self._arm = ArmTopics(w)  # subscribes the arm's topics when the simulator first sends them
        self._battery: BatteryStatus | None = None
        self._battery_due_us = 0
        self._sensor_combined = self._enc["sensor_combined"].encode
        # (interval, writer) of the periodic topics, their due times and the earliest of them.
        self._periodic = [
            (INTERVAL_US["vehicle_angular_velocity"], self._angular_velocity),
            (INTERVAL_US["vehicle_rates_setpoint"], self._rates_setpoint),
            (INTERVAL_US["vehicle_attitude"], self._attitude),
            (INTERVAL_US["vehicle_attitude_setpoint"], self._attitude_setpoint),
            (INTERVAL_US["vehicle_local_position"], self._local_position),
            (INTERVAL_US["vehicle_global_position"], self._global_position),
            (INTERVAL_US["vehicle_local_position_setpoint"], self._local_position_setpoint),
            (INTERVAL_US["actuator_motors"], self._actuator_motors),
            (INTERVAL_US["atdm_arm_status"], self._arm_status),
            (INTERVAL_US["estimator_status"], self._estimator_status),
            (INTERVAL_US["vehicle_status"], self._status),
        ]
        self._status_index = len(self._periodic) - 1
        self._due = [0] * len(self._periodic)
        self._next_due_us = 0
        self._due_sensor = dict.fromkeys(("vehicle_air_data", "vehicle_magnetometer", "vehicle_gps_position"), 0)
        self._controller = None
        self._full_thrust_n: float | None = None
        self._system_id = instance + 1
        #: The log time of the latest frame (us); other threads date their messages with it.
        self.now_us = 0
        self._offset_us = 0
        self._last_frame_us: int | None = None
        self._texts: deque[tuple[int, LogLevel, str]] = deque()
        self._origin = None
        self._origin_time_us = 0
        self._was_armed = False
        self._armed_time_us = 0
        self._mode = None
        self._mode_time_us = 0
        self._landed: bool | None = None
        self._home = None
        self._no_motor = [math.nan] * pm.ACTUATOR_MOTORS_CONTROLS
        self._record_tap = RecordTap(self.message)
        logging.getLogger(RECORD_LOGGER).addHandler(self._record_tap)
        self._closed = False

    # ---- other threads ---------------------------------------------------------------------------
    def message(self, level: LogLevel, text: str) -> None:
        """Queue a log string ('L') dated now (thread-safe; written by the next :meth:`record`)."""
        if not self._closed:
            self._texts.append((self.now_us, level, text))

    def tap(self, commander) -> CommanderTap:
        """The commander to hand to the ground link, so its STATUSTEXTs reach the log."""
        return CommanderTap(commander, self.message)

    # ---- the flight core's thread ----------------------------------------------------------------
    def record(
        self,
        frame: SensorFrame,
        est: EstimatorOutput,
        out: ControlOutput,
        setpoint: Setpoint | None,
        commander,
        controller,
        battery: BatteryStatus | None = None,
        arm: Sequence[DebugFloatArray] = (),
    ) -> None:
        """One frame: its sensor sample, the estimate, the command sent and the next setpoint, the
        battery's latest reading and the arm telemetry that came with the frame. Most frames write
        sensor_combined only; the periodic topics come due every 5th frame at most. A file that
        cannot be written (disk full) ends the log, not the flight."""
        if self._closed:
            return
        try:
            self._record(frame, est, out, setpoint, commander, controller)
            if battery is not None and battery is not self._battery and self.now_us >= self._battery_due_us:
                self._write_battery(battery)
            for array in arm:
                self._arm.write(array, self._offset_us)
        except OSError as exc:
            self._closed = True
            logging.getLogger(RECORD_LOGGER).removeHandler(self._record_tap)
            log.error("flight log stopped: %s", exc)
            try:
                self._writer.close()
            except OSError:
                pass

    def _record(self, frame, est, out, setpoint, commander, controller) -> None:
        t_frame = frame.time_us
        last = self._last_frame_us
        if last is not None and t_frame <= last:
            # A new simulator clock: the log continues one frame period after its last time.
            self._offset_us = self.now_us + RESTART_GAP_US - t_frame
            self._due = [0] * len(self._periodic)
            self._next_due_us = 0
            last = None
        now = t_frame + self._offset_us
        self.now_us = now
        self._last_frame_us = t_frame
        if self._texts:
            self._write_texts()
        if self._params.version != self._param_version:
            self._write_parameter_changes()
        dt_us = 0 if last is None else t_frame - last
        self._writer.write(
            self._sensor_combined(now, *frame.gyro_frd_rad_s.tolist(), dt_us, 0, *frame.accel_frd_m_s2.tolist(), dt_us)
        )
        if frame.baro_pressure_hpa is not None or frame.mag_frd_gauss is not None or frame.gps is not None:
            self._write_sensors(now, frame)
        armed = commander.armed
        if armed != self._was_armed:  # vehicle_status at once, as PX4's commander publishes it
            self._was_armed = armed
            self._armed_time_us = now if armed else 0
            self._due[self._status_index] = self._next_due_us = now
        if now < self._next_due_us:
            return
        due = self._due
        for i, (interval, write) in enumerate(self._periodic):
            if now >= due[i]:
                # Due again one interval later; a late or skipped sample is not caught up.
                nxt = due[i] + interval
                due[i] = nxt if nxt > now else now + interval
                write(now, est, out, setpoint, armed, commander, controller)
        self._next_due_us = min(due)

    def _write_sensors(self, now: int, frame: SensorFrame) -> None:
        """The baro, magnetometer and GPS samples this frame carries, each at its topic's interval."""
        w, enc, due = self._writer, self._enc, self._due_sensor
        if frame.baro_pressure_hpa is not None and now >= due["vehicle_air_data"]:
            due["vehicle_air_data"] = now + INTERVAL_US["vehicle_air_data"]
            w.write(
                enc["vehicle_air_data"].encode(
                    now, now, frame.baro_pressure_alt_m, frame.baro_pressure_hpa * 100.0, frame.baro_temperature_c
                )
            )
        if frame.mag_frd_gauss is not None and now >= due["vehicle_magnetometer"]:
            due["vehicle_magnetometer"] = now + INTERVAL_US["vehicle_magnetometer"]
            w.write(enc["vehicle_magnetometer"].encode(now, now, *frame.mag_frd_gauss.tolist()))
        gps = frame.gps
        if gps is not None and now >= due["vehicle_gps_position"]:
            due["vehicle_gps_position"] = now + INTERVAL_US["vehicle_gps_position"]
            vn, ve, vd = gps.velocity_ned_m_s.tolist()
            w.write(
                enc["vehicle_gps_position"].encode(
                    now,
                    gps.time_us + self._offset_us,
                    gps.lat_deg,
                    gps.lon_deg,
                    gps.alt_msl_m,
                    gps.eph_m,
                    gps.epv_m,
                    math.hypot(vn, ve),
                    vn,
                    ve,
                    vd,
                    math.atan2(ve, vn),
                    gps.fix_type,
                    True,  # HIL_GPS always carries the NED velocity
                    gps.satellites_visible,
                )
            )

    # Periodic topics: (now, est, out, setpoint, armed, commander, controller); a writer whose topic
    # does not apply now (disarmed, no origin yet) writes nothing.
    def _angular_velocity(self, now, est, out, setpoint, armed, commander, controller) -> None:
        self._writer.write(
            self._enc["vehicle_angular_velocity"].encode(now, now, *est.angular_velocity_frd_rad_s.tolist())
        )

    def _rates_setpoint(self, now, est, out, setpoint, armed, commander, controller) -> None:
        thrust = self._thrust(controller) if armed else None
        if thrust is not None:
            rates = controller.last_rate_setpoint.tolist()
            self._writer.write(self._enc["vehicle_rates_setpoint"].encode(now, *rates, 0.0, 0.0, -thrust))

    def _attitude(self, now, est, out, setpoint, armed, commander, controller) -> None:
        self._writer.write(self._enc["vehicle_attitude"].encode(now, now, *est.quat_ned_frd.tolist()))

    def _attitude_setpoint(self, now, est, out, setpoint, armed, commander, controller) -> None:
        thrust = self._thrust(controller) if armed else None
        if thrust is not None:
            q = controller.last_attitude_setpoint.tolist()
            self._writer.write(self._enc["vehicle_attitude_setpoint"].encode(now, *q, 0.0, 0.0, -thrust))

    def _thrust(self, controller) -> float | None:
        """The controller's collective thrust setpoint / full thrust, or None for a controller without
        the readouts (a test double)."""
        if controller is not self._controller:
            model = getattr(controller, "model", None)
            full = None if model is None else model.rotor_count * model.max_thrust_n
            self._controller, self._full_thrust_n = controller, full
        full = self._full_thrust_n
        return None if full is None else controller.last_thrust_n / full

    def _local_position(self, now, est, out, setpoint, armed, commander, controller) -> None:
        h = est.health
        origin = est.origin
        if origin is not self._origin:
            self._origin, self._origin_time_us = origin, now if origin is not None else 0
        ref = (origin.lat_deg, origin.lon_deg) if origin is not None else (math.nan, math.nan)
        vertical = _vertical_ok(h)
        self._writer.write(
            self._enc["vehicle_local_position"].encode(
                now,
                now,
                self._origin_time_us,
                *ref,
                *est.position_ned_m.tolist(),
                *est.velocity_ned_m_s.tolist(),
                *est.acceleration_ned_m_s2.tolist(),
                est.yaw_rad,
                origin.alt_msl_m if origin is not None else math.nan,
                h.local_position_ok,
                vertical,
                h.local_position_ok,
                vertical,
                h.attitude_ok,
                origin is not None,
                origin is not None,
            )
        )

    def _global_position(self, now, est, out, setpoint, armed, commander, controller) -> None:
        o = est.origin
        if o is None:
            return
        north, east, down = est.position_ned_m.tolist()
        lat, lon = ned_to_geo(o.lat_deg, o.lon_deg, north, east)
        ok = est.health.global_position_ok
        self._writer.write(self._enc["vehicle_global_position"].encode(now, now, lat, lon, o.alt_msl_m - down, ok, ok))

    def _local_position_setpoint(self, now, est, out, setpoint, armed, commander, controller) -> None:
        if setpoint is not None:
            p, v = setpoint.position_ned_m.tolist(), setpoint.velocity_ned_m_s.tolist()
            self._writer.write(self._enc["vehicle_local_position_setpoint"].encode(now, *p, setpoint.yaw_rad, *v))

    def _actuator_motors(self, now, est, out, setpoint, armed, commander, controller) -> None:
        motors = out.motors.tolist()
        self._writer.write(self._enc["actuator_motors"].encode(now, now, *motors, *self._no_motor[len(motors) :], 0))

    def _arm_status(self, now, est, out, setpoint, armed, commander, controller) -> None:
        self._writer.write(self._enc["atdm_arm_status"].encode(now, *out.aux.tolist()[:ARM_CHANNELS]))

    def _estimator_status(self, now, est, out, setpoint, armed, commander, controller) -> None:
        self._writer.write(self._enc["estimator_status"].encode(now, now, solution_status_flags(est.health)))

    def _status(self, now, est, out, setpoint, armed, commander, controller) -> None:
        status = commander.status()
        w, enc = self._writer, self._enc
        if status.mode is not self._mode:
            self._mode, self._mode_time_us = status.mode, now
        w.write(
            enc["vehicle_status"].encode(
                now,
                self._armed_time_us,
                self._mode_time_us,
                ARMING_STATE_ARMED if status.armed else ARMING_STATE_DISARMED,
                NAV_STATE[status.mode],
                HIL_STATE_ON,
                VEHICLE_TYPE_ROTARY_WING,
                MAV_TYPE_HEXAROTOR,
                self._system_id,
                MAV_COMP_ID_AUTOPILOT1,
                status.ready_to_arm,
            )
        )
        landed = status.landed_state is LandedState.ON_GROUND
        if landed != self._landed:
            self._landed = landed
            w.write(enc["vehicle_land_detected"].encode(now, landed))
        home = status.home
        if home is not None and home is not self._home:
            self._home = home
            x, y, z = home.position_ned_m.tolist()
            w.write(
                enc["home_position"].encode(
                    now, home.lat_deg, home.lon_deg, home.alt_msl_m, x, y, z, home.yaw_rad, True, True, True
                )
            )

    def _write_battery(self, b: BatteryStatus) -> None:
        self._battery, now = b, self.now_us
        self._battery_due_us = now + INTERVAL_US["battery_status"]
        self._writer.write(
            self._enc["battery_status"].encode(
                now,
                b.voltage_v,
                b.current_a,
                b.discharged_mah,
                b.remaining,
                b.scale,
                b.time_remaining_s,
                b.temperature_c,
                b.faults,
                b.connected,
                b.cell_count,
                b.source,
                b.battery_id,
                b.warning,
            )
        )

    def _write_texts(self) -> None:
        texts = self._texts
        while texts:
            t, level, text = texts.popleft()
            self._writer.log(level, t, text)

    def _write_parameter_changes(self) -> None:
        self._param_version = self._params.version
        for name in self._names:
            value = self._params.get(name)
            if value != self._param_values[name]:
                self._param_values[name] = value
                self._writer.parameter(name, _typed(value, self._kinds[name]))

    def close(self) -> None:
        """Write what is queued and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        logging.getLogger(RECORD_LOGGER).removeHandler(self._record_tap)
        self._write_texts()
        self._writer.close()
