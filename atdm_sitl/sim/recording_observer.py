"""The recorder's session observer: what a session's recording learns besides the plant's samples.

:class:`RecordingObserver` is a :class:`~atdm_sitl.sim.session.SessionObserver` (by its hooks) that
the session puts first when it records. It reads the lockstep loop (arming, the flight stack's arm
channels, link metrics), the CAN rig (:mod:`.can_feed`) and the flight stack's onboard stream
(:mod:`.onboard`), and logs them through the recorder, on the simulation thread.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from atdm_sitl.mavlink.hil_protocol import CONTROL_CHANNELS
from atdm_sitl.sim.arm_channels import JOINT_CHANNELS

#: The onboard stream is read every this much sim time: the recorder's 50 Hz sample grid.
ONBOARD_POLL_US = 20_000


class RecordingObserver:
    """The recorder of a session and what it learns from the link: a sample per tick (the recorder
    decimates), arming changes as events, the arm targets of the flight stack's arm channels when
    they change (in ``--can`` runs the host's commands over the buses move the arm, these stay what
    the flight stack asked), the lockstep metrics once per simulated second; with ``can``, the
    drives and buses (:class:`~atdm_sitl.sim.can_feed.CanFeed`); with ``onboard``, the flight
    stack's estimate and setpoints (:class:`~atdm_sitl.recording.onboard.OnboardListener`), read
    every :data:`ONBOARD_POLL_US` of sim time."""

    def __init__(self, recorder, loop, wall_start_s: Callable[[], float], *, can=None, onboard=None) -> None:
        self.rec, self.loop, self._wall_start_s = recorder, loop, wall_start_s
        self._armed: bool | None = None
        self._next_link_us = 0
        self._can = None
        if can is not None:  # the CAN extra is there: the session built its rig
            from atdm_sitl.sim.can_feed import CanFeed

            self._can = CanFeed(can)
        self._onboard = onboard
        self._next_onboard_us = 0
        self._idle_controls = np.zeros(CONTROL_CHANNELS)  # what the loop actuates before any reply
        self._last_controls: np.ndarray | None = None
        self._arm_key = b""
        self._arm_targets: np.ndarray | None = None

    def on_tick(self, plant) -> None:
        rec, t = self.rec, plant.time_us
        rec.sample(plant)
        controls = self.loop.latest_controls
        armed = None if controls is None else controls.armed
        if armed != self._armed:
            if armed is not None:
                rec.log_event(t, "INFO", "armed" if armed else "disarmed")
            self._armed = armed
        u = self._idle_controls if controls is None else controls.controls
        if u is not self._last_controls:
            self._last_controls = u
            key = u[JOINT_CHANNELS].tobytes()
            if key != self._arm_key:  # the channels changed; the targets may not (NaN and 0 both stow)
                self._arm_key = key
                targets = self.loop.channels.joint_targets(u[JOINT_CHANNELS])
                if self._arm_targets is None or not np.array_equal(targets, self._arm_targets):
                    self._arm_targets = targets
                    rec.log_arm_targets(t, targets)
        if self._can is not None:
            self._can.poll(rec, t)
        if self._onboard is not None and t >= self._next_onboard_us:
            self._next_onboard_us = t + ONBOARD_POLL_US
            self._onboard.poll(rec, t)
        if t >= self._next_link_us:
            wall = time.monotonic() - self._wall_start_s()
            c = self.loop.counters
            rec.log_link(t, (t * 1e-6) / wall if wall > 0 else 0.0, c.lockstep_timeouts)
            self._next_link_us = t + 1_000_000
