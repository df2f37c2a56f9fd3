"""A campaign file: TOML into a validated :class:`CampaignSpec` (docs/campaigns.md is the reference).

The loader is as strict as the vehicle file's: every unknown key is an error, every value is checked
against the factor's type and range for every job kind the campaign names, and errors name the file,
the dotted key and the problem (:class:`~atdm_sitl.errors.CampaignFileError`). Packaged campaigns
live in ``atdm_sitl/campaign/packaged/NAME.toml`` and are selected by NAME.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, cast

from atdm_sitl.errors import CampaignFileError

FactorValue = float | int | str


@dataclass(frozen=True, slots=True)
class Factor:
    """One thing a case can vary: its type, its allowed values (choices or an inclusive range) and the
    value a case gets when the campaign does not set it (the study's own default)."""

    kind: type  # float, int or str
    default: FactorValue
    choices: tuple[str, ...] | None = None
    low: float | None = None
    high: float | None = None

    def check(self, value: Any) -> str | None:
        """None if ``value`` is allowed, else the problem in the loader's words."""
        if self.kind is object:  # a script's argument: any number or string
            if isinstance(value, bool) or not isinstance(value, (int, float, str)):
                return f"must be a number or a string, got {value!r}"
            return None if isinstance(value, str) or math.isfinite(value) else f"must be finite, got {value!r}"
        if self.kind is str:
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                return f"must be one of {', '.join(self.choices or ())}; got {value!r}"
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"must be a number, got {value!r}"
        if self.kind is int and not isinstance(value, int):
            return f"must be an integer, got {value!r}"
        if not math.isfinite(value):
            return f"must be finite, got {value!r}"
        if (self.low is not None and value < self.low) or (self.high is not None and value > self.high):
            return f"must be in [{self.low:g}, {self.high:g}], got {value!r}"
        return None

    def normalise(self, value: FactorValue) -> FactorValue:
        return float(value) if self.kind is float else value

    @property
    def numeric(self) -> bool:
        return self.kind is not str


# Defaults are the studies' own (studies/wc1.py Wc1Options and SweepCase's packaged vehicle values,
# studies/hover.py HoverOptions), so a case that leaves a factor out runs what the CLI runs.
_WC1 = {
    "duration_s": Factor(float, 20.0, low=0.1, high=600.0),
    "gravity": Factor(str, "rest", choices=("rest", "inertial", "total")),
    "wrist_drive": Factor(str, "qdd_ne30_36", choices=("qdd_ne30_36", "xm430_w350")),
    "placement": Factor(str, "link_com", choices=("link_com", "joint")),
    "link_com": Factor(str, "midpoint", choices=("midpoint", "origin")),
}
_HOVER = {
    "seed": Factor(int, 0, low=0, high=2**63 - 1),
    "autopilot": Factor(str, "embedded", choices=("embedded", "px4")),
    "duration_s": Factor(float, 30.0, low=0.1, high=3600.0),
    "altitude_m": Factor(float, 5.0, low=1.0, high=50.0),
    "settle_s": Factor(float, 10.0, low=0.1, high=600.0),
    "pose_s": Factor(float, 3.0, low=0.0, high=60.0),
}
# The missions' factors: defaults are those of the packaged scripts (tools/*.py) and the grasp scenario.
_FLIGHT = {
    "seed": Factor(int, 0, low=0, high=2**63 - 1),
    "autopilot": Factor(str, "embedded", choices=("embedded", "px4")),
}
_GRASP = {
    **_FLIGHT,
    "arm": Factor(str, "atdm", choices=("atdm", "serial")),
    # Offsets of the pick object from the scenario's pose (the jitter of a reliability campaign); the
    # pedestal's top is 0.3 m square and the box 0.16 m long: +-0.06 m keeps it on the pedestal.
    "object.x_m": Factor(float, 0.0, low=-0.06, high=0.06),
    "object.y_m": Factor(float, 0.0, low=-0.06, high=0.06),
    "object.yaw_deg": Factor(float, 0.0, low=-45.0, high=45.0),
    "timeout_s": Factor(float, 90.0, low=10.0, high=600.0),  # each step's wall deadline
}
_SURVEY = {
    **_FLIGHT,
    "side_m": Factor(float, 20.0, low=2.0, high=500.0),
    "altitude_m": Factor(float, 10.0, low=1.0, high=100.0),
    "speed_m_s": Factor(float, 5.0, low=0.5, high=15.0),
}
_TAKEOFF_LAND = {
    **_FLIGHT,
    "altitude_m": Factor(float, 5.0, low=1.0, high=80.0),
    "hover_s": Factor(float, 5.0, low=0.0, high=600.0),
}
_HOVER_MISSION = {**_TAKEOFF_LAND, "hover_s": Factor(float, 30.0, low=1.0, high=3600.0)}
# The script: the file (resolved relative to the campaign file), its arguments as ``args.<name>``.
_SCRIPT = {**_FLIGHT, "script": Factor(str, "")}
#: Job kind -> its factors. Only kinds with a job (atdm_sitl/campaign/jobs/) are listed.
KINDS: dict[str, dict[str, Factor]] = {
    "wc1": _WC1,
    "wc2": _HOVER,
    "wc3": _HOVER,
    "grasp": _GRASP,
    "survey": _SURVEY,
    "takeoff-land": _TAKEOFF_LAND,
    "hover": _HOVER_MISSION,
    "script": _SCRIPT,
}
#: Job kind -> the prefixes of the factors it takes by name (atdm_sitl/campaign/factors.py).
PREFIXED: dict[str, tuple[str, ...]] = {
    "grasp": ("vehicle.", "params."),
    "survey": ("vehicle.", "params."),
    "takeoff-land": ("vehicle.", "params."),
    "hover": ("vehicle.", "params."),
    "script": ("vehicle.", "params.", "args."),
}
DESIGNS = ("grid", "random", "list")
#: Wall seconds a case may take unless the file says otherwise.
DEFAULT_DEADLINE_S = 1800.0


@dataclass(frozen=True, slots=True)
class RandomDesign:
    samples: int
    seed: int
    #: factor -> (low, high): uniform on [low, high] (integers inclusive for an integer factor)
    ranges: tuple[tuple[str, tuple[float, float]], ...]
    #: factor -> values drawn uniformly
    choices: tuple[tuple[str, tuple[FactorValue, ...]], ...]
    #: factor -> values every sample is run with (a grid crossed with the samples: the same draws
    #: for each value, e.g. both arms on the same seeds and poses)
    cross: tuple[tuple[str, tuple[FactorValue, ...]], ...] = ()


@dataclass(frozen=True, slots=True)
class CampaignSpec:
    name: str
    source: str  # the file, as errors name it
    description: str
    kinds: tuple[str, ...]
    #: Values every case gets (after the kind's defaults, before the design's).
    fixed: tuple[tuple[str, FactorValue], ...]
    design: str  # grid | random | list
    #: grid: factor -> values, crossed; list: one mapping per case; random: see RandomDesign
    grid: tuple[tuple[str, tuple[FactorValue, ...]], ...] = ()
    cases: tuple[tuple[tuple[str, FactorValue], ...], ...] = ()
    random: RandomDesign | None = None
    repeats: int = 1
    deadline_s: float = DEFAULT_DEADLINE_S
    record: bool = False
    #: Factors named by a prefix (``vehicle.``, ``params.``, ``args.``) that the campaign sets.
    prefixed: tuple[tuple[str, Factor], ...] = ()

    def sampled(self) -> list[str]:
        """Factors drawn from ranges: samples a mean is taken over, like seeds (not groups)."""
        return [k for k, _ in self.random.ranges] if self.random is not None else []

    def factors(self) -> dict[str, Factor]:
        """The factors every kind of the campaign accepts (a list of kinds shares one schema), with
        the prefixed ones it sets."""
        return {**KINDS[self.kinds[0]], **dict(self.prefixed)}


class _Table:
    """One TOML table; records the keys read so unknown ones are rejected (as the vehicle loader)."""

    def __init__(self, source: str, path: str, data: Any) -> None:
        if not isinstance(data, dict):
            raise CampaignFileError(source, path, f"must be a table, got {type(data).__name__}")
        self.source, self.path, self.data = source, path, data
        self._used: set[str] = set()

    def key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def fail(self, key: str, problem: str) -> CampaignFileError:
        return CampaignFileError(self.source, self.key(key), problem)

    def get(self, key: str, default: Any = ...) -> Any:
        if key not in self.data:
            if default is ...:
                raise self.fail(key, "missing")
            return default
        self._used.add(key)
        return self.data[key]

    def table(self, key: str, *, optional: bool = False) -> _Table:
        return _Table(self.source, self.key(key), self.get(key, {} if optional else ...))

    def integer(self, key: str, default: Any = ..., *, ge: int = 0) -> int:
        value = self.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int) or value < ge:
            raise self.fail(key, f"must be an integer >= {ge}, got {value!r}")
        return value

    def string(self, key: str, default: Any = ..., *, choices: tuple[str, ...] | None = None) -> str:
        value = self.get(key, default)
        if not isinstance(value, str) or not value or (choices is not None and value not in choices):
            want = f"one of {', '.join(choices)}" if choices else "a non-empty string"
            raise self.fail(key, f"must be {want}; got {value!r}")
        return value

    def keys_all(self) -> list[str]:
        """Every key of the table (each is then checked by the caller)."""
        self._used.update(self.data)
        return list(self.data)

    def done(self) -> None:
        unknown = sorted(set(self.data) - self._used)
        if unknown:
            known = ", ".join(sorted(self._used)) or "none"
            raise self.fail(unknown[0], f"unknown key (known here: {known})")


