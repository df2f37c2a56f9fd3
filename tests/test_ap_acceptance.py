"""Acceptance: unmodified MAVSDK 4 flies the simulated ATDM through the embedded autopilot.

Everything real and in separate processes, over real sockets: the plant and HIL server
(``atdm-sitl run --autopilot external``) and the autopilot (``atdm-sitl autopilot``). The same
MAVSDK scenario runs against real PX4 when ``PX4_SITL_BIN`` is set (``atdm-sitl run --autopilot px4``).

Scenario (docs/mavlink-ground-link.md): connect within 10 s of start; arm refused with a reason before the estimator has
converged; health all OK; arm; take off to MIS_TAKEOFF_ALT; upload a 4-waypoint square (20 m sides,
10 m relative altitude) plus return to launch; start; progress reaches the last item; mission
reported complete; lands within 1 m of home; disarms by itself; parameter get/set round-trips.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support.cli_runs import first_value, run_args, square_mission

from atdm_sitl.autopilot.geo import geo_to_ned
from atdm_sitl.missions.common import start_mission

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionPlan  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.action import ActionError, ActionResult  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

pytestmark = pytest.mark.slow

CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]


def _has_controller() -> bool:
    try:
        from atdm_sitl.autopilot import control, estimation
    except ImportError:
        return False
    return hasattr(control, "Controller") and hasattr(estimation, "Estimator")


class Proc:
    """A child process in its own session; stopped with SIGINT, then SIGKILL, each with a deadline."""

    def __init__(self, args: list[str], log: Path) -> None:
        self.log = log
        self._out = open(log, "wb")
        self.proc = subprocess.Popen(
            args, stdin=subprocess.DEVNULL, stdout=self._out, stderr=subprocess.STDOUT, start_new_session=True
        )

    def stop(self) -> None:
        for sig, wait_s in ((signal.SIGINT, 15.0), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
        self._out.close()


async def connect(instance: int, mav: Mavsdk, started_at: float):
    await mav.add_any_connection(f"udpin://127.0.0.1:{14540 + instance}")
    system = await mav.first_autopilot(timeout_s=10.0)
    assert system is not None and time.monotonic() - started_at < 10.0, "no autopilot within 10 s of start"
    return system


async def refused_before_convergence(system) -> None:
    telemetry, action = TelemetryAsync(system), ActionAsync(system)
    text = asyncio.create_task(
        first_value(
            telemetry.subscribe_status_text(), lambda t: "arm" in t.text.lower() or "preflight" in t.text.lower(), 10
        )
    )
    await asyncio.sleep(0.5)
    with pytest.raises(ActionError) as refused:
        await action.arm()
    assert refused.value.result == ActionResult.COMMAND_DENIED
    assert (await text).text  # the reason, as a STATUSTEXT


async def fly(system, *, check_refusal: bool) -> None:
    telemetry, action = TelemetryAsync(system), ActionAsync(system)
    mission, param = MissionAsync(system), ParamAsync(system)
    if check_refusal:
        health = await first_value(telemetry.subscribe_health())
        if not health.is_armable:
            await refused_before_convergence(system)
    assert await first_value(telemetry.subscribe_health_all_ok(), bool, timeout_s=120)
    await first_value(telemetry.subscribe_health(), lambda h: h.is_armable, timeout_s=60)

    takeoff_alt = await param.get_param_float("MIS_TAKEOFF_ALT")
    await param.set_param_float("MIS_TAKEOFF_ALT", takeoff_alt + 0.5)
    assert await param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(takeoff_alt + 0.5)
    takeoff_alt += 0.5

    home = await first_value(telemetry.subscribe_home())
    await action.arm()
    await action.takeoff()
    await first_value(
        telemetry.subscribe_position(), lambda p: abs(p.relative_altitude_m - takeoff_alt) < 0.5, timeout_s=120
    )
    await first_value(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, timeout_s=60)

    await mission.set_return_to_launch_after_mission(True)
    await mission.upload_mission(MissionPlan(square_mission(home.latitude_deg, home.longitude_deg)))
    await start_mission(system)  # PX4 validates an upload asynchronously: retry until it is in Mission
    last = await first_value(
        mission.subscribe_mission_progress(), lambda p: p.total > 0 and p.current >= p.total - 1, timeout_s=300
    )
    assert last.total == 4
    finished = False
    deadline = time.monotonic() + 300
    while not finished and time.monotonic() < deadline:
        finished = await mission.is_mission_finished()
        await asyncio.sleep(0.5)
    assert finished
    await first_value(telemetry.subscribe_armed(), lambda a: not a, timeout_s=300)
    pos = await first_value(telemetry.subscribe_position())
    north, east = geo_to_ned(home.latitude_deg, home.longitude_deg, pos.latitude_deg, pos.longitude_deg)
    print(f"landed {math.hypot(north, east):.2f} m from home")
    assert math.hypot(north, east) < 1.0, f"landed {math.hypot(north, east):.2f} m from home"


@pytest.mark.skipif(not _has_controller(), reason="needs atdm_sitl.autopilot.estimation and .control")
def test_embedded_autopilot_flies_the_square_mission(tmp_path):
    instance = 7
    started_at = time.monotonic()
    autopilot = Proc(CLI + ["autopilot", "--instance", str(instance), "--verbose"], tmp_path / "autopilot.log")
    plant = None
    try:

        async def scenario():
            nonlocal plant
            config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(config) as mav:
                system = await connect(instance, mav, started_at)
                # No simulator yet, so no sensor data: the refusal is certain and has a reason.
                await refused_before_convergence(system)
                plant = Proc(
                    CLI + run_args("external", instance, 900, tmp_path / "run"),
                    tmp_path / "plant.log",
                )
                await fly(system, check_refusal=False)

        asyncio.run(asyncio.wait_for(scenario(), 900))
    finally:
        if plant is not None:
            plant.stop()
        autopilot.stop()


@pytest.mark.px4
@pytest.mark.skipif(not os.environ.get("PX4_SITL_BIN"), reason="PX4_SITL_BIN not set")
def test_px4_flies_the_same_scenario(tmp_path):
    instance = 8
    started_at = time.monotonic()
    session = Proc(
        CLI + run_args("px4", instance, 900, tmp_path / "run", "--px4-bin", os.environ["PX4_SITL_BIN"]),
        tmp_path / "run.log",
    )
    try:

        async def scenario():
            config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
            async with Mavsdk(config) as mav:
                system = await connect(instance, mav, started_at)
                await fly(system, check_refusal=True)

        asyncio.run(asyncio.wait_for(scenario(), 900))
    finally:
        session.stop()
