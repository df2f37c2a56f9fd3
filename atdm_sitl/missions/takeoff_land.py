"""Take off to MIS_TAKEOFF_ALT (or a given altitude), hover, land, wait for the auto-disarm."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from atdm_sitl.missions.common import (
    CONNECT_TIMEOUT_S,
    DEFAULT_URL,
    connected,
    distance_m,
    first_value,
    wait_landed_and_disarmed,
    wait_ready,
)


@dataclass(frozen=True, slots=True)
class TakeoffLandResult:
    takeoff_altitude_m: float
    reached_altitude_m: float
    landed_distance_from_home_m: float


async def fly(
    url: str = DEFAULT_URL,
    *,
    altitude_m: float | None = None,
    hover_s: float = 5.0,
    timeout_s: float = 180.0,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> TakeoffLandResult:
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async with connected(url, connect_timeout_s) as system:
        telemetry, action, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)
        await wait_ready(system, timeout_s)
        if altitude_m is not None:
            await param.set_param_float("MIS_TAKEOFF_ALT", float(altitude_m))
        target = await param.get_param_float("MIS_TAKEOFF_ALT")
        home = await first_value(telemetry.subscribe_home(), timeout_s=timeout_s, what="home position")
        await action.arm()
        await action.takeoff()
        pos = await first_value(
            telemetry.subscribe_position(),
            lambda p: abs(p.relative_altitude_m - target) < 0.5,
            timeout_s=timeout_s,
            what=f"take-off to {target:g} m",
        )
        await asyncio.sleep(hover_s)
        await action.land()
        await wait_landed_and_disarmed(system, timeout_s)
        end = await first_value(telemetry.subscribe_position(), timeout_s=10, what="position")
        return TakeoffLandResult(
            target,
            pos.relative_altitude_m,
            distance_m(home.latitude_deg, home.longitude_deg, end.latitude_deg, end.longitude_deg),
        )


def run(url: str = DEFAULT_URL, **kwargs) -> TakeoffLandResult:
    return asyncio.run(fly(url, **kwargs))
