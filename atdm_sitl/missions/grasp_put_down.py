"""The aerial grasp's guarded put-down: the VEHICLE lowers the held object with the hand vertical
until it stalls on the surface, a press tells a seat from a stall in the air, the drives' reports
confirm the hand is level, then the press comes off and the gripper opens (:func:`put_down`).

The arm holds its NOMINAL posture throughout: the IK-compensated search of the pick tilted the hand
by up to 25 deg there, and a box released beyond 31 deg falls on its side (the tuning's put-down
fields say where each number comes from).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time

import numpy as np

from atdm_sitl.missions.common import MissionError
from atdm_sitl.missions.grasp_link import joint_move
from atdm_sitl.missions.grasp_tracker import ArmTracker
from atdm_sitl.missions.grasp_tuning import CLOSED, OPEN

log = logging.getLogger(__name__)


async def put_down(
    tracker: ArmTracker, set_hover, start_hover: np.ndarray, end_hover: np.ndarray, *, timeout_s: float = 90.0
) -> tuple[np.ndarray, np.ndarray] | None:
    """Lower the held object onto the surface below it, check it is seated and the hand level,
    open the gripper (the guarded put-down). The arm holds nominal_angles_rad (hand vertical: the
    object stands on its bottom, not on an edge); the VEHICLE settles at ``start_hover`` (settle_s)
    and goes down towards ``end_hover`` at put_down_speed_m_s of simulation time (put_down_lead_m)
    until it stalls (stall_s); a press (seat_press_m) tells a seat from a stall in the air, which
    lowers on (at most put_down_attempts). Level: the hand's tilt from the drives' reports within
    level_tol_rad (else the posture is commanded again). The press is taken off and the gripper
    opens. Every decision is on simulation-time-stamped telemetry
    (:attr:`PoseFeed.position_time_us`), not on counts of this loop's ticks. Returns (the tips where
    the drives and the estimate put them at the seat, the hover setpoint then); None when
    ``end_hover`` was reached without a seat."""
    feed, arm, geo, tune = tracker.feed, tracker.arm, tracker.geo, tracker.tuning
    period = 1.0 / tune.arm_rate_hz
    deadline = time.monotonic() + timeout_s
    await joint_move(arm, tune.nominal_rad, CLOSED, 0.2, tune.arm_rate_hz)
    sp = np.array(start_hover, dtype=float)
    await set_hover(sp)
    sent_z = float(sp[2])

    def tips_target() -> np.ndarray:
        return geo.tip_ned(tune.nominal_rad, sp, feed.r_ned_frd)

    async def samples():
        """(simulation time in s, estimated down in m) at every new position, until the deadline."""
        last = feed.position_time_us
        while True:
            if time.monotonic() > deadline:
                raise MissionError(
                    f"the put-down towards {np.round(end_hover, 3).tolist()} did not finish in {timeout_s:g} s"
                )
            await asyncio.sleep(period)
            if feed.position_time_us != last:
                last = feed.position_time_us
                tracker.record("track", tips_target())
                yield last * 1e-6, float(feed.position_ned_m[2])

    async def settle(span_s: float, drift_m: float, max_s: float) -> None:
        """Until the estimate moved less than drift_m over span_s of simulation time (at most max_s)."""
        window: list[tuple[float, float]] = []
        first = None
        async for t_s, z in samples():
            first = t_s if first is None else first
            window.append((t_s, z))
            while len(window) > 2 and window[1][0] <= t_s - span_s:
                window.pop(0)
            zs = [w[1] for w in window]
            if window[0][0] <= t_s - span_s and max(zs) - min(zs) < drift_m:
                return
            if t_s - first > max_s:
                log.warning("put-down: the vehicle did not settle within %.0f s (simulation time)", max_s)
                return

    log.info(
        "put-down: settle at %s, then down to %s at %.1f cm/s (simulation time), the arm at its nominal posture",
        np.round(start_hover, 3).tolist(),
        np.round(end_hover, 3).tolist(),
        tune.put_down_speed_m_s * 100,
    )
    await settle(tune.settle_s, tune.settle_drift_m, tune.settle_max_s)
    offset0 = float(sp[2] - feed.position_ned_m[2])  # the vehicle's own standing error
    stalls = 0
    while True:
        window: list[tuple[float, float, float]] = []  # (t_s, estimate down, setpoint lead beyond offset0)
        t_prev = None
        stalled = False
        async for t_s, z in samples():
            if t_prev is not None:
                sp[2] = min(
                    sp[2] + tune.put_down_speed_m_s * (t_s - t_prev), z + offset0 + tune.put_down_lead_m, end_hover[2]
                )
            t_prev = t_s
            if abs(sp[2] - sent_z) >= tune.hover_step_m or sp[2] >= end_hover[2] > sent_z:
                sent_z = float(sp[2])
                await set_hover(sp)
            window.append((t_s, z, sp[2] - z - offset0))
            while len(window) > 2 and window[1][0] <= t_s - tune.stall_s:
                window.pop(0)
            if (
                window[0][0] <= t_s - tune.stall_s
                and all(g >= tune.stall_gap_m for _, _, g in window)
                and z - window[0][1] < tune.stall_descent_m
            ):
                stalled = True
                break
            if sp[2] >= end_hover[2] and z + offset0 >= end_hover[2] - tune.stall_gap_m:
                break
        if not stalled:
            return None
        stalls += 1
        arm.state = await asyncio.to_thread(arm.ctl.read)
        touch = tracker.tips_ned()
        z_stall = float(feed.position_ned_m[2])
        tracker.record("stall", tips_target())
        # Seated? Press a little further: a seated object holds the vehicle up.
        sp[2] = max(sp[2], z_stall + offset0 + tune.seat_press_m)
        sent_z = float(sp[2])
        await set_hover(sp)
        t0 = None
        z_max = z_stall
        async for t_s, z in samples():
            t0 = t_s if t0 is None else t0
            z_max = max(z_max, z)
            if t_s - t0 >= tune.seat_s:
                break
        if z_max - z_stall < tune.seat_sink_m:
            log.info(
                "put-down: seated at %s (pressed %.1f cm for %.1f s, the vehicle sank %.1f cm)",
                np.round(touch, 3).tolist(),
                (sp[2] - z_stall - offset0) * 100,
                tune.seat_s,
                (z_max - z_stall) * 100,
            )
            break
        log.warning(
            "put-down: stalled but not seated (pressed, the vehicle sank %.1f cm); lowering on",
            (z_max - z_stall) * 100,
        )
        if stalls >= tune.put_down_attempts:
            raise MissionError(f"the put-down found no seat in {stalls} stalls")
    # Level? The drives hold the nominal posture unless one was pushed off it or faulted.
    for _ in range(3):
        arm.state = await asyncio.to_thread(arm.ctl.read)
        tilt = geo.hand_tilt_rad(np.asarray(arm.state.angles_rad, dtype=float))
        if tilt <= tune.level_tol_rad:
            break
        log.warning("put-down: the hand is %.1f deg off vertical; its posture again", math.degrees(tilt))
        arm.state = await asyncio.to_thread(arm.command, tune.nominal_rad, CLOSED, timeout_s=2.0)
    else:
        raise MissionError(
            f"the hand stays {math.degrees(tilt):.1f} deg off vertical: the object would be set down on its edge"
        )
    tracker.record("seated", tips_target())
    log.info("put-down: level (hand %.1f deg off vertical); opening", math.degrees(tilt))
    # The press off before the fingers let go (the vehicle holds where the seated object holds it):
    # pressing on, it dropped 3.5 cm onto the open fingers' tips, 10-14 N on the pedestal (measured).
    # After several presses the controller had wound up to ~17 N on the hand: let it unwind.
    sp[2] = float(feed.position_ned_m[2]) + offset0
    await set_hover(sp)
    await settle(tune.release_settle_s, tune.settle_drift_m, 2 * tune.release_settle_s)
    await joint_move(arm, tune.nominal_rad, OPEN, 1.5, tune.arm_rate_hz)
    arm.state = await asyncio.to_thread(arm.ctl.read)
    tracker.record("opened", tips_target())
    # The open hand up and clear of the object by the ARM before the vehicle moves: unloaded, the
    # vehicle lurched 10 cm forward as it climbed and the low hand swept the box over (measured,
    # seed 0 beside two busy processes).
    clear_rad, _ = geo.solve(
        geo.tip_body_frd(tune.nominal_rad) - np.array([0.0, 0.0, tune.release_clear_m]),
        np.zeros(3),
        np.eye(3),
        tune.nominal_rad,
        iterations=60,
    )
    await joint_move(arm, clear_rad, OPEN, 1.0, tune.arm_rate_hz)
    return touch, sp.copy()
