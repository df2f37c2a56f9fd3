"""``objects.json``: where a session's free scene objects (the grasp's box) ended up."""

from __future__ import annotations

import json
from pathlib import Path

#: The file in the run directory, written when the session tears down.
OBJECTS_JSON = "objects.json"


def write_object_poses(plant, names: list[str], path: Path) -> None:
    """``{name: {"position_ned_m": [n, e, d], "quat_wxyz_nwu": [...]}}`` of the scene's free objects,
    read from MuJoCo (local NED relative to home, like the scenario's poses)."""
    from atdm_sitl.frames import nwu_to_ned

    out = {}
    for name in names:
        body = plant.data.body(name)
        out[name] = {
            "position_ned_m": [float(v) for v in nwu_to_ned(body.xpos)],
            "quat_wxyz_nwu": [float(v) for v in body.xquat],
        }
    path.write_text(json.dumps({"time_s": plant.time_s, "objects": out}, indent=2) + "\n", encoding="utf-8")
