#!/usr/bin/env python3
"""Aerial grasp: take off, grasp the scenario's object with the arm over CAN, carry it to the place
point, put it down, return and land — MAVSDK 4 (native API) for the flight, python-can socketcand
and dynamixel-sdk for the arm (endpoints from the run's buses.json).

    atdm-sitl run --scenario grasp --can --out runs/grasp        # terminal 1, until Ctrl-C
    python tools/aerial_grasp.py --scenario grasp --buses runs/grasp/buses.json

Works unchanged against real PX4 SITL (the flight) with the arm's buses served by `atdm-sitl run --can`.
Ends with one line: the result (exit 0), or why the mission failed (stderr, exit 1).
"""

from __future__ import annotations

from pathlib import Path

from atdm_sitl.missions.aerial_grasp import GraspResult
from atdm_sitl.missions.aerial_grasp import run as _run
from atdm_sitl.missions.common import CONNECT_TIMEOUT_S, DEFAULT_URL, add_deadlines, script_main, script_parser


def run(
    scenario: str | Path = "grasp",
    buses_json: Path = Path("runs/latest/buses.json"),
    url: str = DEFAULT_URL,
    timeout_s: float = 120.0,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> GraspResult:
    from atdm_sitl.scenarios.scenario import load_scenario

    return _run(
        load_scenario(scenario), Path(buses_json), url, timeout_s=timeout_s, connect_timeout_s=connect_timeout_s
    )


def main(argv: list[str] | None = None) -> int:
    ap = script_parser(__doc__)
    ap.add_argument("--scenario", default="grasp", help="scenario TOML file or packaged name (default %(default)s)")
    ap.add_argument(
        "--buses",
        type=Path,
        default=Path("runs/latest/buses.json"),
        help="buses.json of `atdm-sitl run --can` (default %(default)s)",
    )
    add_deadlines(ap, 120.0, "each step")
    ap.add_argument("-v", "--verbose", action="store_true", help="log each step")
    args = ap.parse_args(argv)
    if args.verbose:
        import logging

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")

    def fly() -> str:
        result = run(args.scenario, args.buses, args.url, args.timeout, args.connect_timeout)
        return (
            f"carried {result.picked}: pick surface found {result.pick_surface_offset_m * 100:+.1f} cm off the "
            f"scenario's, held at opening {result.grip_opening:.3f} (expected {result.expected_grip_opening:.3f}), "
            f"place surface {result.place_surface_offset_m * 100:+.1f} cm off; landed "
            f"{result.landed_distance_from_home_m:.2f} m from home"
        )

    return script_main(ap.prog, fly)


if __name__ == "__main__":
    raise SystemExit(main())
