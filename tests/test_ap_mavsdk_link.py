"""The ground link against REAL MAVSDK 4.x (native binding): connection, heartbeat flight modes,
health, arming refusal with a reason, parameters, mission upload/download/clear, and a mission
flown end to end by the commander/navigator.

The flight dynamics are replaced at the lowest seam by an ideal setpoint follower (tests/support/ap_follower.py)
stepping the real Commander in a thread; the ground link runs in its own thread, as in the app.
Each test uses its own instance number (UDP 14540+N) so tests never share ports.
"""

from __future__ import annotations

import asyncio
import contextlib
import math

import pytest
from support.ap_follower import ORIGIN, FlightCoreThread, Follower
from support.cli_runs import first_value, square_mission

from atdm_sitl.autopilot.commander import Commander
from atdm_sitl.autopilot.geo import ned_to_geo
from atdm_sitl.autopilot.ground_link import API_BASE_PORT, GroundLink
from atdm_sitl.autopilot.interfaces import ParamSpec
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionPlan  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.action import ActionError, ActionResult  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402

#: A contributed integer parameter, as the control package would declare one.
EXTRA = (ParamSpec("MC_AIRMODE", 0, kind="int", min_value=0, max_value=2, description="test int"),)


class Vehicle:
    """Commander + follower + ground link for one instance."""

    def __init__(self, instance: int, speedup: float = 10.0) -> None:
        self.instance = instance
        self.params = ParamStore(NAVIGATION_PARAMS + EXTRA)
        self.commander = Commander(self.params)
        self.follower = Follower()
        self.core = FlightCoreThread(self.commander, self.follower, speedup)
        self.link = GroundLink(instance, self.commander, self.params)

    def __enter__(self):
        self.core.__enter__()
        self.link.start()
        return self

    def __exit__(self, *exc):
        self.link.close()
        self.core.__exit__()


async def connect(instance: int, mav: Mavsdk):
    await mav.add_any_connection(f"udpin://127.0.0.1:{API_BASE_PORT + instance}")
    system = await mav.first_autopilot(timeout_s=10.0)
    assert system is not None, "no autopilot within 10 s"
    return system


@contextlib.asynccontextmanager
async def ready_to_fly(vehicle: Vehicle):
    """A ground station on ``vehicle`` once its estimate has converged and MAVSDK reports health all
    OK: the system with its telemetry and action plugins."""
    async with Mavsdk(gcs_config()) as mav:
        system = await connect(vehicle.instance, mav)
        telemetry, action = TelemetryAsync(system), ActionAsync(system)
        vehicle.follower.converged = True
        await first_value(telemetry.subscribe_health_all_ok(), bool)
        yield system, telemetry, action


def gcs_config():
    return Configuration.create_with_component_type(ComponentType.GROUND_STATION)


