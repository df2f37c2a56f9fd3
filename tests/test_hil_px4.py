"""Real PX4 v1.16 SITL flies the plant over the HIL link (needs PX4_SITL_BIN; skipped otherwise).

PX4 boots with the ATDM airframe in a fresh working directory, reports ready (MAVSDK health all ok,
then armable), arms, takes off to 5 m and must hold 5 m within 0.3 m of ground truth for 20 s.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from atdm_sitl.mavlink.hil_protocol import BASE_PORT
from atdm_sitl.mavlink.hil_server import HilServer
from atdm_sitl.plant.plant import Plant
from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
from atdm_sitl.sim.arm_channels import ArmChannelMap
from atdm_sitl.sim.lockstep import LockstepConfig, LockstepLoop
from atdm_sitl.sim.px4_process import Px4Process

PX4_BIN = os.environ.get("PX4_SITL_BIN")
pytestmark = [
    pytest.mark.px4,
    pytest.mark.slow,
    pytest.mark.skipif(not PX4_BIN, reason="set PX4_SITL_BIN to a PX4 v1.16 build/px4_sitl_default/bin/px4"),
]

TAKEOFF_M = 5.0
HOLD_S = 20.0
SETTLE_S = 5.0


def free_px4_instance() -> int:
    """An instance whose HIL TCP port and MAVSDK UDP port are both free."""
    for instance in range(0, 10):
        try:
            with socket.socket() as t, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                t.bind(("127.0.0.1", BASE_PORT + instance))
                u.bind(("127.0.0.1", 14540 + instance))
            return instance
        except OSError:
            continue
    pytest.skip("no free PX4 instance 0..9")


async def fly(instance: int, reached: threading.Event, done: threading.Event) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def first(gen, predicate, timeout_s: float, what: str):
        async def scan():
            async for value in gen:
                if predicate(value):
                    return value

        try:
            return await asyncio.wait_for(scan(), timeout_s)
        except TimeoutError:
            pytest.fail(f"PX4: {what} not within {timeout_s:g} s")

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{14540 + instance}")
        system = await mavsdk.first_autopilot(timeout_s=90.0)
        assert system is not None, "PX4 never sent a heartbeat"
        telemetry, action = TelemetryAsync(system), ActionAsync(system)
        await first(telemetry.subscribe_health_all_ok(), bool, 180.0, "ready (health all ok)")
        # health_all_ok covers sensors, estimates and home only; PX4's arming checks run on top (in
        # v1.16 EKF2's on-ground GPS drift check passes ~35 s after the receiver's cold start, well
        # after the position estimate is ok), so wait for PX4 to report the vehicle armable.
        await first(telemetry.subscribe_health(), lambda h: h.is_armable, 120.0, "armable")
        await asyncio.wait_for(action.set_takeoff_altitude(TAKEOFF_M), 10.0)
        await asyncio.wait_for(action.arm(), 20.0)
        await asyncio.wait_for(action.takeoff(), 20.0)
        await first(
            telemetry.subscribe_position(),
            lambda p: p.relative_altitude_m > TAKEOFF_M - 0.3,
            90.0,
            "reached take-off altitude",
        )
        reached.set()
        # Hover in PX4's take-off hold until the loop thread has recorded settle + hold time.
        await asyncio.wait_for(asyncio.to_thread(done.wait), SETTLE_S + HOLD_S + 60.0)


@pytest.mark.parametrize("restart", [False, True], ids=["fresh", "after_px4_restart"])
def test_px4_arms_takes_off_and_holds_5m(vehicle, tmp_path: Path, restart: bool):
    """``after_px4_restart``: a first PX4 boots into lockstep and is stopped; a second PX4 connects to
    the same, still running plant (whose clock simply continues) and flies."""
    instance = free_px4_instance()
    log = logging.getLogger("test.px4")
    plant = Plant(vehicle, variant="atdm", physics_dt_s=0.001)
    sensors = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(1))
    server = HilServer(BASE_PORT + instance)
    # Real time: MAVSDK's and PX4's link timers run on wall clocks.
    loop = LockstepLoop(
        plant,
        sensors,
        server,
        ArmChannelMap(vehicle),
        speed=1.0,
        config=LockstepConfig(connect_timeout_s=60.0),
        log=log,
    )
    px4 = Px4Process(Path(PX4_BIN), instance, tmp_path / "px4")
    reached, done, stop = threading.Event(), threading.Event(), threading.Event()
    samples: list[tuple[int, float]] = []
    state = {"ticks": 0, "hold_from_us": None, "z0": None}
    errors: list[BaseException] = []

    def should_stop() -> bool:  # runs in the loop thread, once per tick: the only plant access
        state["ticks"] += 1
        if state["ticks"] % 25 == 0:  # 10 Hz of ground truth
            t = plant.truth()
            if state["z0"] is None:
                state["z0"] = float(t.position_ned_m[2])
            samples.append((t.time_us, float(t.position_ned_m[2])))
            if reached.is_set() and state["hold_from_us"] is None:
                state["hold_from_us"] = t.time_us + int(SETTLE_S * 1e6)
            h = state["hold_from_us"]
            if h is not None and t.time_us >= h + HOLD_S * 1e6:
                done.set()
        return stop.is_set()

    def run_loop() -> None:
        try:
            loop.run(600.0, should_stop)
        except BaseException as exc:
            errors.append(exc)

    thread = threading.Thread(target=run_loop, daemon=True)
    thread.start()
    try:
        if restart:
            first = Px4Process(Path(PX4_BIN), instance, tmp_path / "px4_first")
            first.start(log)
            deadline = time.monotonic() + 60.0
            while loop.counters.lockstep_since_us == 0 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert loop.counters.lockstep_since_us > 0, "the first PX4 never reached lockstep"
            time.sleep(5.0)
            assert first.stop(15.0, log) is not None
            state["first_stopped_us"] = samples[-1][0]
        px4.start(log)
        asyncio.run(fly(instance, reached, done))
    finally:
        stop.set()
        thread.join(30.0)
        code = px4.stop(15.0, log)
        server.close()
        print(f"PX4 exit code {code}; console log {px4.console_log}")
    assert not errors, errors
    assert loop.counters.lockstep_ticks > 0
    if restart:
        assert loop.counters.connections == 2 and loop.counters.reconnects == 1
        assert loop.counters.lockstep_since_us > state["first_stopped_us"]  # the clock continued
    z0, h0 = state["z0"], state["hold_from_us"]
    hold = np.array([z for t, z in samples if h0 <= t <= h0 + HOLD_S * 1e6])
    assert len(hold) >= HOLD_S * 10 - 2
    altitude = z0 - hold  # metres above the take-off point, from ground truth
    print(
        f"hold over {HOLD_S:g} s: altitude {altitude.min():.3f}..{altitude.max():.3f} m, "
        f"rms error {np.sqrt(np.mean((altitude - TAKEOFF_M) ** 2)):.3f} m; "
        f"lockstep timeouts {loop.counters.lockstep_timeouts}"
    )
    assert np.all(np.abs(altitude - TAKEOFF_M) <= 0.3), (altitude.min(), altitude.max())


def test_a_px4_session_names_px4s_own_ulog_in_summary_json(vehicle, tmp_path: Path):
    """A real PX4 session flown by the take-off/land mission (PX4 logs while armed): once PX4 has
    stopped, its newest log/YYYY-MM-DD/HH_MM_SS.ulg is DIR/px4.ulg, named in summary.json."""
    from atdm_sitl.missions.takeoff_land import run as takeoff_land
    from atdm_sitl.sim.options import RunOptions
    from atdm_sitl.sim.session import Session

    instance = free_px4_instance()
    out = tmp_path / "run"
    flown: dict = {}

    class FlyOnce:
        def __init__(self) -> None:
            self.done = threading.Event()

        def on_start(self, session) -> None:
            def fly_it() -> None:
                try:
                    flown["result"] = takeoff_land(
                        f"udpin://127.0.0.1:{14540 + instance}", altitude_m=2.0, hover_s=1.0, timeout_s=120.0
                    )
                except BaseException as exc:
                    flown["error"] = exc
                finally:
                    self.done.set()

            threading.Thread(target=fly_it, name="mission", daemon=True).start()

        def should_stop(self) -> bool:
            return self.done.is_set()

    options = RunOptions(
        autopilot="px4",
        out_dir=out,
        instance=instance,
        px4_bin=Path(PX4_BIN),
        speed=1.0,  # MAVSDK's and PX4's link timers run on wall clocks
        duration_s=600.0,
        lockstep=LockstepConfig(connect_timeout_s=60.0),
    )
    with Session(options, vehicle, observers=[FlyOnce()]) as session:
        summary = session.run()
    assert "error" not in flown, flown.get("error")
    assert summary.ended_by == "done" and summary.flight_log == "px4.ulg"
    assert (out / "px4.ulg").read_bytes()[:7] == b"ULog\x01\x12\x35"
    assert json.loads((out / "summary.json").read_text())["flight_log"] == "px4.ulg"
