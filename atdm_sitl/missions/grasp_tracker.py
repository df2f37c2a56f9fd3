"""The aerial grasp's arm loop: :class:`ArmTracker` keeps the finger tips on a target in the
scenario's frame while the vehicle hovers (IK on the estimated pose, through the CAN arm), moves
them, and runs the vertical search by touch (:meth:`ArmTracker.descend`); :class:`TraceSample` is
what it records of every tick. The put-down is :mod:`.grasp_put_down`.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass

import numpy as np

from atdm_sitl.arm.mounted import MountedArm
from atdm_sitl.can.arm import ArmBlockedError
from atdm_sitl.missions.common import MissionError
from atdm_sitl.missions.grasp_link import CanArm, PoseFeed
from atdm_sitl.missions.grasp_tuning import GraspTuning

log = logging.getLogger(__name__)

#: Wall seconds over which ArmTracker.sim_rate is measured.
RATE_WINDOW_S = 5.0
#: The slowest simulation the drive waits stretch for (a tenth of real time): beyond it a wait
#: would be as good as none.
MIN_SIM_RATE = 0.1


def _mm(ned_m: np.ndarray) -> list[float]:
    """A position as the log shows it: to the millimetre."""
    return np.round(ned_m, 3).tolist()


def _move(start_ned: np.ndarray, end_ned: np.ndarray, duration_s: float) -> str:
    """A straight move as the log shows it."""
    return f"{_mm(start_ned)} -> {_mm(end_ned)} in {duration_s:.1f} s"


@dataclass(frozen=True, slots=True)
class TraceSample:
    """One tick of the arm loop as the script saw it (for comparison with the plant's truth offline:
    bench/grasp_decomposition.py). ``time_us``: the autopilot's time stamp of the attitude in use
    (simulation time in lockstep)."""

    time_us: int
    # "track" every tick; "touch" where a search by touch stopped; "closed" after closing; in the
    # put-down "stall" (the vehicle stopped following), "seated", "opened"
    event: str
    position_ned_m: np.ndarray  # the estimate (scenario frame)
    quat_wxyz_ned_frd: np.ndarray  # the estimated attitude as received (before use_estimated_tilt)
    angles_rad: np.ndarray  # th1..th4 as the drives report them
    command_rad: np.ndarray  # th1..th4 as last commanded (the IK's output)
    gripper_opening: float
    tip_target_ned_m: np.ndarray


class ArmTracker:
    """The arm compensation loop: keeps the finger tips on a target in the scenario's frame while the
    vehicle hovers, by IK on the estimated pose at arm_rate_hz, through the CAN arm."""

    def __init__(
        self,
        arm: CanArm,
        geo: MountedArm,
        feed: PoseFeed,
        tuning: GraspTuning,
        trace: list[TraceSample] | None = None,
    ) -> None:
        self.arm, self.geo, self.feed = arm, geo, feed
        self.tuning = tuning
        self.trace = trace
        self._last_solve = time.monotonic()
        # (wall s, autopilot s) of the attitude samples seen: how fast simulated time runs here.
        self._clock: list[tuple[float, float]] = []

    def sim_rate(self) -> float:
        """Simulated seconds per wall second over the last RATE_WINDOW_S of wall time (1.0 until
        known). The drives run on simulation time; a wait for them measured in wall time is that
        much shorter in their time where the simulation runs slower than real time."""
        now, sim = time.monotonic(), self.feed.attitude_time_us * 1e-6
        if sim > 0 and (not self._clock or sim > self._clock[-1][1]):
            self._clock.append((now, sim))
        while len(self._clock) > 2 and now - self._clock[1][0] > RATE_WINDOW_S:
            self._clock.pop(0)
        if len(self._clock) < 2 or now - self._clock[0][0] < 0.5:
            return 1.0
        (w0, s0), (w1, s1) = self._clock[0], self._clock[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else 1.0

    def drive_wait_s(self, sim_s: float) -> float:
        """A wall-clock wait that gives the drives ``sim_s`` of their (simulated) time: longer where
        the simulation runs slower than real time, never shorter than ``sim_s``."""
        return sim_s / min(1.0, max(MIN_SIM_RATE, self.sim_rate()))

    def record(self, event: str, target_ned: np.ndarray) -> None:
        """Append what the script sees now to the trace (when one was given)."""
        if self.trace is None:
            return
        f, st = self.feed, self.arm.state
        self.trace.append(
            TraceSample(
                int(f.attitude_time_us),
                event,
                f.position_ned_m.copy(),
                f.quat_wxyz.copy(),
                np.array(st.angles_rad, dtype=float),
                self.arm.q[:4].copy(),
                float(st.gripper_opening),
                np.array(target_ned, dtype=float),
            )
        )

    def tips_ned(self) -> np.ndarray:
        """Where the tips are: the drives' joint state and the estimated pose."""
        return self.geo.tip_ned(self.arm.state.angles_rad, self.feed.position_ned_m, self.feed.r_ned_frd)

    def _solve(self, target: np.ndarray, seed: np.ndarray) -> np.ndarray:
        tune = self.tuning
        now = time.monotonic()
        dt = min(tune.max_tick_s, now - self._last_solve)
        self._last_solve = now
        th, _ = self.geo.solve(target, self.feed.position_ned_m, self.feed.r_ned_frd, seed)
        if not self.tuning.comfortable(th):
            # The other branch (near the straight arm): start again from the nominal posture; if that
            # too lands there, hold the previous angles rather than swing the hand through the object.
            th, _ = self.geo.solve(target, self.feed.position_ned_m, self.feed.r_ned_frd, tune.nominal_rad)
            if not self.tuning.comfortable(th):
                return seed
        # No jumps: the drives follow at most max_joint_rate_rad_s of any joint.
        step = tune.max_joint_rate_rad_s * dt
        return seed + np.clip(th - seed, -step, step)

    async def move(
        self,
        start_ned: np.ndarray,
        end_ned: np.ndarray,
        gripper: float | tuple[float, float],
        duration_s: float,
        *,
        hover_ned: np.ndarray | None = None,
        timeout_s: float = 60.0,
        vehicle_down_ref_m: float | None = None,
        tips_within_m: float | None = None,
    ) -> None:
        """Move the tips from start to end (scenario frame) in duration_s of progress, compensating the
        vehicle's motion. Progress advances only while the vehicle is within descend_within_m of
        ``hover_ned`` (when given). ArmBlockedError when the drives do not follow (a contact).

        ``vehicle_down_ref_m``: the vehicle's estimated down when start/end were taken; the tips' height
        then follows the vehicle's estimate (compensated horizontally only): on the pedestal the hand
        props the vehicle, whose height estimate drifted 1.5-2 cm off the truth within the few seconds
        of a close, and holding the tips at a height by that estimate lifted them 2-4.6 cm off the
        pedestal while the fingers closed: they squeezed the box's top and pushed it out (measured,
        seed 0).

        ``tips_within_m``: progress also waits while the tips (the drives' reports and the estimate)
        are further than this from the target horizontally, for at most gate_max_s in all: the close
        starts only with the hand over the object. (With the script's loop slowed by a loaded machine
        the compensation lags the hover's wander: the hand stood 3-4 cm behind the box, as the script
        saw, for the first 1.5 s of a close, and the finger pushed the box away: measured, seed 24
        beside two busy processes.)"""
        tune = self.tuning
        period = 1.0 / tune.arm_rate_hz
        g0, g1 = gripper if isinstance(gripper, tuple) else (gripper, gripper)
        last = time.monotonic()
        deadline = last + timeout_s
        progress_s = 0.0
        blocked = 0
        seed = self.arm.q[:4].copy()
        gated_s = 0.0
        log.info(
            "arm: tips %s, gripper %.2f; vehicle at %s (autopilot time %.2f s)",
            _move(start_ned, end_ned, duration_s),
            g1,
            _mm(self.feed.position_ned_m),
            self.feed.attitude_time_us * 1e-6,
        )
        while True:
            now = time.monotonic()
            if now > deadline:
                raise MissionError(
                    f"the vehicle did not stay within {tune.descend_within_m} m of its hover point "
                    f"long enough to move the arm in {timeout_s:g} s"
                )
            off = 0.0 if hover_ned is None else float(np.linalg.norm((self.feed.position_ned_m - hover_ned)[:2]))
            ahead = start_ned + (end_ned - start_ned) * (min(1.0, progress_s / duration_s) if duration_s > 0 else 1.0)
            behind = 0.0 if tips_within_m is None else float(np.linalg.norm((self.tips_ned() - ahead)[:2]))
            if off < tune.descend_within_m and (tips_within_m is None or behind < tips_within_m):
                progress_s += now - last
            elif off < tune.descend_within_m:
                gated_s += now - last
                if gated_s > tune.gate_max_s:
                    log.warning(
                        "arm: the tips stayed %.1f cm from the target for %.0f s; going on",
                        behind * 100,
                        tune.gate_max_s,
                    )
                    tips_within_m = None
            last = now
            s = min(1.0, progress_s / duration_s) if duration_s > 0 else 1.0
            target = start_ned + (end_ned - start_ned) * s
            if vehicle_down_ref_m is not None:
                target = target + np.array([0.0, 0.0, float(self.feed.position_ned_m[2]) - vehicle_down_ref_m])
            th = self._solve(target, seed)
            try:
                wait = self.drive_wait_s(2.0)
                await asyncio.to_thread(self.arm.command, th, g0 + (g1 - g0) * s, timeout_s=wait)
                blocked = 0
            except ArmBlockedError:
                # Behind (a fast wander) or held: read where it is and go on; three in a row is a fault.
                blocked += 1
                if blocked >= 3:
                    raise
                self.arm.state = await asyncio.to_thread(self.arm.ctl.read)
            seed = th
            self.record("track", target)
            if s >= 1.0:
                return
            await asyncio.sleep(max(0.0, period - (time.monotonic() - now)))

    def contact_lift_m(self, commanded_rad: np.ndarray) -> float:
        """How far (m, up) the tips the drives report are above the tips they were commanded to: a
        contact holds the hand up while the motors, behind their stiff tendons, stall short of their
        targets. Unlike the distance to the IK's target it does not count the IK's own shortfall (a
        target beyond the arm's reach from the present hover)."""
        r, p = self.feed.r_ned_frd, self.feed.position_ned_m
        return float(self.geo.tip_ned(commanded_rad, p, r)[2] - self.geo.tip_ned(self.arm.state.angles_rad, p, r)[2])

    async def descend(
        self,
        set_hover,
        xy_ned: np.ndarray,
        tip_offset_ned: np.ndarray,
        start_hover: np.ndarray,
        end_hover: np.ndarray,
        gripper: float,
        *,
        speed_m_s: float | None = None,
        timeout_s: float = 60.0,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The vertical search by touch, carried by the VEHICLE: its hover setpoint goes from
        ``start_hover`` to ``end_hover`` at ``speed_m_s`` (a new goto every hover_step_m) while the arm
        keeps the tips at ``tip_offset_ned`` below the setpoint, over ``xy_ned``, compensating the
        hover's wander by IK on the estimated pose. The arm so stays near its nominal posture, inside
        its reach (from a fixed hover the tips go only ~+-5 cm up or down: an arm-only search over
        the altitude estimate's error saturated the IK at the wrist limit and put the tips 3-8 cm
        short, measured with bench/grasp_decomposition.py). Stops at the first contact
        (:meth:`contact_lift_m` > contact_lift_m, or the tips contact_short_m above their target,
        on contact_ticks ticks in a row): returns (tips
        where the drives report them, the hover setpoint then); None when ``end_hover`` was reached.
        ``speed_m_s`` defaults to the tuning's descent_speed_m_s."""
        tune = self.tuning
        speed_m_s = tune.descent_speed_m_s if speed_m_s is None else speed_m_s
        period = 1.0 / tune.arm_rate_hz
        length = float(np.linalg.norm(end_hover - start_hover))
        duration_s = max(length / speed_m_s, period)
        t0 = time.monotonic()
        deadline = t0 + max(timeout_s, 3 * duration_s)
        seed = self.arm.q[:4].copy()
        sent = start_hover.copy()
        hits = 0
        log.info("descent: hover %s, tips %s below it", _move(start_hover, end_hover, duration_s), _mm(tip_offset_ned))
        await set_hover(sent)
        progress_s, last = 0.0, t0
        while True:
            now = time.monotonic()
            if now > deadline:
                raise MissionError(f"the descent to {_mm(end_hover)} did not finish in time")
            off = float(np.linalg.norm((self.feed.position_ned_m - sent)[:2]))
            if off < tune.descend_within_m:
                progress_s += now - last
            last = now
            s = min(1.0, progress_s / duration_s)
            hover = start_hover + (end_hover - start_hover) * s
            if float(np.linalg.norm(hover - sent)) >= tune.hover_step_m or (
                s >= 1.0 and not np.array_equal(hover, sent)
            ):
                sent = hover
                await set_hover(sent)
            target = np.array([xy_ned[0], xy_ned[1], (hover + tip_offset_ned)[2]])
            th = self._solve(target, seed)
            blocked = False
            try:
                # blocked_s of the drives' time (a loaded machine's slow simulation stretches it).
                wait = self.drive_wait_s(tune.blocked_s)
                await asyncio.to_thread(self.arm.command, th, gripper, timeout_s=wait)
            except ArmBlockedError:
                self.arm.state = await asyncio.to_thread(self.arm.ctl.read)
                blocked = True
            seed = th
            lift = self.contact_lift_m(th)
            at = self.tips_ned()
            short = float(target[2] - at[2])
            self.record("track", target)
            # A drive held (still behind after blocked_s) is a contact when the tips are held up at
            # all; alone it is not (on a loaded machine the drives lag that long now and then,
            # measured: a false touch 10 cm above the pedestal, the tips 6 mm BELOW their target).
            held = blocked and max(lift, short) > tune.contact_blocked_m
            hits = (
                tune.contact_ticks
                if held
                else hits + 1
                if lift > tune.contact_lift_m or short > tune.contact_short_m
                else 0
            )
            if blocked:
                log.info(
                    "descent: a drive lagged %.1f s (tips %.1f cm above the command, %.1f cm above the target)",
                    tune.blocked_s,
                    lift * 100,
                    short * 100,
                )
            if hits >= tune.contact_ticks:
                log.info(
                    "descent: contact at %s (hand %.1f cm above its command, %.1f cm above its target), hover %s",
                    _mm(at),
                    lift * 100,
                    short * 100,
                    _mm(sent),
                )
                self.arm.q[:4] = self.arm.state.angles_rad  # hold where the arm is, not where it was sent
                # The vehicle hovers where it is now (propped by the arm, above its setpoint), pressing
                # pick_press_m: left at the setpoint it sank onto the hand as the push eased, and the IK
                # swung the arm to its limits to compensate (measured: tips 6 cm off, the grasp at the
                # object's top); set exactly where it was, it climbed 4-6 cm past it while the fingers
                # closed (its controller wound up while propped) and the hand, held at the vehicle's
                # height (fly()), closed above the box (measured, seed 0).
                sent = np.array([sent[0], sent[1], self.feed.position_ned_m[2] + tune.pick_press_m])
                await set_hover(sent)
                self.record("touch", target)
                return at, sent
            if s >= 1.0:
                return None
            await asyncio.sleep(max(0.0, period - (time.monotonic() - now)))

    async def hold(
        self,
        tip_ned: np.ndarray,
        gripper: float | tuple[float, float],
        duration_s: float,
        *,
        vehicle_down_ref_m: float | None = None,
    ) -> None:
        await self.move(tip_ned, tip_ned, gripper, duration_s, vehicle_down_ref_m=vehicle_down_ref_m)
