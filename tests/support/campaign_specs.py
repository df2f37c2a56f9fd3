"""Test helper (not collected): campaign files the campaign tests share."""

from __future__ import annotations


def short_wc1(name: str, deadline_s: float | None = None, link_com: bool = False) -> str:
    """A WC1 campaign of 1 s cases on a grid over the gravity compensation (and, with ``link_com``, the
    link centres of mass): three cases, or six."""
    deadline = "" if deadline_s is None else f"deadline_s = {deadline_s:g}"
    link_coms = 'link_com = ["midpoint", "origin"]' if link_com else ""
    return f"""
name = "{name}"
kind = "wc1"
{deadline}
[factors]
duration_s = 1.0
[design]
type = "grid"
[design.values]
gravity = ["rest", "inertial", "total"]
{link_coms}
"""


def short_wc2(name: str, seed: int, autopilots: tuple[str, ...] = ("embedded",)) -> str:
    """A WC2 campaign of short cases (2 s of motion after a 2 s settle, 1 s poses), one case per
    autopilot: two full SITL sessions per case, about a minute of simulation."""
    cases = ", ".join(f'{{autopilot = "{a}"}}' for a in autopilots)
    return f"""
name = "{name}"
kind = "wc2"
deadline_s = 600
[factors]
duration_s = 2.0
settle_s = 2.0
pose_s = 1.0
seed = {seed}
[design]
type = "list"
cases = [{cases}]
"""