def _kinds(t: _Table) -> tuple[str, ...]:
    raw = t.get("kind")
    kinds = tuple(raw) if isinstance(raw, list) else (raw,)
    if not kinds or any(k not in KINDS for k in kinds):
        raise t.fail("kind", f"must be one of {', '.join(KINDS)} (or an array of them); got {raw!r}")
    if len(set(kinds)) != len(kinds):
        raise t.fail("kind", f"names a kind twice: {raw!r}")
    if any(KINDS[k] is not KINDS[kinds[0]] or PREFIXED.get(k) != PREFIXED.get(kinds[0]) for k in kinds):
        raise t.fail("kind", f"kinds of one campaign must share their factors; {raw!r} do not")
    return kinds


class _Schema(dict):
    """The factors of a campaign's kinds: the listed ones, and those named by a prefix the kinds
    accept, added as the file names them (atdm_sitl/campaign/factors.py)."""

    def __init__(self, kinds: tuple[str, ...], base_dir: Path | None) -> None:
        super().__init__(KINDS[kinds[0]])
        self.kinds, self.base_dir = kinds, base_dir
        self.prefixes = PREFIXED.get(kinds[0], ())
        self.prefixed: dict[str, Factor] = {}

    def lookup(self, t: _Table, key: str) -> Factor:
        from atdm_sitl.campaign.factors import dynamic_factor

        factor = self.get(key)
        if factor is not None:
            return factor
        found = dynamic_factor(self.prefixes, key)
        if isinstance(found, str):
            raise t.fail(key, found)
        if found is None:
            named = f"; and {', '.join(p + '<name>' for p in self.prefixes)}" if self.prefixes else ""
            raise t.fail(key, f"is not a factor of {'/'.join(self.kinds)} (factors: {', '.join(sorted(self))}{named})")
        self[key] = self.prefixed[key] = found
        return found

    def script(self, t: _Table, key: str, value: str) -> str:
        """A script's file, resolved relative to the campaign file; it must exist."""
        path = Path(value)
        if not path.is_absolute() and self.base_dir is not None:
            path = self.base_dir / path
        if path.suffix != ".py" or not path.is_file():
            raise t.fail(key, f"must name a Python file with a run(...) function; {str(path)!r} is none")
        return str(path.resolve())


