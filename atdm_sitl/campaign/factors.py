"""Factors named by a prefix rather than listed per kind: ``vehicle.<dotted key>`` (a field of the
vehicle file), ``params.<NAME>`` (an autopilot parameter) and ``args.<name>`` (a keyword argument of
a user's mission script's ``run``).

- ``vehicle.<key>``: the key's path in the packaged vehicle file (``atdm_sitl/vehicle/atdm.toml``),
  tables by name and arrays by index (``vehicle.uav.mass_kg``, ``vehicle.arm.links.2.mass_kg``). Its
  type and default are the file's; every value a campaign gives it is checked by the vehicle file's
  own loader (:func:`atdm_sitl.vehicle.loader.parse_vehicle`) with that value in place, so a case
  never starts with a vehicle the loader would refuse. A case flies the changed vehicle: the session's
  plant, the embedded autopilot (handed the case's ``vehicle.toml``) and the mission script alike.
- ``params.<NAME>``: a parameter of the embedded autopilot (its name, integer or float, and the
  range the autopilot accepts); the case's mission sets it over MAVLink before it flies, the way a
  ground station does, so PX4 takes it the same way.
- ``args.<name>``: any number or string, passed to the script's ``run`` as ``name=value``.
"""

from __future__ import annotations

import functools
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from atdm_sitl.campaign.spec import Factor, FactorValue
from atdm_sitl.errors import VehicleConfigError

VEHICLE = "vehicle."
PARAMS = "params."
ARGS = "args."
#: The packaged vehicle file, as its loader names it in errors.
VEHICLE_SOURCE = "atdm.toml (packaged)"


@functools.cache
def _vehicle_text() -> str:
    return resources.files("atdm_sitl.vehicle").joinpath("atdm.toml").read_text(encoding="utf-8")


def vehicle_document() -> dict[str, Any]:
    """The packaged vehicle file as parsed TOML (a fresh copy: callers may change it)."""
    return tomllib.loads(_vehicle_text())


def _walk(doc: Any, path: str) -> tuple[Any, Any, str | None]:
    """(container, index or key, problem) of ``path``'s leaf in ``doc``."""
    parts = path.split(".")
    node = doc
    for i, part in enumerate(parts):
        here = ".".join(parts[:i]) or "the file"
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                return None, None, f"{here} is an array of {len(node)}: index it 0..{len(node) - 1}, not {part!r}"
            key: Any = int(part)
        elif isinstance(node, dict):
            if part not in node:
                return None, None, f"{here} has no key {part!r} (keys: {', '.join(sorted(node))})"
            key = part
        else:
            return None, None, f"{here} is a value, not a table"
        if i == len(parts) - 1:
            return node, key, None
        node = node[key]
    return None, None, "an empty key"


def vehicle_factor(name: str) -> Factor | str:
    """The factor ``vehicle.<path>`` (its type and the file's value), or the problem with the name."""
    container, key, problem = _walk(vehicle_document(), name.removeprefix(VEHICLE))
    if problem:
        return f"no such field in the vehicle file: {problem}"
    value = container[key]
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        return f"is a {type(value).__name__} in the vehicle file; only a number or a string can be a factor"
    kind: type = str if isinstance(value, str) else int if isinstance(value, int) else float
    return Factor(kind, value)


def vehicle_with(overrides: dict[str, FactorValue]) -> dict[str, Any]:
    """The packaged vehicle file's document with ``vehicle.<path>`` = value set."""
    doc = vehicle_document()
    for name, value in overrides.items():
        container, key, problem = _walk(doc, name.removeprefix(VEHICLE))
        if problem:
            raise KeyError(f"{name}: {problem}")
        container[key] = value
    return doc


def vehicle_problem(name: str, value: FactorValue) -> str | None:
    """What the vehicle file's loader says of the packaged vehicle with ``name`` = value (None: fine)."""
    from atdm_sitl.vehicle.loader import parse_vehicle

    try:
        parse_vehicle(vehicle_with({name: value}), VEHICLE_SOURCE)
    except VehicleConfigError as exc:
        return f"the vehicle file's loader refuses {value!r}: {exc}"
    return None


@functools.cache
def _param_specs() -> dict[str, Any]:
    import importlib

    from atdm_sitl.autopilot.params import NAVIGATION_PARAMS

    # The store the embedded autopilot builds (autopilot/app.py): navigation, estimation, control.
    specs = list(NAVIGATION_PARAMS)
    for module in ("atdm_sitl.autopilot.estimation", "atdm_sitl.autopilot.control"):
        specs += getattr(importlib.import_module(module), "PARAMS", ())
    return {s.name: s for s in specs}


def param_factor(name: str) -> Factor | str:
    """The factor ``params.<NAME>``: the embedded autopilot's parameter (type, default, range)."""
    pname = name.removeprefix(PARAMS)
    spec = _param_specs().get(pname)
    if spec is None:
        near = sorted(n for n in _param_specs() if n.split("_")[0] == pname.split("_")[0])
        hint = f" (of that group: {', '.join(near)})" if near else ""
        return f"the embedded autopilot has no parameter {pname!r}{hint}"
    kind: type = int if spec.kind == "int" else float
    bound = lambda v: float(v) if math.isfinite(v) else None
    default = int(spec.default) if kind is int else float(spec.default)
    return Factor(kind, default, low=bound(spec.min_value), high=bound(spec.max_value))


def dynamic_factor(kind_prefixes: tuple[str, ...], name: str) -> Factor | str | None:
    """The factor ``name`` if it carries one of the prefixes the kind accepts (or the problem with
    it); None if it carries none of them."""
    for prefix in kind_prefixes:
        if name.startswith(prefix) and len(name) > len(prefix):
            if prefix == VEHICLE:
                return vehicle_factor(name)
            if prefix == PARAMS:
                return param_factor(name)
            return Factor(object, "")  # args.<name>: any number or string
    return None


def split(factors: dict[str, FactorValue], prefix: str) -> dict[str, FactorValue]:
    """The factors carrying ``prefix``, by their name without it."""
    return {k.removeprefix(prefix): v for k, v in factors.items() if k.startswith(prefix)}


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as a TOML value")


def _is_tables(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dump_toml(doc: dict[str, Any]) -> str:
    """A TOML document of plain tables, arrays of tables and values (what a vehicle file holds)."""
    lines: list[str] = []

    def table(d: dict[str, Any], path: str) -> None:
        for k, v in d.items():
            if not isinstance(v, dict) and not _is_tables(v):
                lines.append(f"{k} = {_toml_value(v)}")
        for k, v in d.items():
            sub = f"{path}.{k}" if path else k
            if isinstance(v, dict):
                lines.extend(["", f"[{sub}]"])
                table(v, sub)
            elif _is_tables(v):
                for item in v:
                    lines.extend(["", f"[[{sub}]]"])
                    table(item, sub)

    table(doc, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def write_vehicle(overrides: dict[str, FactorValue], path: Path) -> Path:
    """The packaged vehicle with ``overrides`` (``vehicle.<path>`` = value) as a vehicle file."""
    Path(path).write_text(dump_toml(vehicle_with(overrides)), encoding="utf-8")
    return Path(path)
