"""The aerial grasp's links to the vehicle: the arm over CAN (:class:`CanArm`), the estimated pose
from MAVSDK telemetry (:class:`PoseFeed`), hover setpoints (:func:`set_hover`, :func:`goto`), the RTK
height set-up (:func:`height_on_rtk`) and straight joint-space moves (:func:`joint_move`).

Poses are in the scenario's frame: local NED relative to home on the GROUND; the autopilot's relative
altitude is that of the vehicle's centre of mass, which rests ``resting_height_m`` above the ground
at home, so world down = -(relative altitude + resting height).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import time
from pathlib import Path

import numpy as np

from atdm_sitl.can.arm import INNFOS_ROLES
from atdm_sitl.errors import UsageError
from atdm_sitl.missions.common import MissionError, first_value, offset
from atdm_sitl.missions.grasp_tuning import GraspTuning
from atdm_sitl.rotations import to_matrix, yaw_matrix

log = logging.getLogger(__name__)


class CanArm:
    """The arm's host side over the run's buses (``buses.json``): one socketcand client per CAN
    channel with an :class:`InnfosDriver`, the TTL pty with a :class:`DynamixelDriver`, and the
    :class:`ArmController` on top (its ``approach`` turns every target into a trajectory that
    respects the drives' 1 R step rule from their PRESENT positions)."""

    def __init__(self, vehicle, buses_json: Path, *, timeout_s: float = 0.1, arm: str = "atdm") -> None:
        import can

        from atdm_sitl.can.arm import ArmController
        from atdm_sitl.can.drivers.dynamixel import DynamixelDriver
        from atdm_sitl.can.drivers.innfos import InnfosDriver

        try:
            buses = json.loads(Path(buses_json).read_text(encoding="utf-8"))
            ep, devices = buses["socketcand"], buses["devices"]
            tty = buses["ptys"][devices["gripper"]["bus"]]
        except (OSError, ValueError, KeyError) as exc:
            raise UsageError(f"{buses_json}: not a buses.json of atdm-sitl run --can ({exc})") from exc
        self._buses: list = []
        self.dxl = None
        try:
            drivers = {}
            for role in INNFOS_ROLES:
                ch = devices[role]["bus"]
                if ch not in drivers:
                    # tcp_tune: TCP_NODELAY. Without it a setpoint and the request behind it meet Nagle and
                    # delayed ACK: ~50 ms per cycle instead of ~1 ms (measured).
                    bus = can.Bus(interface="socketcand", host=ep["host"], port=ep["port"], channel=ch, tcp_tune=True)
                    self._buses.append(bus)
                    drivers[ch] = InnfosDriver(bus, timeout_s=timeout_s, retries=3)
            # retries: the SDK waits 34 ms for a status; on a loaded machine the simulator (which
            # answers in simulation time) stalls longer now and then (a flight ended on a lost status).
            self.dxl = DynamixelDriver(tty, retries=8)
            innfos = {r: drivers[devices[r]["bus"]] for r in INNFOS_ROLES}
            shafts = None
            if arm == "serial":  # the comparison arm: its drives turn the joints
                from atdm_sitl.arm.serial_shafts import SerialShafts

                shafts = SerialShafts.from_vehicle(vehicle)
            self.ctl = ArmController(vehicle, innfos, self.dxl, transmission=shafts)
            self.ctl.configure()
            self.state = self.ctl.read()  # the last joint state the drives and servos reported
            self.q = np.append(self.state.angles_rad, self.state.gripper_opening)  # the last command
        except BaseException:
            self.close()
            raise

    def command(self, angles_rad: np.ndarray, gripper_opening: float, *, timeout_s: float = 10.0):
        """Move to (th1..th4, gripper opening); the joint state read in the last cycle. LimitError when
        the target is not reachable, ArmBlockedError when not reached within ``timeout_s``."""
        target = np.append(np.asarray(angles_rad, dtype=float), gripper_opening)
        self.state = self.ctl.approach(target, timeout_s=timeout_s)
        self.q = target
        return self.state

    def drive_lag_r(self) -> float:
        """How far the drive furthest behind the last target is (motor R), from the last replies."""
        return self.ctl.lag_r(self.q)

    def close(self) -> None:
        if self.dxl is not None:
            self.dxl.close()
        for bus in self._buses:
            bus.shutdown()
        self._buses.clear()


def _received(value: np.ndarray | None, stream: str) -> np.ndarray:
    if value is None:
        raise MissionError(f"no {stream} telemetry yet (PoseFeed.ready() waits for it)")
    return value


class PoseFeed:
    """The latest estimated pose from telemetry (background tasks), in the scenario's frame."""

    def __init__(self, telemetry, home, resting_height_m: float, *, use_estimated_tilt: bool = False) -> None:
        self._t, self._home, self._h0 = telemetry, home, resting_height_m
        self._tilt = use_estimated_tilt
        # None until the first message of each stream (ready() waits for them).
        self._position_ned_m: np.ndarray | None = None
        self._r_ned_frd: np.ndarray | None = None
        self._quat_wxyz: np.ndarray | None = None
        self.attitude_time_us = 0  # the autopilot's time stamp of the attitude in use
        #: Simulation time of the latest position (us): MAVSDK's Position carries no time stamp, so it is
        #: the latest attitude's (that stream runs at 50 Hz, the position's at 20 Hz, both in wall time:
        #: within ~20 ms of wall clock, a few tens of ms of simulation time at the usual 2-4x real time).
        self.position_time_us = 0
        self._tasks: list[asyncio.Task] = []

    @property
    def position_ned_m(self) -> np.ndarray:
        """The latest estimated position (scenario frame)."""
        return _received(self._position_ned_m, "position")

    @property
    def r_ned_frd(self) -> np.ndarray:
        """The latest attitude in use (FRD -> NED; heading only unless use_estimated_tilt)."""
        return _received(self._r_ned_frd, "attitude")

    @property
    def quat_wxyz(self) -> np.ndarray:
        """The latest estimated attitude as received (FRD -> NED)."""
        return _received(self._quat_wxyz, "attitude")

    def start(self) -> None:
        self._tasks = [asyncio.create_task(self._positions()), asyncio.create_task(self._attitudes())]

    async def _positions(self) -> None:
        from atdm_sitl.autopilot.geo import geo_to_ned

        async for p in self._t.subscribe_position():
            n, e = geo_to_ned(self._home.latitude_deg, self._home.longitude_deg, p.latitude_deg, p.longitude_deg)
            self._position_ned_m = np.array([n, e, -(p.relative_altitude_m + self._h0)])
            self.position_time_us = self.attitude_time_us

    async def _attitudes(self) -> None:
        async for q in self._t.subscribe_attitude_quaternion():
            self._quat_wxyz = np.array([q.w, q.x, q.y, q.z])
            r = to_matrix(self._quat_wxyz)
            if not self._tilt:  # heading only: see fly()'s use_estimated_tilt
                r = yaw_matrix(math.atan2(r[1, 0], r[0, 0]))
            self._r_ned_frd = r
            self.attitude_time_us = q.timestamp_us

    async def ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while self._position_ned_m is None or self._r_ned_frd is None:
            if time.monotonic() > deadline:
                raise MissionError(f"no position/attitude telemetry within {timeout_s:g} s")
            await asyncio.sleep(0.05)

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)


