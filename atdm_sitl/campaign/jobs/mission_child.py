"""The process that flies one case's mission: ``python -m atdm_sitl.campaign.jobs.mission_child SPEC OUT``.

A mission case runs its session (plant, lockstep, the CAN rig) in the campaign's worker and its
MAVSDK script here, in a process of its own, so the two never share a GIL: the script's waits and
MAVSDK's callbacks would otherwise steal the simulation thread's time. ``SPEC`` (JSON, written by
:mod:`.missions`) names the mission and its arguments; ``OUT`` receives the outcome, written once at
the end: ``{"status": "ok", "result": {...}, "steps": [...]}`` or ``{"status": "failed", "step":
..., "reason": ..., "steps": [...]}``, ``step`` being the mission's step that was running when it
failed. Every wait of the missions has its own wall deadline; the worker stops this process (its
process group) when the session ends, and it dies with the worker (``die_with_parent``).

Before the mission the case's autopilot parameters (``params.<NAME>`` factors) are set over MAVLink,
as a ground station sets them, so the embedded autopilot and PX4 take them alike.
"""

from __future__ import annotations

import asyncio
import dataclasses
import importlib.util
import json
import logging
import sys
import time
import traceback
from pathlib import Path
from typing import Any

#: How long the grasp waits for the session's buses.json (written once lockstep is engaged).
BUSES_TIMEOUT_S = 120.0


def _plain(result: Any) -> dict[str, Any]:
    if dataclasses.is_dataclass(result) and not isinstance(result, type):
        return dataclasses.asdict(result)
    if isinstance(result, dict):
        return dict(result)
    return {} if result is None else {"value": repr(result)}


async def _set_params(url: str, params: dict[str, float | int], connect_timeout_s: float) -> None:
    from mavsdk.asyncio.plugins.param import ParamAsync

    from atdm_sitl.missions.common import connected

    async with connected(url, connect_timeout_s) as system:
        param = ParamAsync(system)
        for name, value in params.items():
            if isinstance(value, int):
                await asyncio.wait_for(param.set_param_int(name, value), 10.0)
            else:
                await asyncio.wait_for(param.set_param_float(name, float(value)), 10.0)


def _wait_for(path: Path, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > end:
            from atdm_sitl.missions.common import MissionError

            raise MissionError(f"no {path.name} within {timeout_s:g} s: the session never engaged lockstep")
        time.sleep(0.2)


def _script_run(path: str):
    spec = importlib.util.spec_from_file_location("campaign_mission_script", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    run = getattr(module, "run", None)
    if not callable(run):
        raise AttributeError(f"{path} has no run(...) function")
    return run


def fly(spec: dict[str, Any], step) -> Any:
    """Fly ``spec``'s mission; ``step(name)`` hears each step as it begins."""
    from atdm_sitl.missions.common import CONNECT_TIMEOUT_S

    url, args = spec["url"], dict(spec.get("args", {}))
    connect_timeout_s = float(spec.get("connect_timeout_s", CONNECT_TIMEOUT_S))
    if spec.get("params"):
        step("parameters")
        asyncio.run(_set_params(url, spec["params"], connect_timeout_s))
    mission = spec["mission"]
    if mission == "grasp":
        from atdm_sitl.missions import aerial_grasp
        from atdm_sitl.scenarios.scenario import load_scenario
        from atdm_sitl.vehicle.loader import load_vehicle

        scenario = load_scenario(spec["scenario"]).with_pick_offset(*spec["pick_offset"])
        vehicle = load_vehicle(spec.get("vehicle"))
        buses = Path(spec["buses"])
        step("lockstep")
        _wait_for(buses, BUSES_TIMEOUT_S)
        return aerial_grasp.run(
            scenario,
            buses,
            url,
            vehicle=vehicle,
            yaw_deg=scenario.pick.yaw_deg,
            on_step=step,
            arm_variant=spec.get("arm", "atdm"),
            connect_timeout_s=connect_timeout_s,
            **args,
        )
    if mission == "survey":
        from atdm_sitl.missions import survey

        waypoints = survey.square(args.pop("side_m"), args.pop("altitude_m"))

        def heard(text: str) -> None:
            if not text.startswith("flight mode"):
                step(text)

        step("connect")
        return survey.run(url, waypoints, on_event=heard, connect_timeout_s=connect_timeout_s, **args)
    if mission in ("takeoff-land", "hover"):
        from atdm_sitl.missions import takeoff_land

        step("take-off, hover, land")
        return takeoff_land.run(url, connect_timeout_s=connect_timeout_s, **args)
    if mission == "script":
        run = _script_run(spec["script"])
        step("script")
        return run(url=url, **args)
    raise ValueError(f"unknown mission {mission!r}")


def main(argv: list[str] | None = None) -> int:
    spec_path, out_path = (argv if argv is not None else sys.argv[1:])[:2]
    spec = json.loads(Path(spec_path).read_text())
    steps: list[str] = []
    # The missions log each step and retry at INFO: to this process's console (mission.log).
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from atdm_sitl.missions.common import mavsdk_log_to

    try:
        with mavsdk_log_to(Path(out_path).with_name("mavsdk.log")):
            result = fly(spec, steps.append)
        doc: dict[str, Any] = {"status": "ok", "result": _plain(result), "steps": steps}
    except BaseException as exc:  # KeyboardInterrupt / SystemExit too: the worker reads why
        traceback.print_exc()
        reason = " ".join(str(exc).split()) or type(exc).__name__
        doc = {
            "status": "failed",
            "step": steps[-1] if steps else "start",
            "reason": f"{type(exc).__name__}: {reason}"[:500],
            "steps": steps,
        }
    tmp = Path(out_path).with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    tmp.replace(out_path)
    return 0 if doc["status"] == "ok" else 1


if __name__ == "__main__":
    raise SystemExit(main())
