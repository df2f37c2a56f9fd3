"""A typed scenario: boxes in the world, the pick object, the place pose, and sensor overrides.

File format (TOML; see the packaged ``grasp.toml``), poses in local NED relative to home (the
MuJoCo origin on the ground), a box's position being its centre::

    [sensors.gps]            # optional: any GpsConfig field (likewise [sensors.baro] etc.)
    fix_type = 6
    [vehicle.gripper]        # optional: any GripperConfig field (the run and the script both apply it)
    finger_travel_m = 0.10
    [[fixtures]]             # static boxes; friction optional (governs contacts with the fixture)
    name = "pick_pedestal"; half_size_m = [..3]; position_ned_m = [..3]; friction = 0.4
    [[objects]]              # free boxes
    name = "box"; half_size_m = [..3]; position_ned_m = [..3]; mass_kg = 0.1
    [pick]
    object = "box"
    [place]
    position_ned_m = [..3]; tolerance_m = 0.1

Every mistake (unknown key, wrong type, missing table, a pick object that does not exist, a box
under the ground) is a :class:`ScenarioError` naming the file and the key.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Set as AbstractSet
from dataclasses import dataclass, fields, replace
from importlib import resources
from pathlib import Path

from atdm_sitl.errors import UsageError
from atdm_sitl.sensors.suite import SensorsConfig

#: Packaged scenarios, by the name ``--scenario NAME`` accepts.
PACKAGED = ("grasp",)


class ScenarioError(UsageError):
    """A scenario file is unreadable or invalid."""


@dataclass(frozen=True, slots=True)
class SceneBox:
    """A box in the world. ``mass_kg`` is None for a fixture (static). ``friction``: a fixture's
    sliding friction coefficient for every contact with it (None = MuJoCo's default)."""

    name: str
    half_size_m: tuple[float, float, float]
    position_ned_m: tuple[float, float, float]
    mass_kg: float | None = None
    friction: float | None = None
    #: Heading of the box's x axis (deg, clockwise from north seen from above, as a vehicle's yaw).
    yaw_deg: float = 0.0

    @property
    def position_nwu_m(self) -> tuple[float, float, float]:
        n, e, d = self.position_ned_m
        return (n, -e, -d)


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    objects: tuple[SceneBox, ...]
    fixtures: tuple[SceneBox, ...]
    pick_object: str
    place_position_ned_m: tuple[float, float, float]
    place_tolerance_m: float
    sensors: SensorsConfig
    #: GripperConfig fields this scenario's vehicle changes (name, value); empty = the vehicle file's.
    gripper_overrides: tuple[tuple[str, float], ...] = ()

    def apply_to(self, vehicle):
        """The vehicle with this scenario's gripper overrides (a new frozen VehicleConfig)."""
        if not self.gripper_overrides:
            return vehicle
        return replace(vehicle, gripper=replace(vehicle.gripper, **dict(self.gripper_overrides)))

    def object(self, name: str) -> SceneBox:
        for ob in self.objects:
            if ob.name == name:
                return ob
        raise ScenarioError(
            f"scenario {self.name}: no object {name!r}; objects: {', '.join(o.name for o in self.objects) or 'none'}"
        )

    @property
    def pick(self) -> SceneBox:
        return self.object(self.pick_object)

    def scene_objects(self) -> tuple:
        """``RunOptions.objects`` / ``SceneOptions.objects``: (name, half_size_m, position_nwu_m, mass_kg[,
        yaw_nwu_rad]); the yaw only for a turned box (about the world's up axis, counter-clockwise)."""
        return tuple(
            (o.name, o.half_size_m, o.position_nwu_m, o.mass_kg) + ((-math.radians(o.yaw_deg),) if o.yaw_deg else ())
            for o in self.objects
        )

    def with_pick_offset(self, north_m: float = 0.0, east_m: float = 0.0, yaw_deg: float = 0.0) -> Scenario:
        """This scenario with the pick object moved by (north_m, east_m) and turned by yaw_deg (a pose's
        jitter: a campaign's ``object.x_m``, ``object.y_m``, ``object.yaw_deg``)."""
        if not (north_m or east_m or yaw_deg):
            return self
        pick = self.pick
        n, e, d = pick.position_ned_m
        moved = replace(pick, position_ned_m=(n + north_m, e + east_m, d), yaw_deg=pick.yaw_deg + yaw_deg)
        return replace(self, objects=tuple(moved if o.name == pick.name else o for o in self.objects))

    def scene_fixtures(self) -> tuple:
        """``RunOptions.fixtures``: (name, half_size_m, position_nwu_m[, friction])."""
        return tuple(
            (f.name, f.half_size_m, f.position_nwu_m) + (() if f.friction is None else (f.friction,))
            for f in self.fixtures
        )


def resolve(spec: str | Path) -> Path:
    """A packaged scenario's name (``grasp``) or a path to a TOML file."""
    if str(spec) in PACKAGED:
        return Path(str(resources.files("atdm_sitl.scenarios").joinpath(f"{spec}.toml")))
    path = Path(spec)
    if not path.is_file():
        raise ScenarioError(
            f"scenario {spec!r}: not a file and not one of the packaged scenarios ({', '.join(PACKAGED)})"
        )
    return path


def load_scenario(spec: str | Path) -> Scenario:
    path = resolve(spec)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from exc
    return parse_scenario(raw, str(path))


def _keys(where: str, table: object, required: AbstractSet[str], optional: AbstractSet[str] = frozenset()) -> dict:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: must be a table")
    missing = required - table.keys()
    if missing:
        raise ScenarioError(f"{where}: missing {', '.join(sorted(missing))}")
    unknown = table.keys() - required - optional
    if unknown:
        raise ScenarioError(
            f"{where}: unknown key(s) {', '.join(sorted(unknown))}; valid: {', '.join(sorted(required | optional))}"
        )
    return table


def _number(where: str, value: object, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ScenarioError(f"{where}: must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise ScenarioError(f"{where}: must be > 0, got {value!r}")
    return float(value)


def _vec3(where: str, value: object, *, positive: bool = False) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ScenarioError(f"{where}: must be a list of three numbers, got {value!r}")
    x, y, z = (_number(f"{where}[{i}]", v, positive=positive) for i, v in enumerate(value))
    return (x, y, z)


def _box(where: str, table: object, *, free: bool) -> SceneBox:
    req = {"name", "half_size_m", "position_ned_m"} | ({"mass_kg"} if free else set())
    t = _keys(where, table, req, set() if free else {"friction"})
    if not isinstance(t["name"], str) or not t["name"].isidentifier():
        raise ScenarioError(f"{where}.name: must be an identifier-like string, got {t['name']!r}")
    half = _vec3(f"{where}.half_size_m", t["half_size_m"], positive=True)
    pos = _vec3(f"{where}.position_ned_m", t["position_ned_m"])
    if -pos[2] - half[2] < -1e-9:
        raise ScenarioError(f"{where}: {t['name']} reaches {(-pos[2] - half[2]):.3f} m below the ground")
    mass = _number(f"{where}.mass_kg", t["mass_kg"], positive=True) if free else None
    friction = _number(f"{where}.friction", t["friction"], positive=True) if "friction" in t else None
    return SceneBox(t["name"], half, pos, mass, friction)


def _sensors(where: str, table: object) -> SensorsConfig:
    base = SensorsConfig()
    groups = {f.name: getattr(base, f.name) for f in fields(SensorsConfig)}
    t = _keys(where, table, set(), set(groups))
    chosen = {}
    for group, overrides in t.items():
        default = groups[group]
        valid = {f.name: f for f in fields(default)}
        o = _keys(f"{where}.{group}", overrides, set(), set(valid))
        values: dict[str, float] = {}
        for key, value in o.items():
            kind = type(getattr(default, key))
            if kind is int:
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ScenarioError(f"{where}.{group}.{key}: must be an integer, got {value!r}")
                values[key] = value
            else:
                values[key] = _number(f"{where}.{group}.{key}", value)
        chosen[group] = replace(default, **values)
    return replace(base, **chosen)


def _gripper(where: str, table: object) -> tuple[tuple[str, float], ...]:
    from atdm_sitl.vehicle.config import GripperConfig

    t = _keys(where, table, set(), {"gripper"})
    if "gripper" not in t:
        return ()
    valid = {f.name for f in fields(GripperConfig)}
    g = _keys(f"{where}.gripper", t["gripper"], set(), valid)
    return tuple((k, _number(f"{where}.gripper.{k}", v, positive=True)) for k, v in sorted(g.items()))


def parse_scenario(raw: dict, name: str) -> Scenario:
    t = _keys(name, raw, {"objects", "pick", "place"}, {"fixtures", "sensors", "vehicle"})
    for key in ("objects", "fixtures"):
        if key in t and not isinstance(t[key], list):
            raise ScenarioError(f"{name}: {key} must be an array of tables ([[{key}]])")
    objects = tuple(_box(f"{name}: objects[{i}]", b, free=True) for i, b in enumerate(t["objects"]))
    fixtures = tuple(_box(f"{name}: fixtures[{i}]", b, free=False) for i, b in enumerate(t.get("fixtures", [])))
    names = [b.name for b in objects + fixtures]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ScenarioError(f"{name}: duplicate box name(s) {', '.join(dup)}")
    pick = _keys(f"{name}: pick", t["pick"], {"object"})
    place = _keys(f"{name}: place", t["place"], {"position_ned_m"}, {"tolerance_m"})
    scenario = Scenario(
        name=name,
        objects=objects,
        fixtures=fixtures,
        pick_object=str(pick["object"]),
        place_position_ned_m=_vec3(f"{name}: place.position_ned_m", place["position_ned_m"]),
        place_tolerance_m=_number(f"{name}: place.tolerance_m", place.get("tolerance_m", 0.1), positive=True),
        sensors=_sensors(f"{name}: sensors", t.get("sensors", {})),
        gripper_overrides=_gripper(f"{name}: vehicle", t.get("vehicle", {})),
    )
    scenario.object(scenario.pick_object)  # raises, listing the objects, when the pick object is missing
    return scenario
