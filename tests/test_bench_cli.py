"""``atdm-sitl bench --quick --json``: every figure is measured and reported with its target (no
timing assertions: the figures of a quick run mean little, their presence and shape do)."""

from __future__ import annotations

import json
import math

import pytest
from click.testing import CliRunner

from atdm_sitl.cli import main

EXPECTED = {
    "mj_step",
    "plant_step",
    "hil_echo",
    "hil_over_mj_step",
    "hil_floor",
    "sitl_embedded",
    "wc1_both_arms",
    "wc1_sweep",
    "can_round_trip",
    "can_devices_step",
    "recording_overhead",
    "tick_mj_step_x4",
    "tick_plant_step",
    "tick_truth",
    "tick_sensors",
    "tick_encode",
    "tick_decode",
    "tick_actuate",
    "case_overhead_s",
    "case_overhead_cold_s",
    "campaign_jobs1_rtf",
    "campaign_jobs2_rtf",
    "campaign_scaling",
    "grasp_session",
    "grasp_cpu_simulator",
    "grasp_cpu_autopilot",
    "grasp_cpu_mission",
}
TARGETS = {
    "hil_echo": 40.0,
    "hil_over_mj_step": 3.0,
    "sitl_embedded": 20.0,
    "wc1_both_arms": 2.0,
    "wc1_sweep": 30.0,
    "case_overhead_s": 0.5,
    "campaign_scaling": 1.7,
    "grasp_session": 25.0,
}


def test_bench_quick_json_reports_every_figure_with_its_target():
    result = CliRunner().invoke(main, ["bench", "--quick", "--json", "--instance", "89"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    assert set(report["machine"]) == {"nproc", "cpu", "load_1min"} and report["machine"]["nproc"] >= 1
    figures = report["figures"]
    assert set(figures) == EXPECTED
    for name, f in figures.items():
        assert set(f) >= {"name", "what", "value", "unit", "target", "target_kind", "met", "ratio"}, name
        assert f["name"] == name and f["what"] and f["unit"]
        assert (math.isfinite(f["value"]) and f["value"] > 0) or name == "recording_overhead", (name, f)
        if f["target"] is not None:
            assert f["met"] in (True, False) and f["ratio"] == f["value"] / f["target"], (name, f)
    for name, target in TARGETS.items():
        assert figures[name]["target"] == target, name
    # devices vs mj_step: the target is the mj_step cost of the same run, in us per 1 ms step
    assert figures["can_devices_step"]["target"] == pytest.approx(1e3 / figures["mj_step"]["value"])
