#!/usr/bin/env python3
"""Take off, hover, land and wait for the auto-disarm — MAVSDK 4 (native API).

Works unchanged against the embedded autopilot (`atdm-sitl run`) and real PX4 SITL:

    python tools/takeoff_land.py --url udpin://127.0.0.1:14540 --altitude 5

Ends with one line: the result (exit 0), or why the mission failed (stderr, exit 1).
"""

from __future__ import annotations

import argparse

from atdm_sitl.missions.common import CONNECT_TIMEOUT_S, DEFAULT_URL, script_main
from atdm_sitl.missions.takeoff_land import TakeoffLandResult
from atdm_sitl.missions.takeoff_land import run as _run


def run(
    url: str = DEFAULT_URL,
    altitude_m: float | None = None,
    hover_s: float = 5.0,
    timeout_s: float = 180.0,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> TakeoffLandResult:
    return _run(url, altitude_m=altitude_m, hover_s=hover_s, timeout_s=timeout_s, connect_timeout_s=connect_timeout_s)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default=DEFAULT_URL, help="MAVSDK connection URL (default %(default)s)")
    ap.add_argument("--altitude", type=float, default=None, help="take-off altitude in m (default: MIS_TAKEOFF_ALT)")
    ap.add_argument("--hover", type=float, default=5.0, help="hover time in s (default %(default)s)")
    ap.add_argument("--timeout", type=float, default=180.0, help="deadline of each step in s (default %(default)s)")
    ap.add_argument(
        "--connect-timeout",
        type=float,
        default=CONNECT_TIMEOUT_S,
        help="how long to wait for an autopilot on --url, in s (default %(default)s)",
    )
    args = ap.parse_args(argv)

    def fly() -> str:
        result = run(args.url, args.altitude, args.hover, args.timeout, args.connect_timeout)
        return (
            f"took off to {result.reached_altitude_m:.2f} m (target {result.takeoff_altitude_m:.2f} m), "
            f"landed {result.landed_distance_from_home_m:.2f} m from home"
        )

    return script_main(ap.prog, fly)


if __name__ == "__main__":
    raise SystemExit(main())
