#!/usr/bin/env python3
"""Take off, hover, land and wait for the auto-disarm — MAVSDK 4 (native API).

Works unchanged against the embedded autopilot (`atdm-sitl run`) and real PX4 SITL:

    python tools/takeoff_land.py --url udpin://127.0.0.1:14540 --altitude 5

Ends with one line: the result (exit 0), or why the mission failed (stderr, exit 1).
"""

from __future__ import annotations

from atdm_sitl.missions.common import add_deadlines, landed_from_home, script_main, script_parser
from atdm_sitl.missions.takeoff_land import run

__all__ = ["main", "run"]


def main(argv: list[str] | None = None) -> int:
    ap = script_parser(__doc__)
    ap.add_argument("--altitude", type=float, default=None, help="take-off altitude in m (default: MIS_TAKEOFF_ALT)")
    ap.add_argument("--hover", type=float, default=5.0, help="hover time in s (default %(default)s)")
    add_deadlines(ap, 180.0, "each step")
    args = ap.parse_args(argv)

    def fly() -> str:
        result = run(
            args.url,
            altitude_m=args.altitude,
            hover_s=args.hover,
            timeout_s=args.timeout,
            connect_timeout_s=args.connect_timeout,
        )
        took_off = f"took off to {result.reached_altitude_m:.2f} m (target {result.takeoff_altitude_m:.2f} m)"
        return f"{took_off}, {landed_from_home(result.landed_distance_from_home_m)}"

    return script_main(ap.prog, fly)


if __name__ == "__main__":
    raise SystemExit(main())
