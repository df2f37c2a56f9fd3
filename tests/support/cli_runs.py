"""The ``atdm-sitl run`` command lines the tests start, waiting on a MAVSDK stream, and the square
mission the MAVSDK tests upload."""

from __future__ import annotations

import asyncio
import contextlib
import math
import sys
from pathlib import Path

from atdm_sitl.autopilot.geo import ned_to_geo
from atdm_sitl.campaign.ports import lease_instance
from atdm_sitl.sim.lockstep import LockstepConfig
from atdm_sitl.sim.options import RunOptions

#: ``atdm-sitl`` as a subprocess, from the interpreter running the tests.
CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]


def external_run(
    out_dir: Path, instance: int, duration_s: float, connect_timeout_s: float = 30.0, **more
) -> RunOptions:
    """What ``run --autopilot external --instance N --duration S --out DIR`` runs, for a
    :class:`~atdm_sitl.sim.session.Session` in the test's process: waiting ``connect_timeout_s`` for
    the flight stack (a scripted peer, PX4); ``more``: other RunOptions fields."""
    lockstep = LockstepConfig(connect_timeout_s=connect_timeout_s)
    return RunOptions(
        autopilot="external", out_dir=out_dir, instance=instance, duration_s=duration_s, lockstep=lockstep, **more
    )


def run_args(autopilot: str, instance: int, duration_s: float | str, out: Path, *extra: str) -> list[str]:
    """``run --speed max --autopilot AUTOPILOT --instance N --duration S --out DIR`` plus ``extra``
    before ``--out`` (as fast as lockstep allows: ``run`` alone paces at real time, for people)."""
    return [
        "run",
        "--speed",
        "max",
        "--autopilot",
        autopilot,
        "--instance",
        str(instance),
        "--duration",
        str(duration_s),
        *extra,
        "--out",
        str(out),
    ]


async def first_value(gen, predicate=lambda v: True, timeout_s: float = 10.0):
    """The first value of an async stream (a MAVSDK subscription) that satisfies ``predicate``."""

    async def scan():
        async for value in gen:
            if predicate(value):
                return value

    return await asyncio.wait_for(scan(), timeout_s)


def square_mission(lat0_deg: float, lon0_deg: float, side_m: float = 20.0, alt_m: float = 10.0) -> list:
    """A MAVSDK mission: the corners of a square north then east of (lat0, lon0), ending there, at
    ``alt_m`` above home, 5 m/s, stopping at each corner (mavsdk imported here: the tests skip
    without it)."""
    from mavsdk.asyncio.plugins.mission import MissionItem

    items = []
    for n, e in [(side_m, 0.0), (side_m, side_m), (0.0, side_m), (0.0, 0.0)]:
        lat, lon = ned_to_geo(lat0_deg, lon0_deg, n, e)
        items.append(
            MissionItem(
                latitude_deg=lat,
                longitude_deg=lon,
                relative_altitude_m=alt_m,
                speed_m_s=5.0,
                is_fly_through=False,
                acceptance_radius_m=1.0,
                loiter_time_s=0.0,
                yaw_deg=math.nan,
            )
        )
    return items


@contextlib.contextmanager
def leased_instance(instances: range = range(60, 100)):
    """A vehicle instance of the CLI's 0..99 whose ports no other leasing run on this host uses
    (atdm_sitl.campaign.ports), held for the ``with`` block."""
    with lease_instance(instances, deadline_s=120.0) as lease:
        yield lease.instance
