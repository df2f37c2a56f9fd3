"""A campaign's design expanded into cases, each with every factor resolved and a stable id.

Order: kinds (as the file lists them), then the design's points (a grid in the file's key order, the
last key fastest; a list as written; random samples as drawn, each with every combination of the
design's ``cross`` values in turn), then repeats. A case's id is the
SHA-256 of its kind, resolved factors and repeat index (canonical JSON), so the same case has the
same id in every campaign and every run, and ``--resume`` can find its results by it.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass

import numpy as np

from atdm_sitl.campaign.spec import KINDS, CampaignSpec, FactorValue


@dataclass(frozen=True, slots=True)
class Case:
    kind: str
    factors: dict[str, FactorValue]  # every factor of the kind, resolved
    repeat: int  # 0 .. repeats-1
    case_id: str

    def to_json(self) -> dict:
        return {"case_id": self.case_id, "kind": self.kind, "repeat": self.repeat, "factors": dict(self.factors)}


def case_id(kind: str, factors: dict[str, FactorValue], repeat: int) -> str:
    doc = json.dumps({"kind": kind, "factors": factors, "repeat": repeat}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(doc.encode()).hexdigest()[:16]


def _points(spec: CampaignSpec) -> list[dict[str, FactorValue]]:
    if spec.design == "grid":
        keys = [k for k, _ in spec.grid]
        return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(v for _, v in spec.grid))]
    if spec.design == "list":
        return [dict(row) for row in spec.cases]
    assert spec.random is not None
    d = spec.random
    factors = spec.factors()
    rng = np.random.default_rng(d.seed)
    points = []
    for _ in range(d.samples):
        point: dict[str, FactorValue] = {}
        for key, (lo, hi) in d.ranges:
            if factors[key].kind is int:
                point[key] = int(rng.integers(int(lo), int(hi), endpoint=True))
            else:
                point[key] = float(rng.uniform(lo, hi))
        for key, values in d.choices:
            point[key] = values[int(rng.integers(len(values)))]
        keys = [k for k, _ in d.cross]
        for combo in itertools.product(*(v for _, v in d.cross)):
            points.append({**point, **dict(zip(keys, combo, strict=True))})
    return points


def expand(spec: CampaignSpec) -> list[Case]:
    """Every case of the campaign, in run order."""
    cases = []
    points = _points(spec)
    for kind in spec.kinds:
        base = {k: f.default for k, f in KINDS[kind].items()}
        base.update({k: f.default for k, f in spec.prefixed})
        base.update(dict(spec.fixed))
        for point in points:
            factors = {**base, **point}
            for r in range(spec.repeats):
                cases.append(Case(kind, factors, r, case_id(kind, factors, r)))
    return cases


def varied_factors(cases: list[Case]) -> list[str]:
    """The factors (and ``kind``) whose value differs between cases, in a stable order."""
    out = ["kind"] if len({c.kind for c in cases}) > 1 else []
    keys = list(cases[0].factors) if cases else []
    return out + [k for k in keys if len({c.factors[k] for c in cases}) > 1]