def _value(t: _Table, key: str, value: Any, factors: _Schema, kinds: tuple[str, ...]) -> FactorValue:
    from atdm_sitl.campaign.factors import VEHICLE, vehicle_problem

    factor = factors.lookup(t, key)
    problem = factor.check(value)
    if problem:
        raise t.fail(key, problem)
    if key.startswith(VEHICLE):
        problem = vehicle_problem(key, value)
        if problem:
            raise t.fail(key, problem)
    if key == "script":
        return factors.script(t, key, value)
    return factor.normalise(value)


def _values(t: _Table, key: str, factors: _Schema, kinds: tuple[str, ...]) -> tuple[FactorValue, ...]:
    raw = t.get(key)
    if not isinstance(raw, list) or not raw:
        raise t.fail(key, f"must be a non-empty array of values, got {raw!r}")
    out = tuple(_value(t, key, v, factors, kinds) for v in raw)
    if len(set(out)) != len(out):
        raise t.fail(key, f"repeats a value: {raw!r}")
    return out


def _random(t: _Table, factors: _Schema, kinds: tuple[str, ...]) -> RandomDesign:
    samples = t.integer("samples", ge=1)
    seed = t.integer("seed")
    rt, ct = t.table("ranges", optional=True), t.table("choices", optional=True)
    xt = t.table("cross", optional=True)
    ranges = []
    for key in rt.keys_all():
        raw = rt.get(key)
        if key not in factors and not any(key.startswith(p) for p in factors.prefixes):
            raise rt.fail(key, f"is not a numeric factor of {'/'.join(kinds)}")
        if not factors.lookup(rt, key).numeric:
            raise rt.fail(key, f"is not a numeric factor of {'/'.join(kinds)}")
        if not isinstance(raw, list) or len(raw) != 2:
            raise rt.fail(key, f"must be [low, high], got {raw!r}")
        # A numeric factor (checked above): its bounds are numbers.
        lo, hi = (cast(float, _value(rt, key, v, factors, kinds)) for v in raw)
        if not lo <= hi:
            raise rt.fail(key, f"must have low <= high, got {raw!r}")
        ranges.append((key, (lo, hi)))
    choices = [(key, _values(ct, key, factors, kinds)) for key in ct.keys_all()]
    if not ranges and not choices:
        raise t.fail("ranges", "a random design needs at least one factor in ranges or choices")
    clash = {k for k, _ in ranges} & {k for k, _ in choices}
    if clash:
        raise ct.fail(sorted(clash)[0], "is also in ranges")
    cross = [(key, _values(xt, key, factors, kinds)) for key in xt.keys_all()]
    clash = {k for k, _ in cross} & ({k for k, _ in ranges} | {k for k, _ in choices})
    if clash:
        raise xt.fail(sorted(clash)[0], "is also drawn (ranges or choices)")
    xt.done()
    return RandomDesign(samples, seed, tuple(ranges), tuple(choices), tuple(cross))


