"""The flight stack's onboard MAVLink stream, read for the recorder: its estimate and setpoints.

PX4 SITL sends an onboard-mode stream to UDP 14030+N (its payload link; see
:mod:`atdm_sitl.autopilot.onboard_stream`, which gives the embedded autopilot the same), with
LOCAL_POSITION_NED and ATTITUDE_QUATERNION (the estimate), POSITION_TARGET_LOCAL_NED and
ATTITUDE_TARGET (the setpoints). :class:`OnboardListener` binds that port on 127.0.0.1 and, on each
:meth:`~OnboardListener.poll`, reads at most a few datagrams without blocking and hands what they
say to the recorder, on the flight stack's clock (``time_boot_ms``: in lockstep the simulation's),
in the frames the truth is plotted in (NED; attitude NED to FRD).

Only the vehicle's own system id (instance + 1, PX4's ``MAV_SYS_ID`` in SITL) is read: another
vehicle sending to the same port is ignored.
"""

from __future__ import annotations

import logging
import socket

from atdm_sitl.autopilot.onboard_stream import onboard_port
from atdm_sitl.mavlink.codec import MavCodec

#: Datagrams read per poll at most: the stream is ~100 messages per wall second and polls come at
#: the recorder's rate of sim time, so a few per poll keep up while bounding the work of one tick.
MAX_DATAGRAMS_PER_POLL = 8
#: Our identity on the link (a companion computer's component; we never send).
_LISTENER_SYSID, _LISTENER_COMPID = 255, 191


class OnboardListener:
    """A non-blocking reader of UDP 14030+N. :meth:`open` returns None (and logs why) when the port
    is taken, so a recording goes on without the flight stack's view rather than failing."""

    def __init__(self, instance: int, host: str = "127.0.0.1") -> None:
        self.port = onboard_port(instance)
        self.system_id = instance + 1
        self._codec = MavCodec(_LISTENER_SYSID, _LISTENER_COMPID)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, self.port))
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        self.messages = 0

    @classmethod
    def open(cls, instance: int, log: logging.Logger) -> OnboardListener | None:
        try:
            return cls(instance)
        except OSError as exc:
            log.warning(
                "recording: onboard stream port %d unavailable (%s): no estimate or setpoints",
                onboard_port(instance),
                exc,
            )
            return None

    def poll(self, recorder, now_us: int) -> int:
        """Read what arrived (at most :data:`MAX_DATAGRAMS_PER_POLL` datagrams) and log it; returns
        the number of messages logged."""
        n = 0
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data = self._sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue
            for msg in self._codec.decode(data):
                if msg.get_srcSystem() == self.system_id and self._log(recorder, msg, now_us):
                    n += 1
        self.messages += n
        return n

    @staticmethod
    def _log(recorder, msg, now_us: int) -> bool:
        # The flight stack's clock, unless it is ahead of the plant's (a free-running peer): then now.
        t = msg.time_boot_ms * 1000 if hasattr(msg, "time_boot_ms") else now_us
        if not 0 < t <= now_us:
            t = now_us
        name = msg.get_type()
        if name == "LOCAL_POSITION_NED":
            recorder.log_estimate(t, position_ned_m=(msg.x, msg.y, msg.z))
        elif name == "ATTITUDE_QUATERNION":
            recorder.log_estimate(t, quat_ned_frd=(msg.q1, msg.q2, msg.q3, msg.q4))
        elif name == "POSITION_TARGET_LOCAL_NED":
            recorder.log_setpoint(t, position_ned_m=(msg.x, msg.y, msg.z))
        elif name == "ATTITUDE_TARGET":
            recorder.log_setpoint(t, quat_ned_frd=tuple(msg.q))
        else:
            return False
        return True

    def close(self) -> None:
        self._sock.close()
