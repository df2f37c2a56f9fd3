"""PX4's flight modes and their MAVLink custom-mode encoding. Pure: no I/O, no clocks.

Source of record: PX4 ``src/modules/commander/px4_custom_mode.h`` (copied verbatim into MAVSDK as
``core/px4_custom_mode.hpp``): the 32-bit ``custom_mode`` of HEARTBEAT is a union whose bits 16-23
hold the main mode and bits 24-31 the sub mode (``reserved`` u16 first, little endian). MAVSDK
decodes a flight mode only when the HEARTBEAT says ``autopilot = MAV_AUTOPILOT_PX4`` and
``base_mode`` has MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (MAVSDK ``SystemImpl::process_heartbeat``).

MAV_CMD_DO_SET_MODE (176): param1 = base mode (custom-mode flag set), param2 = main mode, param3 =
sub mode (MAVSDK ``SystemImpl::make_command_px4_mode``). As in PX4's commander, main mode AUTO with
sub mode 0 means Mission.
"""

from __future__ import annotations

import enum
import math

from atdm_sitl.errors import ProtocolError

# px4_custom_mode.h: PX4_CUSTOM_MAIN_MODE_*
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7
# PX4_CUSTOM_SUB_MODE_AUTO_*
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6

#: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED / MAV_MODE_FLAG_SAFETY_ARMED (MAVLink common.xml MAV_MODE_FLAG).
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_SAFETY_ARMED = 128


class FlightMode(enum.Enum):
    """The modes this autopilot flies, valued by their PX4 (main, sub) pair."""

    POSCTL = (MAIN_POSCTL, 0)
    TAKEOFF = (MAIN_AUTO, SUB_AUTO_TAKEOFF)
    HOLD = (MAIN_AUTO, SUB_AUTO_LOITER)
    MISSION = (MAIN_AUTO, SUB_AUTO_MISSION)
    RTL = (MAIN_AUTO, SUB_AUTO_RTL)
    LAND = (MAIN_AUTO, SUB_AUTO_LAND)
    OFFBOARD = (MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode, e.g. 0x04040000 for Mission."""
        main, sub = self.value
        return encode_custom_mode(main, sub)


class UnsupportedModeError(ProtocolError):
    """A DO_SET_MODE asked for a PX4 mode this autopilot does not fly (Manual, Acro...)."""


def encode_custom_mode(main_mode: int, sub_mode: int) -> int:
    if not (0 <= main_mode <= 255 and 0 <= sub_mode <= 255):
        raise ValueError(f"PX4 main/sub mode must be 0..255, got {main_mode}/{sub_mode}")
    return (sub_mode << 24) | (main_mode << 16)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a HEARTBEAT custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def mode_from_main_sub(main_mode: int, sub_mode: int) -> FlightMode:
    """The FlightMode for a PX4 (main, sub) pair; raises UnsupportedModeError for the others."""
    if main_mode == MAIN_AUTO and sub_mode == 0:
        return FlightMode.MISSION
    if main_mode in (MAIN_POSCTL, MAIN_OFFBOARD):
        sub_mode = 0  # POSCTL's sub modes (orbit, slow) all fly as position control here
    for mode in FlightMode:
        if mode.value == (main_mode, sub_mode):
            return mode
    raise UnsupportedModeError(f"PX4 mode main={main_mode} sub={sub_mode} is not supported")


def mode_from_custom_mode(custom_mode: int) -> FlightMode:
    return mode_from_main_sub(*decode_custom_mode(custom_mode))


def decode_do_set_mode(param1: float, param2: float, param3: float) -> FlightMode:
    """The FlightMode a MAV_CMD_DO_SET_MODE asks for.

    param1 must carry MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (otherwise it is a plain MAV_MODE request,
    which PX4 maps onto manual modes we do not fly).
    """
    for p in (param1, param2, param3):
        if not math.isfinite(p):
            raise UnsupportedModeError("DO_SET_MODE with a non-finite parameter")
    if not int(param1) & MODE_FLAG_CUSTOM_MODE_ENABLED:
        raise UnsupportedModeError(f"DO_SET_MODE base mode {int(param1)} without the custom-mode flag")
    return mode_from_main_sub(int(param2), int(param3))


def heartbeat_base_mode(armed: bool) -> int:
    """HEARTBEAT.base_mode: custom mode enabled, plus SAFETY_ARMED when armed (MAVSDK reads
    ``armed`` from that bit)."""
    return MODE_FLAG_CUSTOM_MODE_ENABLED | (MODE_FLAG_SAFETY_ARMED if armed else 0)