# ------------------------------------------------------------------------------------- the flight


async def set_hover(action, home, point_ned: np.ndarray, yaw_deg: float, resting_height_m: float) -> None:
    """goto_location to a scenario-frame point (the setpoint only: returns once it is accepted)."""
    lat, lon = offset(home.latitude_deg, home.longitude_deg, float(point_ned[0]), float(point_ned[1]))
    alt = home.absolute_altitude_m + (-float(point_ned[2]) - resting_height_m)
    await action.goto_location(lat, lon, alt, yaw_deg)


async def goto(
    action,
    feed: PoseFeed,
    home,
    point_ned: np.ndarray,
    yaw_deg: float,
    resting_height_m: float,
    *,
    tolerance_m: float,
    timeout_s: float,
    settle_s: float,
) -> None:
    """goto_location to a scenario-frame point, then wait until within tolerance for settle_s."""
    log.info("goto %s (scenario NED)", np.round(point_ned, 3).tolist())
    await set_hover(action, home, point_ned, yaw_deg, resting_height_m)
    deadline = time.monotonic() + timeout_s
    inside_since = None
    while True:
        now = time.monotonic()
        if now > deadline:
            raise MissionError(
                f"did not hold {np.round(point_ned, 2).tolist()} within {tolerance_m} m "
                f"in {timeout_s:g} s (at {np.round(feed.position_ned_m, 2).tolist()})"
            )
        if float(np.linalg.norm(feed.position_ned_m - point_ned)) < tolerance_m:
            inside_since = inside_since or now
            if now - inside_since >= settle_s:
                return
        else:
            inside_since = None
        await asyncio.sleep(0.05)


async def height_on_rtk(telemetry, param, timeout_s: float, tuning: GraspTuning) -> None:
    """Switch the height reference to GPS when the receiver reports an RTK fix (before arming)."""
    from mavsdk.asyncio.plugins.telemetry import FixType

    info = await first_value(telemetry.subscribe_gps_info(), timeout_s=timeout_s, what="GPS info")
    if info.fix_type not in (FixType.RTK_FIXED, FixType.RTK_FLOAT):
        return
    await param.set_param_int("EKF2_HGT_REF", 1)
    await param.set_param_float("EKF2_GPS_P_NOISE", tuning.rtk_gps_p_noise_m)
    await asyncio.sleep(tuning.rtk_settle_s)  # the height settles on the new reference on the ground


async def joint_move(arm: CanArm, angles: np.ndarray, gripper: float, duration_s: float, rate_hz: float) -> None:
    """A straight joint-space move (no compensation) at ``rate_hz``: stow and unstow."""
    period = 1.0 / rate_hz
    start = arm.q.copy()
    goal = np.append(np.asarray(angles, dtype=float), gripper)
    n = max(1, round(duration_s * rate_hz))
    for k in range(1, n + 1):
        q = start + (goal - start) * (k / n)
        await asyncio.to_thread(arm.command, q[:4], float(q[4]))
        await asyncio.sleep(period)