def run(coro, timeout_s: float = 60.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def test_connect_health_arming_refused_then_takeoff_land_disarm():
    async def scenario(vehicle: Vehicle):
        async with Mavsdk(gcs_config()) as mav:
            system = await connect(vehicle.instance, mav)
            telemetry, action = TelemetryAsync(system), ActionAsync(system)
            assert await first_value(telemetry.subscribe_flight_mode()) == FlightMode.HOLD
            health = await first_value(telemetry.subscribe_health())
            assert health.is_gyrometer_calibration_ok and not health.is_armable
            assert not health.is_global_position_ok
            # Subscribe before arming: the STATUSTEXT comes with the refusal.
            text_task = asyncio.create_task(
                first_value(telemetry.subscribe_status_text(), lambda t: "Arming denied" in t.text)
            )
            await asyncio.sleep(0.5)
            with pytest.raises(ActionError) as refused:
                await action.arm()
            assert refused.value.result == ActionResult.COMMAND_DENIED
            text = await text_task
            assert "eph" in text.text  # the estimator's reason, verbatim

            vehicle.follower.converged = True
            assert await first_value(telemetry.subscribe_health_all_ok(), bool)
            assert (await first_value(telemetry.subscribe_health(), lambda h: h.is_armable)).is_home_position_ok
            await action.arm()
            assert await first_value(telemetry.subscribe_armed(), bool)
            assert await action.get_takeoff_altitude() == pytest.approx(2.5)
            # MAVSDK hands out landed-state updates at 1 Hz unless asked for more, and the take-off
            # (2.5 m at 3x real time) can fall between two of them: ask for 10 Hz, as a ground station
            # watching a short state does (SET_MESSAGE_INTERVAL on EXTENDED_SYS_STATE).
            await telemetry.set_rate_landed_state(10.0)
            taking_off = asyncio.create_task(
                first_value(telemetry.subscribe_landed_state(), lambda s: s == LandedState.TAKING_OFF)
            )
            await asyncio.sleep(0.3)
            await action.takeoff()
            await taking_off
            await first_value(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 20)
            assert await first_value(telemetry.subscribe_in_air())
            pos = await first_value(telemetry.subscribe_position())
            assert pos.relative_altitude_m == pytest.approx(2.5, abs=0.8)
            assert pos.latitude_deg == pytest.approx(ORIGIN.lat_deg, abs=1e-6)
            with pytest.raises(ActionError) as denied:
                await action.disarm()
            assert denied.value.result == ActionResult.COMMAND_DENIED
            await action.land()
            await first_value(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.LAND)
            await first_value(telemetry.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 20)
            await first_value(telemetry.subscribe_armed(), lambda a: not a, 20)

    with Vehicle(21, speedup=3.0) as vehicle:  # COM_DISARM_PRFLT (10 s sim) must outlast the MAVSDK calls
        run(scenario(vehicle))
        assert vehicle.link.stats.commands.get(400, 0) >= 2


def test_param_get_set_round_trip_float_and_int():
    async def scenario(vehicle: Vehicle):
        async with Mavsdk(gcs_config()) as mav:
            system = await connect(vehicle.instance, mav)
            param = ParamAsync(system)
            assert await param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
            await param.set_param_float("MIS_TAKEOFF_ALT", 4.0)
            assert await param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(4.0)
            assert vehicle.params.get("MIS_TAKEOFF_ALT") == pytest.approx(4.0)
            await param.set_param_int("MC_AIRMODE", 2)  # bytewise INT32
            assert await param.get_param_int("MC_AIRMODE") == 2
            assert vehicle.params.get("MC_AIRMODE") == 2.0
            all_params = await param.get_all_params()
            names = {p.name for p in all_params.float_params} | {p.name for p in all_params.int_params}
            assert names == set(vehicle.params.names())
            with pytest.raises(Exception):
                await param.get_param_int("MIS_TAKEOFF_ALT")  # wrong type is reported, not coerced
            action = ActionAsync(system)
            await action.set_takeoff_altitude(3.5)
            assert vehicle.params.get("MIS_TAKEOFF_ALT") == pytest.approx(3.5)

    with Vehicle(22) as vehicle:
        run(scenario(vehicle))


def test_mission_upload_download_clear_round_trip():
    async def scenario(vehicle: Vehicle):
        async with Mavsdk(gcs_config()) as mav:
            system = await connect(vehicle.instance, mav)
            mission = MissionAsync(system)
            await mission.set_return_to_launch_after_mission(True)
            items = square_mission(ORIGIN.lat_deg, ORIGIN.lon_deg)
            await mission.upload_mission(MissionPlan(items))
            plan = vehicle.link._mission.plan
            commands = [i.command for i in plan.items]
            assert commands.count(16) == 4 and commands[-1] == 20
            downloaded = await mission.download_mission()
            assert len(downloaded.mission_items) == 4
            for sent, got in zip(items, downloaded.mission_items):
                assert got.latitude_deg == pytest.approx(sent.latitude_deg, abs=1e-7)
                assert got.longitude_deg == pytest.approx(sent.longitude_deg, abs=1e-7)
                assert got.relative_altitude_m == pytest.approx(10.0)
            progress = await first_value(mission.subscribe_mission_progress())
            assert progress.total == 4
            await mission.clear_mission()
            assert vehicle.link._mission.plan.items == ()
            assert len((await mission.download_mission()).mission_items) == 0

    with Vehicle(23) as vehicle:
        run(scenario(vehicle))


def test_mission_flown_to_completion_then_rtl_lands_home_and_disarms():
    async def scenario(vehicle: Vehicle):
        async with ready_to_fly(vehicle) as (system, telemetry, action):
            mission = MissionAsync(system)
            await mission.set_return_to_launch_after_mission(True)
            await mission.upload_mission(MissionPlan(square_mission(ORIGIN.lat_deg, ORIGIN.lon_deg)))
            await action.arm()
            await mission.start_mission()
            await first_value(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.MISSION)
            last = await first_value(mission.subscribe_mission_progress(), lambda p: p.current == p.total, 40)
            assert last.total == 4 and await mission.is_mission_finished()
            await first_value(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH)
            await first_value(telemetry.subscribe_armed(), lambda a: not a, 40)
            home = await first_value(telemetry.subscribe_home())
            pos = await first_value(telemetry.subscribe_position())
            north, east = (vehicle.follower.pos[0], vehicle.follower.pos[1])
            assert math.hypot(north, east) < 1.0
            assert pos.latitude_deg == pytest.approx(home.latitude_deg, abs=1e-5)

    with Vehicle(24, speedup=20.0) as vehicle:
        run(scenario(vehicle), timeout_s=120)


def test_offboard_position_then_body_velocity():
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw, VelocityBodyYawspeed

    async def scenario(vehicle: Vehicle):
        async with ready_to_fly(vehicle) as (system, telemetry, action):
            offboard = OffboardAsync(system)
            await action.arm()
            await offboard.set_position_ned(PositionNedYaw(2.0, 1.0, -3.0, 90.0))
            await offboard.start()
            await first_value(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD)
            await first_value(
                telemetry.subscribe_position_velocity_ned(),
                lambda pv: abs(pv.position.down_m + 3.0) < 0.1 and abs(pv.position.north_m - 2.0) < 0.1,
            )
            assert await first_value(telemetry.subscribe_in_air())
            heading = await first_value(telemetry.subscribe_heading())
            assert heading.heading_deg == pytest.approx(90.0, abs=1.0)
            # Forward at 1 m/s while facing east = east in NED.
            await offboard.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
            pv = await first_value(telemetry.subscribe_position_velocity_ned(), lambda pv: pv.velocity.east_m_s > 0.9)
            assert abs(pv.velocity.north_m_s) < 0.1
            await offboard.stop()
            await first_value(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)

    with Vehicle(25, speedup=5.0) as vehicle:
        run(scenario(vehicle))


def test_posctl_sticks_take_off_fly_forward_hold_and_land():
    from mavsdk.asyncio.plugins.manual_control import ManualControlAsync

    async def scenario(vehicle: Vehicle):
        async with ready_to_fly(vehicle) as (system, telemetry, action):
            manual = ManualControlAsync(system)
            sticks = [0.0, 0.0, 0.5, 0.0]

            async def stream():  # MANUAL_CONTROL at 20 Hz, as a joystick would send it
                while True:
                    await manual.set_manual_control_input(*sticks)
                    await asyncio.sleep(0.05)

            streamer = asyncio.create_task(stream())
            try:
                await asyncio.sleep(0.3)
                await action.arm()
                await manual.start_position_control()
                await first_value(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.POSCTL)
                sticks[2] = 0.9  # throttle up: take off and climb
                await first_value(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 3.0)
                assert await first_value(telemetry.subscribe_in_air())
                sticks[2], sticks[0] = 0.5, 1.0  # hold altitude, full forward (heading north)
                pv = await first_value(
                    telemetry.subscribe_position_velocity_ned(), lambda pv: pv.velocity.north_m_s > 4.0
                )
                assert abs(pv.velocity.down_m_s) < 0.2
                sticks[0] = 0.0  # centred: stop and hold
                await first_value(
                    telemetry.subscribe_position_velocity_ned(),
                    lambda pv: math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s) < 0.05,
                )
                sticks[2] = 0.1  # throttle down: descend, touch down, auto-disarm
                await first_value(telemetry.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND, 30)
                await first_value(telemetry.subscribe_armed(), lambda a: not a, 30)
            finally:
                streamer.cancel()

    with Vehicle(26, speedup=5.0) as vehicle:
        run(scenario(vehicle))


def test_goto_location_then_return_to_launch():
    async def scenario(vehicle: Vehicle):
        async with ready_to_fly(vehicle) as (system, telemetry, action):
            await action.arm()
            await action.takeoff()
            await first_value(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 20)
            lat, lon = ned_to_geo(ORIGIN.lat_deg, ORIGIN.lon_deg, 8.0, -6.0)
            await action.goto_location(lat, lon, ORIGIN.alt_msl_m + 5.0, 0.0)
            await first_value(
                telemetry.subscribe_position_velocity_ned(),
                lambda pv: (
                    math.hypot(pv.position.north_m - 8.0, pv.position.east_m + 6.0) < 0.1
                    and abs(pv.position.down_m + 5.0) < 0.1
                ),
                30,
            )
            await action.return_to_launch()
            await first_value(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH)
            await first_value(telemetry.subscribe_armed(), lambda a: not a, 60)
            assert math.hypot(vehicle.follower.pos[0], vehicle.follower.pos[1]) < 1.0

    with Vehicle(27, speedup=20.0) as vehicle:
        run(scenario(vehicle), timeout_s=90)
