"""The parameter store and the server side of the MAVLink parameter protocol.

Contract for contributors: each component declares its tunables as ``PARAMS: tuple[ParamSpec, ...]``
(:class:`atdm_sitl.autopilot.interfaces.ParamSpec`; PX4 names where PX4 has the parameter, at most 16
characters). The app builds one :class:`ParamStore` from :data:`NAVIGATION_PARAMS` plus the
estimation and control packages' ``PARAMS``; a duplicate name is a bug and raises ValueError.
Components receive the store as a ``ParamReader`` (``get(name)``, ``version``).

Thread safety: the ground link (its own thread, wall clock) sets values; the flight core (sim
thread) reads them. Every access takes one lock, held for a dict operation only.

Wire encoding (MAVSDK ``MavlinkParameterClient::process_param_value``; PX4 ``mavlink_parameters``):
PX4 uses the BYTEWISE encoding (AUTOPILOT_VERSION capability PARAM_ENCODE_BYTEWISE): PARAM_VALUE's
float field carries the raw 4 bytes of the value, so an INT32 parameter is its int32 bit pattern
reinterpreted as a float32, and a REAL32 one is the float itself. MAVSDK rejects a value whose
param_type differs from the type it asked for (WrongType), so the type we report must be stable.
"""

from __future__ import annotations

import math
import struct
import threading
from collections.abc import Iterable
from dataclasses import dataclass

from atdm_sitl.autopilot.interfaces import ParamSpec

__all__ = [
    "NAVIGATION_PARAMS",
    "ParamSpec",
    "ParamStore",
    "ParamWire",
    "decode_wire_value",
    "encode_wire_value",
]

# MAVLink MAV_PARAM_TYPE
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9

#: The commander's and navigator's parameters: PX4 names and PX4 defaults unless the comment says.
NAVIGATION_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "MIS_TAKEOFF_ALT",
        2.5,
        min_value=0.0,
        max_value=80.0,
        description="Take-off altitude above home (m); MAV_CMD_NAV_TAKEOFF with NaN altitude uses it",
    ),
    # PX4's default is 60 m; ours 10 m: the studies fly small patterns close to home, and a
    # 60 m climb would dominate every simulated RTL.
    ParamSpec(
        "RTL_RETURN_ALT",
        10.0,
        min_value=0.0,
        max_value=150.0,
        description="Return-to-launch: climb to at least this altitude above home before returning (m)",
    ),
    ParamSpec(
        "MPC_XY_CRUISE", 5.0, min_value=0.1, max_value=20.0, description="Horizontal cruise speed in auto modes (m/s)"
    ),
    ParamSpec(
        "MPC_XY_VEL_MAX",
        12.0,
        min_value=0.1,
        max_value=20.0,
        description="Horizontal speed limit (m/s), caps DO_CHANGE_SPEED",
    ),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, min_value=0.5, max_value=8.0, description="Climb speed limit (m/s)"),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, min_value=0.5, max_value=4.0, description="Descent speed limit (m/s)"),
    ParamSpec("MPC_TKO_SPEED", 1.5, min_value=1.0, max_value=5.0, description="Take-off climb speed (m/s)"),
    ParamSpec(
        "MPC_LAND_SPEED",
        0.7,
        min_value=0.6,
        max_value=4.0,
        description="Landing descent speed below MPC_LAND_ALT1 (m/s)",
    ),
    ParamSpec(
        "MPC_LAND_ALT1",
        10.0,
        min_value=0.0,
        max_value=122.0,
        description="Below this altitude above home descend at MPC_LAND_SPEED (m)",
    ),
    ParamSpec(
        "MPC_VEL_MANUAL",
        5.0,
        min_value=1.0,
        max_value=20.0,
        description="Posctl: horizontal speed at full stick (m/s); PX4 10, ours 5 for a vehicle with an arm",
    ),
    ParamSpec(
        "MPC_YAWRAUTO_MAX", 45.0, min_value=5.0, max_value=360.0, description="Yaw rate limit of auto modes (deg/s)"
    ),
    ParamSpec(
        "NAV_ACC_RAD", 2.0, min_value=0.05, max_value=200.0, description="Default waypoint acceptance radius (m)"
    ),
    ParamSpec(
        "NAV_MC_ALT_RAD", 0.8, min_value=0.05, max_value=200.0, description="Waypoint vertical acceptance radius (m)"
    ),
    ParamSpec(
        "COM_DISARM_LAND",
        2.0,
        min_value=-1.0,
        max_value=20.0,
        description="Auto-disarm this long after landing (s); < 0 disables",
    ),
    ParamSpec(
        "COM_DISARM_PRFLT",
        10.0,
        min_value=-1.0,
        max_value=20.0,
        description="Auto-disarm this long after arming without taking off (s); < 0 disables",
    ),
    ParamSpec(
        "LNDMC_Z_VEL_MAX",
        0.25,
        min_value=0.1,
        max_value=2.0,
        description="Landing detector: max vertical speed on the ground (m/s); PX4 0.5, ours lower "
        "for an earlier, cleaner touchdown",
    ),
    ParamSpec(
        "LNDMC_XY_VEL_MAX",
        1.5,
        min_value=0.1,
        max_value=5.0,
        description="Landing detector: max horizontal speed on the ground (m/s)",
    ),
    ParamSpec(
        "LNDMC_TRIG_TIME",
        1.0,
        min_value=0.1,
        max_value=10.0,
        description="Landing detector: conditions must hold this long (s)",
    ),
    ParamSpec(
        "LNDMC_ROT_MAX",
        20.0,
        min_value=5.0,
        max_value=360.0,
        description="Arming check, at rest: max body rotation rate (deg/s); PX4's land detector limit",
    ),
    # PX4's arming refusal for a tilted vehicle is its failure detector's attitude flag ("Preflight
    # Fail: Attitude failure (roll)", src/modules/commander/failure_detector). We implement only that
    # arming part, not the in-flight termination the same parameters trigger in PX4.
    ParamSpec(
        "FD_FAIL_R",
        60,
        kind="int",
        min_value=0,
        max_value=180,
        description="Arming refused while |roll| exceeds this (deg); 0 disables",
    ),
    ParamSpec(
        "FD_FAIL_P",
        60,
        kind="int",
        min_value=0,
        max_value=180,
        description="Arming refused while |pitch| exceeds this (deg); 0 disables",
    ),
    ParamSpec(
        "COM_POS_FS_DELAY",
        1.0,
        min_value=0.0,
        max_value=100.0,
        description="Estimator loss must last this long before the failsafe lands (s)",
    ),
)


