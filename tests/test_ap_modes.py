"""PX4 custom-mode encoding and DO_SET_MODE decoding (px4_custom_mode.h)."""

from __future__ import annotations

import math

import pytest

from atdm_sitl.autopilot import px4_modes as pm
from atdm_sitl.autopilot.px4_modes import FlightMode


@pytest.mark.parametrize(
    ("mode", "custom"),
    [
        (FlightMode.POSCTL, 0x00030000),
        (FlightMode.TAKEOFF, 0x02040000),
        (FlightMode.HOLD, 0x03040000),
        (FlightMode.MISSION, 0x04040000),
        (FlightMode.RTL, 0x05040000),
        (FlightMode.LAND, 0x06040000),
        (FlightMode.OFFBOARD, 0x00060000),
    ],
)
def test_custom_mode_encoding_round_trips(mode, custom):
    assert mode.custom_mode == custom
    assert pm.mode_from_custom_mode(custom) is mode
    main, sub = pm.decode_custom_mode(custom)
    assert pm.decode_do_set_mode(float(pm.MODE_FLAG_CUSTOM_MODE_ENABLED | 128), float(main), float(sub)) is mode


def test_do_set_mode_edge_cases():
    # AUTO with sub mode 0 is Mission (PX4 commander).
    assert pm.decode_do_set_mode(1.0, 4.0, 0.0) is FlightMode.MISSION
    with pytest.raises(pm.UnsupportedModeError):
        pm.decode_do_set_mode(1.0, float(pm.MAIN_MANUAL), 0.0)
    with pytest.raises(pm.UnsupportedModeError):
        pm.decode_do_set_mode(0.0, 4.0, 4.0)  # no custom-mode flag
    with pytest.raises(pm.UnsupportedModeError):
        pm.decode_do_set_mode(1.0, math.nan, 0.0)


def test_heartbeat_base_mode():
    assert pm.heartbeat_base_mode(False) == 1
    assert pm.heartbeat_base_mode(True) == 129
