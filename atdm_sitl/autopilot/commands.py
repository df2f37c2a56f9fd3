"""What the commander and the ground link exchange: MAVLink command codes and results, the
commander's events (STATUSTEXT, MISSION_ITEM_REACHED) and its status snapshot.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from atdm_sitl.autopilot import navigator as nv
from atdm_sitl.autopilot.geo import geo_to_ned
from atdm_sitl.autopilot.interfaces import EstimatorOutput, Setpoint
from atdm_sitl.autopilot.px4_modes import FlightMode

# MAV_RESULT
RESULT_ACCEPTED = 0
RESULT_TEMPORARILY_REJECTED = 1
RESULT_DENIED = 2
RESULT_UNSUPPORTED = 3
RESULT_FAILED = 4
# MAV_SEVERITY
SEVERITY_CRITICAL = 2
SEVERITY_WARNING = 4
SEVERITY_NOTICE = 5
SEVERITY_INFO = 6
# MAV_CMD
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_CHANGE_SPEED = 178
CMD_DO_SET_ACTUATOR = 187
CMD_DO_REPOSITION = 192
CMD_DO_SET_MISSION_CURRENT = 224
CMD_MISSION_START = 300
CMD_COMPONENT_ARM_DISARM = 400


class LandedState(enum.IntEnum):
    """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE)."""

    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True, slots=True)
class CommandRequest:
    """A COMMAND_LONG or COMMAND_INT, decoded. For COMMAND_INT x/y are lat/lon deg*1e7 and
    ``param5``/``param6`` hold them as ints; ``frame`` is the COMMAND_INT frame (None for LONG)."""

    command: int
    param1: float = math.nan
    param2: float = math.nan
    param3: float = math.nan
    param4: float = math.nan
    param5: float = math.nan
    param6: float = math.nan
    param7: float = math.nan
    frame: int | None = None


@dataclass(frozen=True, slots=True)
class CommandResult:
    result: int
    text: str = ""  # a STATUSTEXT to send along (refusals), empty for none
    severity: int = SEVERITY_WARNING


@dataclass(frozen=True, slots=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class MissionItemReached:
    seq: int


CommanderEvent = StatusText | MissionItemReached


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """What the ground link reports, as one consistent snapshot."""

    time_us: int
    armed: bool
    mode: FlightMode
    landed_state: LandedState
    estimate: EstimatorOutput | None
    home: nv.HomePosition | None
    mission: nv.MissionProgress
    ready_to_arm: bool
    not_ready_reason: str
    aux: tuple[float, ...]
    setpoint: Setpoint | None


def actuator_values(cmd: CommandRequest, count: int) -> list[tuple[int, float]] | None:
    """MAV_CMD_DO_SET_ACTUATOR: param1..6 = actuators 1..6 of set param7 (0 only; None for any
    other), NaN = unchanged; values clamped to [-1, 1]. Returns (index, value) of the changed ones."""
    if math.isfinite(cmd.param7) and int(cmd.param7) != 0:
        return None
    values = (cmd.param1, cmd.param2, cmd.param3, cmd.param4, cmd.param5, cmd.param6)
    return [(i, max(-1.0, min(1.0, float(v)))) for i, v in enumerate(values[:count]) if math.isfinite(v)]


def reposition_target(cmd: CommandRequest, est: EstimatorOutput) -> tuple[np.ndarray, float]:
    """MAV_CMD_DO_REPOSITION: the target (NED about ``est.origin``; unset fields keep the current
    position) and yaw (rad; NaN keeps the current heading)."""
    target = np.asarray(est.position_ned_m, dtype=float).copy()
    assert est.origin is not None  # the commander takes commands only once the estimate has its origin
    lat, lon = cmd.param5, cmd.param6
    if cmd.frame is not None:  # COMMAND_INT: x, y in deg*1e7
        lat, lon = lat * 1e-7, lon * 1e-7
    if math.isfinite(lat) and math.isfinite(lon) and not (lat == 0 and lon == 0):
        target[0], target[1] = geo_to_ned(est.origin.lat_deg, est.origin.lon_deg, lat, lon)
    if math.isfinite(cmd.param7):
        target[2] = -(cmd.param7 - est.origin.alt_msl_m)  # AMSL (MAVSDK goto_location)
    # param4 is the yaw in RADIANS: MAVSDK's goto_location(yaw_deg) converts its degrees before it
    # sends (measured: yaw_deg=12 arrived as 0.2094), as PX4's navigator reads it.
    yaw_rad = float(cmd.param4) if math.isfinite(cmd.param4) else math.nan
    return target, yaw_rad
