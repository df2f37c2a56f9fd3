"""Parameter store: typed specs, range checks, PX4's bytewise wire encoding."""

from __future__ import annotations

import math
import struct
import threading

import pytest

from atdm_sitl.autopilot.interfaces import ParamSpec
from atdm_sitl.autopilot.params import (
    MAV_PARAM_TYPE_INT32,
    MAV_PARAM_TYPE_REAL32,
    NAVIGATION_PARAMS,
    ParamStore,
    decode_wire_value,
    encode_wire_value,
)


def test_navigation_params_have_px4_defaults_where_px4_has_them():
    store = ParamStore(NAVIGATION_PARAMS)
    assert store.get("MIS_TAKEOFF_ALT") == 2.5
    for name in (
        "RTL_RETURN_ALT",
        "MPC_XY_CRUISE",
        "MPC_Z_VEL_MAX_UP",
        "MPC_LAND_SPEED",
        "COM_DISARM_LAND",
        "NAV_ACC_RAD",
    ):
        assert name in store.names()


def test_set_checks_range_and_bumps_version():
    store = ParamStore(NAVIGATION_PARAMS)
    v0 = store.version
    assert store.set("MIS_TAKEOFF_ALT", 5.0) and store.get("MIS_TAKEOFF_ALT") == 5.0 and store.version == v0 + 1
    assert store.set("MIS_TAKEOFF_ALT", 5.0) and store.version == v0 + 1  # no change, no bump
    assert not store.set("MIS_TAKEOFF_ALT", -1.0) and store.get("MIS_TAKEOFF_ALT") == 5.0
    assert not store.set("MIS_TAKEOFF_ALT", math.nan)
    assert not store.set("NO_SUCH_PARAM", 1.0)
    with pytest.raises(KeyError):
        store.get("NO_SUCH_PARAM")


def test_contributed_specs_and_duplicates():
    extra = (
        ParamSpec("MC_ROLL_P", 6.5, min_value=0.0),
        ParamSpec("MC_AIRMODE", 0, kind="int", min_value=0, max_value=2),
    )
    store = ParamStore(NAVIGATION_PARAMS + extra)
    assert store.count == len(NAVIGATION_PARAMS) + 2
    wire = store.wire("MC_AIRMODE")
    assert wire.param_type == MAV_PARAM_TYPE_INT32 and wire.index == store.count - 1 and wire.count == store.count
    assert store.set("MC_AIRMODE", 2.4) and store.get("MC_AIRMODE") == 2.0  # ints round
    with pytest.raises(ValueError):
        ParamStore(NAVIGATION_PARAMS + (ParamSpec("MIS_TAKEOFF_ALT", 1.0),))
    with pytest.raises(ValueError):
        ParamSpec("A_NAME_LONGER_THAN_16", 1.0)
    with pytest.raises(ValueError):
        ParamSpec("X", 5.0, max_value=1.0)


def test_bytewise_encoding_of_int32():
    field, ptype = encode_wire_value(7, "int")
    assert ptype == MAV_PARAM_TYPE_INT32
    assert struct.pack("<f", field) == struct.pack("<i", 7)  # the int's bytes, not 7.0
    assert decode_wire_value(field, MAV_PARAM_TYPE_INT32) == 7.0
    field, ptype = encode_wire_value(2.5, "float")
    assert (field, ptype) == (2.5, MAV_PARAM_TYPE_REAL32)


def test_concurrent_set_and_get_stay_consistent():
    store = ParamStore(NAVIGATION_PARAMS)
    values = [1.0 + i * 0.5 for i in range(40)]
    seen = []

    def reader():
        for _ in range(2000):
            seen.append(store.get("MIS_TAKEOFF_ALT"))

    t = threading.Thread(target=reader)
    t.start()
    for v in values:
        store.set("MIS_TAKEOFF_ALT", v)
    t.join(timeout=10)
    assert not t.is_alive()
    assert set(seen) <= set(values) | {2.5}
