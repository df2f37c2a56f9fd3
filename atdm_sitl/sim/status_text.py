"""The simulator's own voice on the ground link: STATUSTEXT over UDP to the vehicle's ground ports.

The flight stack talks to MAVSDK on 127.0.0.1:14540+N and to a ground station on 127.0.0.1:14550+N
(:mod:`atdm_sitl.autopilot.ground_link`; PX4 SITL uses the same ports). What only the simulator
knows (a cable broke, the flight stack went silent) goes to both, as STATUSTEXT from a component
of its own on the simulated vehicle: system id N+1 (the vehicle's, as the flight stack's own
messages carry) and the simulator's component id (``LockstepConfig.component_id``). QGroundControl
shows a vehicle's STATUSTEXTs whichever component sends them, and MAVSDK's ``telemetry.status_text``
reports them with the flight stack's own.

No HEARTBEAT is sent: the component only speaks when something went wrong, and a heartbeat from
it before the flight stack's first one would make MAVSDK discover the vehicle without its
autopilot. The frames are the project's MAVLink codec's (pure encoding); this class only owns the
socket. UDP to a port nobody listens on is not an error: a notice nobody hears is dropped.
"""

from __future__ import annotations

import socket

from atdm_sitl.autopilot.ground_link import API_BASE_PORT, GCS_BASE_PORT
from atdm_sitl.mavlink.codec import MavCodec, mavlink

#: STATUSTEXT.text holds 50 characters (MAVLink); longer texts are cut.
STATUSTEXT_LEN = 50
SEVERITY_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
SEVERITY_WARNING = mavlink.MAV_SEVERITY_WARNING


def ground_ports(instance: int) -> tuple[int, int]:
    """(MAVSDK's API port, the ground station's port) of vehicle instance N: 14540+N, 14550+N."""
    return API_BASE_PORT + instance, GCS_BASE_PORT + instance


class StatusTextSender:
    """Sends STATUSTEXT to 127.0.0.1 on the instance's API and GCS ports; a context manager that
    closes its socket. ``sent`` counts the notices that left the socket."""

    def __init__(self, instance: int, component_id: int, *, host: str = "127.0.0.1") -> None:
        self.targets = tuple((host, port) for port in ground_ports(instance))
        self._codec = MavCodec(instance + 1, component_id)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, 0))
        self._sock.setblocking(False)
        self.sent = 0

    @property
    def address(self) -> tuple[str, int]:
        """Where the notices come from (the receiver sees this source address)."""
        return self._sock.getsockname()

    def encode(self, severity: int, text: str) -> bytes:
        """The STATUSTEXT frame of ``text`` (cut to 50 characters, ASCII; anything else replaced)."""
        payload = text.encode("ascii", "replace")[:STATUSTEXT_LEN]
        return self._codec.encode(mavlink.MAVLink_statustext_message(severity, payload))

    def send(self, severity: int, text: str) -> None:
        frame = self.encode(severity, text)
        for target in self.targets:
            try:
                self._sock.sendto(frame, target)
            except OSError:  # a full buffer or an ICMP error from an earlier send: the notice is dropped
                continue
        self.sent += 1

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> StatusTextSender:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
