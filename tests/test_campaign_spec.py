"""The campaign file loader and the design's expansion into cases (no sessions run here)."""

from __future__ import annotations

import tomllib

import pytest

from atdm_sitl.campaign.design import case_id, expand, varied_factors
from atdm_sitl.campaign.spec import load_campaign, packaged_names, parse_campaign
from atdm_sitl.errors import CampaignFileError

BASE = """
name = "t"
kind = "wc2"
[factors]
duration_s = 5.0
[design]
type = "grid"
[design.values]
seed = [1, 2, 3]
"""


def _parse(text: str):
    return parse_campaign(tomllib.loads(text), "c.toml")


def test_grid_expands_with_defaults_and_stable_ids():
    spec = _parse(BASE)
    cases = expand(spec)
    assert [c.factors["seed"] for c in cases] == [1, 2, 3]
    assert all(c.factors["duration_s"] == 5.0 and c.factors["altitude_m"] == 5.0 for c in cases)
    assert len({c.case_id for c in cases}) == 3
    assert cases[0].case_id == case_id("wc2", dict(cases[0].factors), 0)
    assert [c.case_id for c in expand(_parse(BASE))] == [c.case_id for c in cases]  # stable
    assert varied_factors(cases) == ["seed"]


def test_repeats_and_kind_lists():
    doc = tomllib.loads(BASE)
    doc["repeats"], doc["kind"] = 2, ["wc2", "wc3"]
    cases = expand(parse_campaign(doc, "c.toml"))
    assert len(cases) == 12 and [c.repeat for c in cases[:2]] == [0, 1]
    assert cases[0].case_id != cases[1].case_id  # the repeat index is part of the id
    assert varied_factors(cases) == ["kind", "seed"]


def test_random_design_is_seeded_and_in_range():
    text = """
name = "r"
kind = "wc1"
[design]
type = "random"
samples = 7
seed = 42
[design.ranges]
duration_s = [1.0, 2.0]
[design.choices]
gravity = ["rest", "inertial"]
"""
    a, b = expand(_parse(text)), expand(_parse(text))
    assert len(a) == 7 and [c.factors for c in a] == [c.factors for c in b]
    assert all(1.0 <= c.factors["duration_s"] <= 2.0 for c in a)
    assert {c.factors["gravity"] for c in a} <= {"rest", "inertial"}


def test_list_design():
    text = """
name = "l"
kind = "wc1"
[design]
type = "list"
cases = [{gravity = "rest"}, {gravity = "total", duration_s = 3.0}]
"""
    cases = expand(_parse(text))
    assert [(c.factors["gravity"], c.factors["duration_s"]) for c in cases] == [("rest", 20.0), ("total", 3.0)]


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(kind="paint"), "c.toml: kind: must be one of wc1, wc2, wc3, grasp, survey"),
        (lambda d: d.update(kind=["wc1", "wc2"]), "c.toml: kind: kinds of one campaign must share"),
        (lambda d: d.update(colour="red"), "c.toml: colour: unknown key"),
        (lambda d: d["factors"].update(duration_s=-1.0), "c.toml: factors.duration_s: must be in [0.1, 3600]"),
        (lambda d: d["factors"].update(gravity="rest"), "c.toml: factors.gravity: is not a factor of wc2"),
        (lambda d: d["factors"].update(seed=3), "c.toml: design.values.seed: is also set in [factors]"),
        (lambda d: d["design"]["values"].update(seed=[]), "c.toml: design.values.seed: must be a non-empty array"),
        (lambda d: d["design"]["values"].update(seed=[1.5]), "c.toml: design.values.seed: must be an integer"),
        (lambda d: d["design"].update(type="sobol"), "c.toml: design.type: must be one of grid, random, list"),
        (lambda d: d.pop("design"), "c.toml: design: missing"),
        (lambda d: d.update(repeats=0), "c.toml: repeats: must be an integer >= 1"),
    ],
)
def test_errors_name_file_key_and_problem(edit, message):
    doc = tomllib.loads(BASE)
    edit(doc)
    with pytest.raises(CampaignFileError) as err:
        parse_campaign(doc, "c.toml")
    assert str(err.value).startswith(message)


def test_packaged_campaigns_load(tmp_path):
    assert {"wc23-seeds", "wc1-sweep"} <= set(packaged_names())
    wc23 = expand(load_campaign("wc23-seeds"))
    for kind in ("wc2", "wc3"):
        assert len({c.factors["seed"] for c in wc23 if c.kind == kind}) >= 20
    assert len(expand(load_campaign("wc1-sweep"))) == 16
    bad = tmp_path / "bad.toml"
    bad.write_text("name = ")
    with pytest.raises(CampaignFileError, match="bad.toml: not valid TOML"):
        load_campaign(bad)
    with pytest.raises(CampaignFileError, match="no such file, nor a packaged campaign"):
        load_campaign("nope")