@dataclass(frozen=True, slots=True)
class ParamWire:
    """One parameter as PARAM_VALUE carries it."""

    name: str
    value_field: float
    param_type: int
    index: int
    count: int


def encode_wire_value(value: float, kind: str) -> tuple[float, int]:
    """(PARAM_VALUE.param_value, param_type) under PX4's bytewise encoding."""
    if kind == "int":
        raw = struct.pack("<i", int(value))
        return struct.unpack("<f", raw)[0], MAV_PARAM_TYPE_INT32
    return float(value), MAV_PARAM_TYPE_REAL32


def decode_wire_value(value_field: float, param_type: int) -> float:
    """The numeric value a PARAM_SET carries (bytewise for INT32, plain for REAL32)."""
    if param_type == MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", value_field))[0])
    return float(value_field)


class ParamStore:
    """All parameters of one autopilot, in declaration order (their MAVLink index)."""

    def __init__(self, specs: Iterable[ParamSpec]) -> None:
        self._specs: dict[str, ParamSpec] = {}
        for spec in specs:
            if spec.name in self._specs:
                raise ValueError(f"parameter {spec.name} declared twice")
            self._specs[spec.name] = spec
        self._names = tuple(self._specs)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._values = {n: float(s.default) for n, s in self._specs.items()}
        self._lock = threading.Lock()
        self._version = 0

    # ---- ParamReader -----------------------------------------------------------------------------
    @property
    def version(self) -> int:
        return self._version

    def get(self, name: str) -> float:
        # No lock: one dict read is atomic in CPython, and set() only replaces a float under its
        # lock. The flight core calls this a few dozen times per 4 ms tick.
        return self._values[name]

    # ---- server side -----------------------------------------------------------------------------
    @property
    def count(self) -> int:
        return len(self._names)

    def names(self) -> tuple[str, ...]:
        return self._names

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def set(self, name: str, value: float) -> bool:
        """Set a value (ints are rounded). False if unknown, non-finite or out of range (unchanged)."""
        spec = self._specs.get(name)
        if spec is None or not math.isfinite(value):
            return False
        if spec.kind == "int":
            value = float(round(value))
        if not spec.min_value <= value <= spec.max_value:
            return False
        with self._lock:
            if self._values[name] != value:
                self._values[name] = value
                self._version += 1
        return True

    def wire(self, name: str) -> ParamWire | None:
        """PARAM_VALUE content for ``name`` (None if unknown)."""
        index = self._index.get(name)
        if index is None:
            return None
        return self.wire_at(index)

    def wire_at(self, index: int) -> ParamWire | None:
        if not 0 <= index < len(self._names):
            return None
        name = self._names[index]
        value_field, param_type = encode_wire_value(self.get(name), self._specs[name].kind)
        return ParamWire(name, value_field, param_type, index, len(self._names))
