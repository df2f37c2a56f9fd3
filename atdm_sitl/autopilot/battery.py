"""The simulated battery, as PX4 SITL's: a pack that drains linearly while armed, on simulation time.

Restated from PX4 v1.16 ``src/modules/simulation/battery_simulator/BatterySimulator.cpp`` (the
pack) and ``src/lib/battery/battery.cpp`` (what the flight stack makes of its voltage), with their
parameter names and defaults:

* every :data:`SAMPLE_INTERVAL_US` the state of charge falls by ``dt / SIM_BAT_DRAIN`` while armed
  and is full again while disarmed, never below ``SIM_BAT_MIN_PCT``; the pack voltage is
  ``BAT1_N_CELLS`` times the cell voltage interpolated between ``BAT1_V_EMPTY`` (empty) and
  ``BAT1_V_CHARGED`` (full). There is no current sensor: ``current_a`` is -1 (unknown).
* the battery library low-passes the cell voltage (1 s time constant) and reads ``remaining`` off
  it by the same interpolation (no capacity is set, so it is voltage based); it counts the pack as
  initialised 2 s after it connected (above 2.1 V) and only then raises a warning, by
  ``BAT_LOW_THR``, ``BAT_CRIT_THR`` and ``BAT_EMERGEN_THR``; ``scale`` is ``BAT1_V_CHARGED`` over the
  filtered cell voltage, within [1, 1.3] (the thrust compensation PX4 would apply).

``SIM_BAT_ENABLE`` 0 switches it off (PX4 then does not start the module): no ``battery_status``,
and the ground link reports the battery unknown. ``BAT1_N_CELLS`` defaults to 4, PX4's SITL setting
(``ROMFS/px4fmu_common/init.d-posix/rcS``; the library's own default is 0, "not set").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from atdm_sitl.autopilot.interfaces import ParamReader, ParamSpec

#: BatterySimulator's schedule: 100 Hz.
SAMPLE_INTERVAL_US = 10_000
#: battery.h LITHIUM_BATTERY_RECOGNITION_VOLTAGE: below it the pack counts as not connected.
RECOGNITION_VOLTAGE_V = 2.1
#: battery.cpp: the filters start from a reading taken this long after the pack connected.
SETTLE_US = 2_000_000
#: battery.cpp's cell-voltage filter time constant (s).
CELL_FILTER_TAU_S = 1.0
#: msg/BatteryStatus.msg WARNING_* and FAULT_SPIKES.
WARNING_NONE, WARNING_LOW, WARNING_CRITICAL, WARNING_EMERGENCY = 0, 1, 2, 3
FAULT_SPIKES = 1 << 4
#: msg/BatteryStatus.msg SOURCE_POWER_MODULE (BatterySimulator's source).
SOURCE_POWER_MODULE = 0

BATTERY_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "SIM_BAT_ENABLE",
        1,
        "int",
        0,
        1,
        description="Simulated battery: 1 on (battery_status, SYS_STATUS and BATTERY_STATUS), 0 off",
    ),
    ParamSpec(
        "SIM_BAT_DRAIN",
        60.0,
        min_value=1.0,
        max_value=86400.0,
        description="Simulated battery: time to drain from full to empty while armed (s)",
    ),
    ParamSpec(
        "SIM_BAT_MIN_PCT",
        50.0,
        min_value=0.0,
        max_value=100.0,
        description="Simulated battery: the state of charge it never drains below (%)",
    ),
    ParamSpec("BAT1_N_CELLS", 4, "int", 1, 16, description="Battery 1: number of cells in series"),
    ParamSpec("BAT1_V_CHARGED", 4.05, description="Battery 1: full cell voltage under a mild load (V)"),
    ParamSpec("BAT1_V_EMPTY", 3.6, description="Battery 1: empty cell voltage under a 5C load (V)"),
    ParamSpec("BAT_LOW_THR", 0.15, min_value=0.12, max_value=0.5, description="Low battery warning below (0..1)"),
    ParamSpec("BAT_CRIT_THR", 0.07, min_value=0.05, max_value=0.5, description="Critical battery warning below (0..1)"),
    ParamSpec(
        "BAT_EMERGEN_THR", 0.05, min_value=0.03, max_value=0.5, description="Emergency battery warning below (0..1)"
    ),
)


@dataclass(frozen=True, slots=True)
class BatteryStatus:
    """One reading of battery 1 (msg/BatteryStatus.msg's fields we fill, in its units): ``remaining``
    in [0, 1]; ``current_a`` -1, ``time_remaining_s`` and ``temperature_c`` NaN: not measured."""

    time_us: int
    voltage_v: float
    remaining: float
    scale: float
    warning: int
    cell_count: int
    connected: bool
    faults: int = 0
    current_a: float = -1.0
    discharged_mah: float = 0.0
    time_remaining_s: float = math.nan
    temperature_c: float = math.nan
    source: int = SOURCE_POWER_MODULE
    battery_id: int = 1


def interpolate(value: float, x_low: float, x_high: float, y_low: float, y_high: float) -> float:
    """PX4 ``math::interpolate``: linear between the two points, held at either end."""
    if value <= x_low:
        return y_low
    if value > x_high:
        return y_high
    return y_low + (value - x_low) * (y_high - y_low) / (x_high - x_low)


class BatterySimulator:
    """Battery 1 of the embedded autopilot. :meth:`update` once per sensor frame; a new
    :class:`BatteryStatus` every :data:`SAMPLE_INTERVAL_US` of simulation time (else None)."""

    def __init__(self, params: ParamReader) -> None:
        self._params = params
        self._alpha = (SAMPLE_INTERVAL_US * 1e-6) / (CELL_FILTER_TAU_S + SAMPLE_INTERVAL_US * 1e-6)
        self._next_us = 0
        self._charge = 1.0
        self._last_integration_us = 0
        self._connected_since_us: int | None = None
        self._cell_filter_v = math.nan
        self._warning = WARNING_NONE
        self._version = -1
        self._values: dict[str, float] = {}
        #: The latest reading (None before the first, or while switched off).
        self.status: BatteryStatus | None = None

    def update(self, time_us: int, armed: bool) -> BatteryStatus | None:
        if time_us < self._next_us:
            return None
        # On a fixed grid, as PX4's work queue schedules it; a late or skipped reading is not caught up.
        nxt = self._next_us + SAMPLE_INTERVAL_US
        self._next_us = nxt if nxt > time_us else time_us + SAMPLE_INTERVAL_US
        if self._params.version != self._version:  # read again only when a parameter changed
            self._version = self._params.version
            self._values = {spec.name: self._params.get(spec.name) for spec in BATTERY_PARAMS}
        p = self._values
        if int(p["SIM_BAT_ENABLE"]) == 0:
            self.status = None
            self._connected_since_us = None
            return None
        # BatterySimulator::Run: the pack.
        if armed:
            if self._last_integration_us:
                self._charge -= (time_us - self._last_integration_us) / (p["SIM_BAT_DRAIN"] * 1e6)
            self._last_integration_us = time_us
        else:
            self._charge, self._last_integration_us = 1.0, 0
        self._charge = max(self._charge, p["SIM_BAT_MIN_PCT"] / 100.0)
        cells = int(p["BAT1_N_CELLS"])
        v_empty, v_charged = p["BAT1_V_EMPTY"], p["BAT1_V_CHARGED"]
        voltage_v = interpolate(self._charge, 0.0, 1.0, v_empty, v_charged) * cells
        # Battery::updateBatteryStatus: what the flight stack reads off it.
        connected = voltage_v >= RECOGNITION_VOLTAGE_V
        if not connected or self._connected_since_us is None:
            self._connected_since_us = time_us
        settled = connected and time_us > self._connected_since_us + SETTLE_US
        cell_v = voltage_v / cells
        if not settled or math.isnan(self._cell_filter_v):
            self._cell_filter_v = cell_v
        else:
            self._cell_filter_v += self._alpha * (cell_v - self._cell_filter_v)
        remaining = interpolate(self._cell_filter_v, v_empty, v_charged, 0.0, 1.0)
        if settled:
            self._warning = self._warning_for(remaining)
        scale = v_charged / self._cell_filter_v if self._cell_filter_v > 0 else 1.0
        scale = min(max(scale, 1.0), 1.3) if math.isfinite(scale) else 1.0
        faults = FAULT_SPIKES if voltage_v > cells * v_charged * 1.05 else 0
        self.status = BatteryStatus(time_us, voltage_v, remaining, scale, self._warning, cells, connected, faults)
        return self.status

    def _warning_for(self, remaining: float) -> int:
        p = self._values
        if remaining < p["BAT_EMERGEN_THR"]:
            return WARNING_EMERGENCY
        if remaining < p["BAT_CRIT_THR"]:
            return WARNING_CRITICAL
        if remaining < p["BAT_LOW_THR"]:
            return WARNING_LOW
        return WARNING_NONE
