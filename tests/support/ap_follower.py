"""Test helper (not collected): the lowest-seam stand-in for plant + estimator + controller.

An ideal point mass that tracks the navigator's setpoints (position gain 2/s plus the velocity
feed-forward; the ground at z = 0 stops it) and reports itself as an EstimatorOutput. Used to
exercise the commander/navigator and the ground link without flight dynamics.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from atdm_sitl.autopilot.interfaces import EstimatorHealth, EstimatorOutput, GeoOrigin

ORIGIN = GeoOrigin(47.397742, 8.545594, 488.0)
GOOD = EstimatorHealth(*(True,) * 8)
DT_US = 20_000


class Follower:
    def __init__(self) -> None:
        self.t_us = 1_000_000
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.yaw = 0.0
        self.converged = False
        self.health = GOOD

    def estimate(self) -> EstimatorOutput:
        q = np.array([math.cos(self.yaw / 2), 0.0, 0.0, math.sin(self.yaw / 2)])
        return EstimatorOutput(
            self.t_us,
            self.pos.copy(),
            self.vel.copy(),
            q,
            np.zeros(3),
            np.zeros(3),
            ORIGIN if self.converged else None,
            self.health if self.converged else EstimatorHealth(gyro_ok=True, accel_ok=True),
            self.converged,
            "" if self.converged else "gps: eph 5.0 m > 1.0 m",
        )

    def advance(self, sp) -> None:
        dt = DT_US * 1e-6
        if sp.idle_on_ground:
            self.vel = np.zeros(3)
        else:
            for i in range(3):
                ff = sp.velocity_ned_m_s[i] if math.isfinite(sp.velocity_ned_m_s[i]) else 0.0
                fb = 2.0 * (sp.position_ned_m[i] - self.pos[i]) if math.isfinite(sp.position_ned_m[i]) else 0.0
                self.vel[i] = ff + fb
            if math.isfinite(sp.yaw_rad):
                self.yaw = sp.yaw_rad
        self.pos = self.pos + self.vel * dt
        if self.pos[2] > 0.0:
            self.pos[2] = 0.0
            self.vel = np.zeros(3)
        self.t_us += DT_US


class FlightCoreThread:
    """Steps commander + follower in a thread, ``speedup`` times faster than real time."""

    def __init__(self, commander, vehicle: Follower, speedup: float = 10.0) -> None:
        self.commander, self.vehicle, self.speedup = commander, vehicle, speedup
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            sp = self.commander.step(self.vehicle.estimate())
            self.vehicle.advance(sp)
            time.sleep(DT_US * 1e-6 / self.speedup)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
