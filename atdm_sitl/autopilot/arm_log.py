"""The simulator's arm telemetry as ULog topics: ``arm_joints``, ``arm_tendons``, ``arm_drives`` and
``can_bus`` (one instance per CAN channel), from the DEBUG_FLOAT_ARRAY frames of the HIL link
(layout: :mod:`atdm_sitl.mavlink.hil_protocol`, docs/hil-protocol.md; formats:
:mod:`atdm_sitl.ulog.px4_messages`).

:class:`ArmTopics` writes them into a log that declares :data:`~atdm_sitl.ulog.px4_messages.ARM_FORMATS`:
the embedded autopilot's flight.ulg (:class:`~atdm_sitl.autopilot.flight_log.FlightLog`), or
:class:`ArmLogFile`, the session's arm.ulg when the flight stack (PX4) does not log them itself.
Each array is written as it arrives, stamped with its simulation time (plus the caller's offset).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable

from atdm_sitl.mavlink import hil_protocol as hp
from atdm_sitl.mavlink.hil_messages import DebugFloatArray
from atdm_sitl.ulog import ULogWriter
from atdm_sitl.ulog import px4_messages as pm

_ARM_VALUES = hp.ARM_RATES.stop  # targets, actuals and rates: arm_joints in that order
_CAN_LAST = hp.DRIVES_CAN_FIRST + hp.DRIVES_CAN_CHANNELS * hp.CAN_FIELDS


def _word(value: float) -> int:
    """An alarm word or a count carried as a float: the integer, 0 when the slot is NaN."""
    return int(value) if math.isfinite(value) and value >= 0 else 0


class ArmTopics:
    """Writes the arm topics of the arrays it is given into ``writer``, each topic subscribed when
    its first sample comes (a CAN channel's ``can_bus`` instance when the channel first appears)."""

    def __init__(self, writer: ULogWriter) -> None:
        self._writer = writer
        self._joints: Callable[..., bytes] | None = None
        self._tendons: Callable[..., bytes] | None = None
        self._drives: Callable[..., bytes] | None = None
        self._buses: list[Callable[..., bytes]] = []

    def write(self, array: DebugFloatArray, offset_us: int = 0) -> None:
        """One array ("ARM" or "DRIVES"; any other is not ours and is left out)."""
        t = array.time_us + offset_us
        data = array.data
        w = self._writer
        if array.array_id == hp.ARM_ARRAY_ID and array.name == hp.ARM_ARRAY_NAME:
            if self._joints is None or self._tendons is None:
                self._joints = w.subscribe(pm.ARM_JOINTS.name).encode
                self._tendons = w.subscribe(pm.ARM_TENDONS.name).encode
            w.write(self._joints(t, *data[:_ARM_VALUES]))
            w.write(self._tendons(t, *data[hp.ARM_TENSIONS], _word(data[hp.ARM_BROKEN])))
        elif array.array_id == hp.DRIVES_ARRAY_ID and array.name == hp.DRIVES_ARRAY_NAME:
            drives = data[: hp.DRIVES_CAN_FIRST]
            if self._drives is None:
                self._drives = w.subscribe(pm.ARM_DRIVES.name).encode
            n = hp.DRIVE_FIELDS
            w.write(self._drives(t, *drives[0::n], *drives[1::n], *(_word(v) for v in drives[2::n])))
            buses = data[hp.DRIVES_CAN_FIRST : _CAN_LAST]  # sent NaN-padded; the sender's own list is not
            for i in range(min(hp.DRIVES_CAN_CHANNELS, len(buses) // hp.CAN_FIELDS)):
                load, errors = buses[hp.CAN_FIELDS * i], buses[hp.CAN_FIELDS * i + 1]
                if math.isnan(load):
                    break
                while len(self._buses) <= i:
                    self._buses.append(w.subscribe(pm.CAN_BUS.name, multi_id=len(self._buses)).encode)
                w.write(self._buses[i](t, _word(errors), load))

    def write_all(self, arrays: Iterable[DebugFloatArray]) -> None:
        for array in arrays:
            self.write(array)


class ArmLogFile:
    """A ULog file of the arm topics alone (the session's arm.ulg): the same writer and formats as
    flight.ulg. Opens ``path`` now; :meth:`close` is idempotent."""

    def __init__(self, path: str | os.PathLike) -> None:
        self._writer = ULogWriter(path, pm.ARM_FORMATS, info={"sys_name": "ATDM-SITL", "ver_hw": "ATDM_SITL"})
        self.topics = ArmTopics(self._writer)

    def write(self, arrays: Iterable[DebugFloatArray]) -> None:
        if not self._writer.closed:
            self.topics.write_all(arrays)

    def close(self) -> None:
        self._writer.close()
