"""Campaigns end to end: real cases (WC1 on the real model, WC2 as a full SITL session flown by MAVSDK)
in real worker processes, through the CLI; the results table, --limit, --resume, the report, a case
past its deadline and a case that cannot run."""

from __future__ import annotations

import json
import math

import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from atdm_sitl.campaign.backends import LocalBackend
from atdm_sitl.campaign.runner import run_campaign
from atdm_sitl.campaign.spec import load_campaign
from atdm_sitl.cli import main
from tests.support import arrow_pools
from tests.support.campaign_specs import short_wc1, short_wc2

arrow_pools.start()


@pytest.fixture(scope="module")
def wc1_campaign(tmp_path_factory):
    root = tmp_path_factory.mktemp("wc1")
    spec = root / "wc1.toml"
    spec.write_text(short_wc1("wc1-short"))
    out = root / "out"
    result = CliRunner().invoke(main, ["campaign", "run", str(spec), "--out", str(out), "--jobs", "2", "--limit", "2"])
    assert result.exit_code == 0, result.output
    return spec, out, result.output


def test_run_writes_one_row_per_case_up_to_the_limit(wc1_campaign):
    _, out, output = wc1_campaign
    assert "2 cases (0 failed)" in output
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert [r["gravity"] for r in rows] == ["rest", "inertial"]
    for r in rows:
        assert r["status"] == "ok" and r["reason"] == "" and r["node"]
        assert r["wall_s"] > 0 and r["sim_time_s"] > 2.0  # both arms: lead-in, 1 s of motion, settle
        assert 0 < r["force_ratio_rmsv"] < 2 and math.isfinite(r["atdm_torque_mav"])
        case = json.loads((out / "cases" / r["case_id"] / "case.json").read_text())
        assert case["factors"]["gravity"] == r["gravity"] and {"atdm-sitl", "mujoco"} <= set(case["versions"])
        summary = json.loads((out / "cases" / r["case_id"] / "summary.json").read_text())
        assert summary["ratio"]["force"]["rmsv"] == pytest.approx(r["force_ratio_rmsv"])
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["case_id", "kind", "repeat", "duration_s"] and "force_ratio_rmsv" in header


def test_resume_keeps_completed_cases_and_runs_the_rest(wc1_campaign):
    spec, out, _ = wc1_campaign
    before = {p.name: (p / "result.json").stat().st_mtime_ns for p in (out / "cases").iterdir()}
    result = CliRunner().invoke(main, ["campaign", "run", str(spec), "--out", str(out), "--resume"])
    assert result.exit_code == 0, result.output
    assert "3 cases (0 failed, 2 kept from before)" in result.output
    after = {p.name: (p / "result.json").stat().st_mtime_ns for p in (out / "cases").iterdir()}
    assert len(after) == 3 and all(after[k] == v for k, v in before.items())
    assert len(pq.read_table(out / "results.parquet")) == 3


def test_report_json_shape_and_plots(wc1_campaign):
    _, out, _ = wc1_campaign
    result = CliRunner().invoke(main, ["campaign", "report", str(out), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    assert set(doc) == {"cases", "failed", "groups"} and doc["failed"] == 0
    assert doc["cases"] == len(json.loads((out / "campaign.json").read_text())["cases"])
    for g in doc["groups"]:
        assert set(g) == {"factors", "n", "success_rate", "success_ci95", "metrics"}
        assert g["factors"]["kind"] == "wc1" and g["n"] == 1 and g["success_rate"] == 1.0
        lo, hi = g["success_ci95"]
        assert 0 < lo < 1 == hi  # Wilson: one success of one is not certainty
        m = g["metrics"]["force_ratio_rmsv"]
        assert m["ci95"] == [m["mean"], m["mean"]]  # one value per group: no spread to estimate
    table = CliRunner().invoke(main, ["campaign", "report", str(out)])
    assert table.exit_code == 0, table.output
    assert "success rate" in table.output and "gravity=rest" in table.output
    assert (out / "plots" / "force_ratio_rmsv.png").stat().st_size > 0


def test_a_case_past_its_deadline_fails_and_the_campaign_goes_on(tmp_path):
    spec = tmp_path / "slow.toml"
    spec.write_text(short_wc1("wc1-short", deadline_s=0.5))
    outcome = run_campaign(load_campaign(spec), tmp_path / "out", LocalBackend(1), limit=2)
    assert (outcome.cases, outcome.failed) == (2, 2)
    rows = pq.read_table(tmp_path / "out" / "results.parquet").to_pylist()
    assert [r["status"] for r in rows] == ["failed", "failed"]
    assert all(r["reason"].startswith("deadline: still running after 0.5 s") for r in rows)


def test_a_wc2_session_case_and_a_case_that_cannot_run(tmp_path, monkeypatch):
    pytest.importorskip("mavsdk.asyncio")
    monkeypatch.delenv("PX4_SITL_BIN", raising=False)
    spec = tmp_path / "wc2.toml"
    spec.write_text(short_wc2("wc2-short", 7, ("embedded", "px4")))
    outcome = run_campaign(load_campaign(spec), tmp_path / "out", LocalBackend(2))
    assert (outcome.cases, outcome.failed) == (2, 1)
    ok, px4 = pq.read_table(tmp_path / "out" / "results.parquet").to_pylist()
    assert ok["status"] == "ok" and ok["autopilot"] == "embedded" and ok["seed"] == 7
    assert ok["position_ratio_rmsv"] == pytest.approx(ok["atdm_position_rmsv"] / ok["serial_position_rmsv"])
    assert ok["sim_time_s"] > 20 and len(ok["trace_sha256"]) == 64
    for arm in ("atdm", "serial"):
        session = json.loads((tmp_path / "out" / "cases" / ok["case_id"] / arm / "summary.json").read_text())
        assert session["sim_time_s"] > 0 and session["autopilot_exit_code"] == 0
        # The worker forked its autopilot from its template process, not from a fresh interpreter.
        run_log = (tmp_path / "out" / "cases" / ok["case_id"] / arm / "run.log").read_text()
        assert "forking the embedded autopilot from its template process" in run_log
    assert px4["status"] == "failed" and "PX4_SITL_BIN" in px4["reason"]
    assert math.isnan(px4["position_ratio_rmsv"])


def test_a_wc2_case_run_twice_gives_the_same_trace_and_metrics(tmp_path):
    """The embedded autopilot takes off on simulation time (studies/hover.py): two runs of one case,
    each with its own sessions, autopilot processes and MAVSDK, fly bit-identical truth."""
    pytest.importorskip("mavsdk.asyncio")
    from atdm_sitl.campaign.design import expand
    from atdm_sitl.campaign.jobs import run_case

    spec = tmp_path / "wc2.toml"
    spec.write_text(short_wc2("wc2-twice", 3))
    (case,) = expand(load_campaign(spec))
    first, second = (run_case(case, tmp_path / name) for name in ("first", "second"))
    assert first.status == second.status == "ok", (first.reason, second.reason)
    assert len(first.trace_sha256) == 64 and first.trace_sha256 == second.trace_sha256
    assert first.metrics == second.metrics  # every metric, to the last bit
    assert all(math.isfinite(v) for v in first.metrics.values())


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["nope"], "no such file, nor a packaged campaign"),
        (["wc1-sweep", "--address", "auto"], "--address is for --backend ray"),
    ],
)
def test_usage_errors_are_one_line_and_exit_2(tmp_path, args, message):
    result = CliRunner().invoke(main, ["campaign", "run", *args, "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and message in result.output and "Traceback" not in result.output
