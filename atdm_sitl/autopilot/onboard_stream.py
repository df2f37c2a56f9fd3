"""The onboard stream: the estimate and the setpoints, to UDP 14030+N, as PX4 SITL's payload link.

PX4 SITL (``ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink``, v1.16) starts an "onboard" MAVLink
instance for a payload computer: ``mavlink start -x -u 14280+N -r 4000 -f -m onboard -o 14030+N``.
Its stream set (``streams_mode_onboard`` in ``src/modules/mavlink/mavlink_main.cpp``) carries
LOCAL_POSITION_NED at 30 Hz, ATTITUDE_QUATERNION at 50 Hz, ATTITUDE_TARGET and
POSITION_TARGET_LOCAL_NED at 10 Hz; PX4 scales every stream of a link down to fit its data rate,
so at 4000 B/s these come a few times a second. It is the one link that streams all four to a port
nobody else binds: the API link (14540+N, the same onboard set at 4 MB/s) is MAVSDK's port, and the
GCS link's 50 Hz streams of them (``mavlink stream -r 50 ... -u 18570+N``) go to 14550, shared by
every instance. The embedded autopilot sends the same four messages to the same port at the
configured rates (its streams are wall-time paced, like the ground link's): the simulator's
recorder listens there (:mod:`atdm_sitl.recording.onboard`) and plots estimate against truth and
the setpoints.

The stream is one-way: nothing is read from the port, and a destination nobody listens on costs a
send that the kernel drops.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from atdm_sitl.autopilot.commands import VehicleStatus
from atdm_sitl.autopilot.mavlink_streams import attitude_target, position_target_local_ned, stream_message
from atdm_sitl.mavlink.codec import mavlink

#: PX4's ``udp_onboard_payload_port_remote`` (px4-rc.mavlink): 14030 + instance.
ONBOARD_PAYLOAD_BASE_PORT = 14030

#: PX4's onboard-mode rates (Hz) of the four messages (``streams_mode_onboard``).
ONBOARD_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
}


def onboard_port(instance: int) -> int:
    return ONBOARD_PAYLOAD_BASE_PORT + instance


class OnboardStream:
    """Which onboard messages are due at a wall time ``now``, built from one status snapshot.

    ``attitude_setpoint()`` returns the controller's attitude setpoint (w, x, y, z) or None; it is
    called from the link thread, only when ATTITUDE_TARGET is due. The thrust sent with it is the
    mean motor command of the telemetry's latest actuator output (0 without one)."""

    def __init__(self, attitude_setpoint: Callable[[], object] = lambda: None) -> None:
        self._attitude_setpoint = attitude_setpoint
        self._intervals_s = {mid: 1.0 / hz for mid, hz in ONBOARD_RATES_HZ.items()}
        self._next_due = dict.fromkeys(self._intervals_s, 0.0)

    def next_due(self) -> float:
        return min(self._next_due.values())

    def due(self, now: float, status: VehicleStatus, telemetry) -> Iterator:
        """The messages due at ``now`` (those with nothing valid to say are skipped until next time)."""
        for mid, due in self._next_due.items():
            if now < due:
                continue
            self._next_due[mid] = max(due + self._intervals_s[mid], now)  # no catch-up bursts
            if mid == mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
                msg = position_target_local_ned(status)
            elif mid == mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET:
                control = telemetry.control
                thrust = float(np.mean(control.motors)) if control is not None else 0.0
                msg = attitude_target(status, self._attitude_setpoint(), thrust)
            else:
                msg = stream_message(mid, status, telemetry)
            if msg is not None:
                yield msg
