"""Reading a vehicle file: TOML into the validated dataclasses of :mod:`.config`.

Every table and key is required and every unknown key is an error, so a typo never becomes a silent
default. Errors name the file, the dotted key and the problem (:class:`VehicleConfigError`).
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from atdm_sitl.errors import VehicleConfigError
from atdm_sitl.vehicle.config import (
    ACTUATOR_ROLES,
    ActuatorAssignment,
    ArmConfig,
    BaseConfig,
    CableConfig,
    ElbowTendonConfig,
    EnvironmentConfig,
    GripperConfig,
    JointsConfig,
    LinkConfig,
    QddModelConfig,
    RollTendonConfig,
    RotorConfig,
    SerialArmConfig,
    TendonsConfig,
    UavConfig,
    Vec3,
    VehicleConfig,
    WristTendonConfig,
    Xm430ModelConfig,
)


class _Table:
    """A view of one TOML table that records which keys were read, to reject unknown ones."""

    def __init__(self, source: str, path: str, data: Any) -> None:
        if not isinstance(data, dict):
            raise VehicleConfigError(source, path, f"must be a table, got {type(data).__name__}")
        self.source, self.path, self.data = source, path, data
        self._used: set[str] = set()

    def _key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def _get(self, key: str) -> Any:
        if key not in self.data:
            raise VehicleConfigError(self.source, self._key(key), "missing")
        self._used.add(key)
        return self.data[key]

    def fail(self, key: str, problem: str) -> VehicleConfigError:
        return VehicleConfigError(self.source, self._key(key), problem)

    def table(self, key: str) -> _Table:
        return _Table(self.source, self._key(key), self._get(key))

    def tables(self, key: str) -> list[_Table]:
        value = self._get(key)
        if not isinstance(value, list) or not value:
            raise self.fail(key, "must be a non-empty array of tables")
        return [_Table(self.source, f"{self._key(key)}[{i}]", v) for i, v in enumerate(value)]

    def keys(self) -> list[str]:
        self._used.update(self.data)
        return list(self.data)

    def number(self, key: str, *, gt: float | None = None, ge: float | None = None, le: float | None = None) -> float:
        value = self._get(key)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(key, f"must be a finite number, got {value!r}")
        value = float(value)
        if gt is not None and not value > gt:
            raise self.fail(key, f"must be > {gt:g}, got {value:g}")
        if ge is not None and not value >= ge:
            raise self.fail(key, f"must be >= {ge:g}, got {value:g}")
        if le is not None and not value <= le:
            raise self.fail(key, f"must be <= {le:g}, got {value:g}")
        return value

    def integer(
        self, key: str, *, ge: int | None = None, le: int | None = None, choices: tuple[int, ...] | None = None
    ) -> int:
        value = self._get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be an integer, got {value!r}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"must be one of {choices}, got {value}")
        if ge is not None and value < ge:
            raise self.fail(key, f"must be >= {ge}, got {value}")
        if le is not None and value > le:
            raise self.fail(key, f"must be <= {le}, got {value}")
        return value

    def string(self, key: str, *, choices: tuple[str, ...] | None = None) -> str:
        value = self._get(key)
        if not isinstance(value, str) or not value:
            raise self.fail(key, f"must be a non-empty string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def numbers(self, key: str, *, length: int | None = None, positive: bool = False) -> tuple[float, ...]:
        value = self._get(key)
        if not isinstance(value, list) or (length is not None and len(value) != length) or not value:
            want = f"{length} numbers" if length else "a non-empty array of numbers"
            raise self.fail(key, f"must be {want}, got {value!r}")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise self.fail(key, f"must hold finite numbers only, got {v!r}")
            if positive and not v > 0:
                raise self.fail(key, f"must hold positive numbers only, got {v!r}")
            out.append(float(v))
        return tuple(out)

    def vec3(self, key: str, *, positive: bool = False) -> Vec3:
        x, y, z = self.numbers(key, length=3, positive=positive)
        return (x, y, z)

    def inertia(self, key: str) -> Vec3:
        ixx, iyy, izz = self.vec3(key, positive=True)
        for a, b, c in ((ixx, iyy, izz), (iyy, izz, ixx), (izz, ixx, iyy)):
            if a + b < c:
                raise self.fail(
                    key, f"violates the triangle inequality ({a:g} + {b:g} < {c:g}); no rigid body has this inertia"
                )
        return (ixx, iyy, izz)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self._used)
        if unknown:
            raise self.fail(unknown[0], f"unknown key (known here: {', '.join(sorted(self._used))})")


def _read_uav(t: _Table) -> UavConfig:
    raw_feet = t._get("gear_foot_positions_m")
    if not isinstance(raw_feet, list) or len(raw_feet) < 3:
        raise t.fail("gear_foot_positions_m", "must list at least three [x, y, z] feet")
    feet_v: list[Vec3] = []
    for i, f in enumerate(raw_feet):
        if not (isinstance(f, list) and len(f) == 3 and all(isinstance(v, (int, float)) for v in f)):
            raise t.fail(f"gear_foot_positions_m[{i}]", f"must be [x, y, z], got {f!r}")
        feet_v.append((float(f[0]), float(f[1]), float(f[2])))
    cfg = UavConfig(
        mass_kg=t.number("mass_kg", gt=0),
        inertia_kg_m2=t.inertia("inertia_kg_m2"),
        body_half_size_m=t.vec3("body_half_size_m", positive=True),
        gear_foot_positions_m=tuple(feet_v),
        gear_foot_radius_m=t.number("gear_foot_radius_m", gt=0),
    )
    t.done()
    return cfg


def _read_rotors(t: _Table) -> RotorConfig:
    angles = t.numbers("angles_deg")
    raw_dirs = t._get("directions")
    if not isinstance(raw_dirs, list) or len(raw_dirs) != len(angles) or any(d not in (-1, 1) for d in raw_dirs):
        raise t.fail("directions", f"must list +1 (CCW) or -1 (CW) for each of the {len(angles)} rotors")
    if sum(raw_dirs) != 0:
        raise t.fail("directions", "must hold as many CW as CCW rotors, or yaw cannot be trimmed")
    cfg = RotorConfig(
        arm_length_m=t.number("arm_length_m", gt=0),
        angles_deg=angles,
        directions=tuple(int(d) for d in raw_dirs),
        height_m=t.number("height_m"),
        max_thrust_n=t.number("max_thrust_n", gt=0),
        max_omega_rad_s=t.number("max_omega_rad_s", gt=0),
        moment_coefficient_m=t.number("moment_coefficient_m", gt=0),
        time_constant_up_s=t.number("time_constant_up_s", gt=0),
        time_constant_down_s=t.number("time_constant_down_s", gt=0),
        propeller_radius_m=t.number("propeller_radius_m", gt=0),
    )
    t.done()
    return cfg


def _read_base(t: _Table) -> BaseConfig:
    cfg = BaseConfig(
        mass_kg=t.number("mass_kg", gt=0),
        inertia_kg_m2=t.inertia("inertia_kg_m2"),
        com_m=t.vec3("com_m"),
        half_size_m=t.vec3("half_size_m", positive=True),
    )
    t.done()
    return cfg


def _read_link(t: _Table) -> LinkConfig:
    cfg = LinkConfig(
        name=t.string("name"),
        alpha_rad=t.number("alpha_rad"),
        a_m=t.number("a_m", ge=0),
        d_m=t.number("d_m"),
        theta_source=t.integer("theta_source", ge=0, le=3),
        theta_sign=t.integer("theta_sign", choices=(-1, 1)),
        theta_offset_rad=t.number("theta_offset_rad"),
        mass_kg=t.number("mass_kg", gt=0),
        inertia_kg_m2=t.inertia("inertia_kg_m2"),
    )
    t.done()
    return cfg


def _read_arm(t: _Table) -> ArmConfig:
    links = tuple(_read_link(lt) for lt in t.tables("links"))
    if len(links) != 7:
        raise t.fail("links", f"the ATDM chain has 7 MD-H links, got {len(links)}")
    jt = t.table("joints")
    raw_names = jt._get("names")
    if not isinstance(raw_names, list) or len(raw_names) != 4 or not all(isinstance(n, str) for n in raw_names):
        raise jt.fail("names", "must name the four independent angles")
    names = tuple(raw_names)
    lower = jt.numbers("lower_rad", length=4)
    upper = jt.numbers("upper_rad", length=4)
    for i, (lo, hi) in enumerate(zip(lower, upper)):
        if not lo < hi:
            raise jt.fail("lower_rad", f"joint {names[i]}: lower {lo} must be below upper {hi}")
    joints = JointsConfig(names, lower, upper, jt.number("damping_n_m_s_rad", ge=0))
    jt.done()
    st = t.table("stow")
    stow = st.numbers("angles_rad", length=4)
    st.done()
    for i, a in enumerate(stow):
        if not lower[i] <= a <= upper[i]:
            raise st.fail("angles_rad", f"{names[i]} = {a} is outside [{lower[i]}, {upper[i]}]")
    x_axis = t.vec3("mount_x_axis")
    z_axis = t.vec3("mount_z_axis")
    if (
        abs(np.linalg.norm(x_axis) - 1) > 1e-9
        or abs(np.linalg.norm(z_axis) - 1) > 1e-9
        or abs(np.dot(x_axis, z_axis)) > 1e-9
    ):
        raise t.fail("mount_z_axis", "mount_x_axis and mount_z_axis must be orthogonal unit vectors")
    theta6_sign = t.integer("theta6_sign", choices=(-1, 1))
    if links[5].theta_sign != theta6_sign:
        raise t.fail("links[5].theta_sign", f"must equal arm.theta6_sign ({theta6_sign})")
    cfg = ArmConfig(
        mount_position_m=t.vec3("mount_position_m"),
        mount_x_axis=x_axis,
        mount_z_axis=z_axis,
        link_com=t.string("link_com", choices=("midpoint", "origin")),  # type: ignore[arg-type]
        theta6_sign=theta6_sign,
        links=links,
        joints=joints,
        stow_angles_rad=stow,
    )
    t.done()
    return cfg


def _read_simple(t: _Table, cls: type, spec: dict[str, dict[str, Any]]) -> Any:
    values = {}
    for key, rule in spec.items():
        kind = rule.pop("kind", "number")
        values[key] = getattr(t, kind)(key, **rule)
    t.done()
    return cls(**values)


def _read_actuators(t: _Table) -> tuple[ActuatorAssignment, ...]:
    roles = t.keys()
    if sorted(roles) != sorted(ACTUATOR_ROLES):
        missing = sorted(set(ACTUATOR_ROLES) - set(roles))
        extra = sorted(set(roles) - set(ACTUATOR_ROLES))
        raise t.fail(
            missing[0] if missing else extra[0],
            ("missing" if missing else "unknown actuator role") + f" (roles: {', '.join(ACTUATOR_ROLES)})",
        )
    out = []
    seen: set[tuple[str, int]] = set()
    for role in ACTUATOR_ROLES:
        at = t.table(role)
        a = ActuatorAssignment(
            role=role,
            kind=at.string("kind", choices=("qdd_ne30_36", "xm430_w350")),  # type: ignore[arg-type]
            bus=at.string("bus"),
            device_id=at.integer("device_id", ge=0, le=0x7FF),
        )
        at.done()
        if (a.bus, a.device_id) in seen:
            raise at.fail("device_id", f"{a.device_id} is already used on bus {a.bus}")
        seen.add((a.bus, a.device_id))
        out.append(a)
    t.done()
    return tuple(out)


def parse_vehicle(data: dict[str, Any], source: str) -> VehicleConfig:
    """Validate a parsed TOML document. ``source`` names it in error messages."""
    root = _Table(source, "", data)
    uav = _read_uav(root.table("uav"))
    rotors = _read_rotors(root.table("rotors"))
    base = _read_base(root.table("base"))
    arm = _read_arm(root.table("arm"))
    gripper = _read_simple(
        root.table("gripper"),
        GripperConfig,
        {"finger_travel_m": {"gt": 0}, "finger_mass_kg": {"gt": 0}, "max_force_n": {"gt": 0}},
    )
    cable = _read_simple(
        root.table("cable"),
        CableConfig,
        {
            "diameter_m": {"gt": 0},
            "breaking_load_n": {"gt": 0},
            "axial_rigidity_n": {"gt": 0},
            "working_load_n": {"gt": 0},
            "pretension_n": {"ge": 0},
        },
    )
    if cable.working_load_n > cable.breaking_load_n:
        raise VehicleConfigError(source, "cable.working_load_n", "must not exceed cable.breaking_load_n")
    if cable.pretension_n > cable.working_load_n:
        raise VehicleConfigError(source, "cable.pretension_n", "must not exceed cable.working_load_n")
    tt = root.table("tendons")
    tendons = TendonsConfig(
        elbow=_read_simple(
            tt.table("elbow"),
            ElbowTendonConfig,
            {
                "windings": {"kind": "integer", "ge": 1},
                "rolling_radius_m": {"gt": 0},
                "offset_m": {"gt": 0},
                "capstan_radius_m": {"gt": 0},
                "free_length_m": {"gt": 0},
            },
        ),
        wrist=_read_simple(
            tt.table("wrist"),
            WristTendonConfig,
            {
                "windings": {"kind": "integer", "ge": 1},
                "offset_m": {"gt": 0},
                "capstan_radius_m": {"gt": 0},
                "free_length_m": {"gt": 0},
            },
        ),
        roll=_read_simple(
            tt.table("roll"),
            RollTendonConfig,
            {
                "capstan_radius_m": {"gt": 0},
                "drive_capstan_radius_m": {"gt": 0},
                "planetary_ratio": {"kind": "integer", "ge": 1},
                "free_length_m": {"gt": 0},
            },
        ),
    )
    if 2 * tendons.elbow.rolling_radius_m <= tendons.elbow.offset_m * math.sin(math.pi / 4):
        raise VehicleConfigError(source, "tendons.elbow.offset_m", "must be below 2 R / sin(pi/4)")
    tt.done()
    actuators = _read_actuators(root.table("actuators"))
    mt = root.table("actuator_models")
    qt = mt.table("qdd_ne30_36")
    qdd = _read_simple(
        qt,
        QddModelConfig,
        {
            "variant": {"kind": "string", "choices": ("standard", "lite")},
            "mass_kg": {"gt": 0},
            "inertia_kg_m2": {"kind": "inertia"},
            "gear_ratio": {"gt": 0},
            "torque_constant_n_m_a": {"gt": 0},
            "rated_torque_n_m": {"gt": 0},
            "peak_torque_n_m": {"gt": 0},
            "rotor_inertia_kg_m2": {"gt": 0},
        },
    )
    xm = _read_simple(
        mt.table("xm430_w350"),
        Xm430ModelConfig,
        {
            "mass_kg": {"gt": 0},
            "inertia_kg_m2": {"kind": "inertia"},
            "gear_ratio": {"gt": 0},
            "stall_torque_n_m": {"gt": 0},
            "rotor_inertia_kg_m2": {"gt": 0},
        },
    )
    mt.done()
    serial = _read_simple(
        root.table("serial_arm"),
        SerialArmConfig,
        {"actuator_placement": {"kind": "string", "choices": ("link_com", "joint")}},
    )
    env = _read_simple(
        root.table("environment"),
        EnvironmentConfig,
        {
            "gravity_m_s2": {"gt": 0},
            "home_lat_deg": {"ge": -90, "le": 90},
            "home_lon_deg": {"ge": -180, "le": 180},
            "home_alt_m": {},
        },
    )
    root.done()
    return VehicleConfig(source, uav, rotors, base, arm, gripper, cable, tendons, actuators, qdd, xm, serial, env)


def load_vehicle(path: str | Path | None = None) -> VehicleConfig:
    """Load a vehicle file; ``None`` loads the packaged ATDM description."""
    if path is None:
        ref = resources.files("atdm_sitl.vehicle").joinpath("atdm.toml")
        return parse_vehicle(tomllib.loads(ref.read_text(encoding="utf-8")), "atdm.toml (packaged)")
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise VehicleConfigError(str(p), "", f"cannot read: {exc.strerror or exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise VehicleConfigError(str(p), "", f"not valid TOML: {exc}") from exc
    return parse_vehicle(data, str(p))


def default_vehicle_path() -> Path:
    """Path of the packaged vehicle file (for `--vehicle` help and for copying as a template)."""
    return Path(str(resources.files("atdm_sitl.vehicle").joinpath("atdm.toml")))
