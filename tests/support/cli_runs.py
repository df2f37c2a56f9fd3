"""The ``atdm-sitl run`` command lines the tests start, and waiting on a MAVSDK stream."""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path

from atdm_sitl.campaign.ports import lease_instance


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


@contextlib.contextmanager
def leased_instance(instances: range = range(60, 100)):
    """A vehicle instance of the CLI's 0..99 whose ports no other leasing run on this host uses
    (atdm_sitl.campaign.ports), held for the ``with`` block."""
    with lease_instance(instances, deadline_s=120.0) as lease:
        yield lease.instance
