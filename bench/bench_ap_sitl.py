"""Benchmark: full SITL with the embedded autopilot (issue 5): plant and autopilot in separate
processes over real sockets, MAVSDK flying, sim seconds per wall second over a hover.

Starts ``atdm-sitl autopilot`` and ``atdm-sitl run --autopilot external``, arms and takes off with
MAVSDK, then reads the autopilot's clock (ATTITUDE.time_boot_ms is simulation time) on the ground
station port 14550+N while the vehicle hovers for ``--hover`` simulated seconds. Prints the
real-time factor of the hover (target >= 20x), the estimated horizontal drift, and the machine load
(the figure depends on it: 2 shared cores here).

    .venv/bin/python bench/bench_ap_sitl.py [--hover 60] [--instance 12]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]


def start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(CLI + args, stdin=subprocess.DEVNULL, stdout=open(log, "wb"), stderr=subprocess.STDOUT,
                            start_new_session=True)


def stop(proc: subprocess.Popen) -> None:
    for sig, wait_s in ((signal.SIGINT, 15.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, sig)
            proc.wait(timeout=wait_s)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            continue


def hover_clock(instance: int, hover_s: float, deadline_s: float) -> tuple[float, float, float]:
    """(sim seconds, wall seconds, max horizontal drift of the estimate in m) over the hover."""
    from atdm_sitl.mavlink.codec import MavCodec

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 14550 + instance))
    sock.settimeout(1.0)
    codec = MavCodec(255, 191)
    first = None
    start_xy = None
    drift = 0.0
    end = time.monotonic() + deadline_s
    try:
        while time.monotonic() < end:
            try:
                data, _ = sock.recvfrom(65535)
            except TimeoutError:
                continue
            now = time.monotonic()
            for msg in codec.decode(data):
                if msg.get_type() == "LOCAL_POSITION_NED":
                    if start_xy is None:
                        start_xy = (msg.x, msg.y)
                    drift = max(drift, math.hypot(msg.x - start_xy[0], msg.y - start_xy[1]))
                if msg.get_type() != "ATTITUDE":
                    continue
                t_sim = msg.time_boot_ms * 1e-3
                if first is None:
                    first = (t_sim, now)
                elif t_sim - first[0] >= hover_s:
                    return t_sim - first[0], now - first[1], drift
    finally:
        sock.close()
    raise TimeoutError("the hover did not complete in time")


async def take_off(instance: int) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.telemetry import FlightMode

    async def first(gen, pred):
        async for v in gen:
            if pred(v):
                return v

    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mav:
        await mav.add_any_connection(f"udpin://127.0.0.1:{14540 + instance}")
        system = await mav.first_autopilot(timeout_s=10.0)
        telemetry, action = TelemetryAsync(system), ActionAsync(system)
        await asyncio.wait_for(first(telemetry.subscribe_health_all_ok(), bool), 120)
        await asyncio.wait_for(first(telemetry.subscribe_health(), lambda h: h.is_armable), 60)
        await action.arm()
        await action.takeoff()
        await asyncio.wait_for(first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD), 120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hover", type=float, default=60.0, help="simulated seconds of hover to time")
    parser.add_argument("--instance", type=int, default=12)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        autopilot = start(["autopilot", "--instance", str(args.instance)], tmp / "autopilot.log")
        plant = start(["run", "--autopilot", "external", "--instance", str(args.instance), "--duration", "100000",
                       "--out", str(tmp / "run")], tmp / "plant.log")
        try:
            asyncio.run(take_off(args.instance))
            sim_s, wall_s, drift_m = hover_clock(args.instance, args.hover, deadline_s=args.hover * 10 + 60)
        finally:
            stop(plant)
            stop(autopilot)
    load1, _, _ = os.getloadavg()
    print(f"hover: {sim_s:.1f} sim s in {wall_s:.1f} wall s = {sim_s / wall_s:.2f}x real time (target >= 20x)")
    print(f"estimated horizontal drift during the hover: {drift_m:.3f} m")
    print(f"load average {load1:.2f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