def parse_campaign(data: dict, source: str, base_dir: Path | None = None) -> CampaignSpec:
    """Validate a parsed TOML document (``source`` names it in errors; a script's file is resolved
    relative to ``base_dir``, the campaign file's directory)."""
    t = _Table(source, "", data)
    name = t.string("name")
    description = t.get("description", "")
    if not isinstance(description, str):
        raise t.fail("description", f"must be a string, got {description!r}")
    kinds = _kinds(t)
    factors = _Schema(kinds, base_dir)
    ft = t.table("factors", optional=True)
    fixed = tuple((k, _value(ft, k, ft.get(k), factors, kinds)) for k in ft.keys_all())
    dt = t.table("design")
    design = dt.string("type", choices=DESIGNS)
    grid: tuple = ()
    cases: tuple = ()
    random = None
    varied: set[str] = set()
    if design == "grid":
        gt = dt.table("values")
        grid = tuple((k, _values(gt, k, factors, kinds)) for k in gt.keys_all())
        if not grid:
            raise dt.fail("values", "a grid needs at least one factor")
        varied = {k for k, _ in grid}
        where = gt
    elif design == "list":
        raw = dt.get("cases")
        if not isinstance(raw, list) or not raw:
            raise dt.fail("cases", "must be a non-empty array of tables")
        rows = []
        for i, row in enumerate(raw):
            rt = _Table(source, f"design.cases[{i}]", row)
            rows.append(tuple((k, _value(rt, k, rt.get(k), factors, kinds)) for k in rt.keys_all()))
            varied |= set(rt.data)
        cases = tuple(rows)
        where = dt
    else:
        random = _random(dt, factors, kinds)
        varied = {k for k, _ in random.ranges} | {k for k, _ in random.choices} | {k for k, _ in random.cross}
        where = dt
    dt.done()
    both = sorted(varied & {k for k, _ in fixed})
    if both:
        raise where.fail(both[0], "is also set in [factors]; set a factor in one place")
    repeats = t.integer("repeats", 1, ge=1)
    deadline = t.get("deadline_s", DEFAULT_DEADLINE_S)
    if isinstance(deadline, bool) or not isinstance(deadline, (int, float)) or not deadline > 0:
        raise t.fail("deadline_s", f"must be a number of seconds > 0, got {deadline!r}")
    record = t.get("record", False)
    if not isinstance(record, bool):
        raise t.fail("record", f"must be true or false, got {record!r}")
    t.done()
    if "script" in factors and "script" not in varied | {k for k, _ in fixed}:
        raise ft.fail("script", f"missing: kind {kinds[0]} needs the mission script's file (a .py with run(...))")
    return CampaignSpec(
        name,
        source,
        description,
        kinds,
        fixed,
        design,
        grid,
        cases,
        random,
        repeats,
        float(deadline),
        record,
        tuple(factors.prefixed.items()),
    )


def packaged_names() -> list[str]:
    root = resources.files("atdm_sitl.campaign") / "packaged"
    return sorted(p.name.removesuffix(".toml") for p in root.iterdir() if p.name.endswith(".toml"))


def load_campaign(file_or_name: str | Path) -> CampaignSpec:
    """A campaign file, or the packaged campaign of that name (``wc23-seeds``)."""
    path = Path(file_or_name)
    if not path.is_file():
        name = str(file_or_name)
        if name not in packaged_names():
            raise CampaignFileError(
                name, "", f"no such file, nor a packaged campaign (packaged: {', '.join(packaged_names())})"
            )
        res = resources.files("atdm_sitl.campaign") / "packaged" / f"{name}.toml"
        text, source = res.read_text(encoding="utf-8"), f"{name}.toml (packaged)"
    else:
        text, source = path.read_text(encoding="utf-8"), str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignFileError(source, "", f"not valid TOML: {exc}") from exc
    return parse_campaign(data, source, path.parent if path.is_file() else None)
