#!/usr/bin/env python3
"""Fly a survey mission (waypoints from a CSV file or a square of a given side), then return to
launch — MAVSDK 4 (native API). Works unchanged against the embedded autopilot and real PX4 SITL:

    python tools/survey_mission.py --url udpin://127.0.0.1:14540 --square 20 --altitude 10
    python tools/survey_mission.py --waypoints my_survey.csv     # header: north_m,east_m,altitude_m

Ends with one line: the result (exit 0), or why the mission failed (stderr, exit 1).
"""

from __future__ import annotations

from pathlib import Path

from atdm_sitl.missions.common import add_deadlines, landed_from_home, script_main, script_parser
from atdm_sitl.missions.survey import read_waypoints, run, square

__all__ = ["main", "run"]


def main(argv: list[str] | None = None) -> int:
    ap = script_parser(__doc__)
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--waypoints", type=Path, help="CSV file with north_m,east_m,altitude_m (relative to home)")
    src.add_argument("--square", type=float, default=20.0, help="side of a square survey in m (default %(default)s)")
    ap.add_argument("--altitude", type=float, default=10.0, help="altitude of the square in m (default %(default)s)")
    ap.add_argument("--speed", type=float, default=5.0, help="cruise speed in m/s (default %(default)s)")
    add_deadlines(ap, 600.0, "the mission")
    args = ap.parse_args(argv)

    def fly() -> str:
        waypoints = read_waypoints(args.waypoints) if args.waypoints else square(args.square, args.altitude)
        result = run(
            args.url, waypoints, speed_m_s=args.speed, timeout_s=args.timeout, connect_timeout_s=args.connect_timeout
        )
        flown = f"flew {result.reached}/{result.waypoints} waypoints"
        return f"{flown}, {landed_from_home(result.landed_distance_from_home_m)}"

    return script_main(ap.prog, fly)


if __name__ == "__main__":
    raise SystemExit(main())
