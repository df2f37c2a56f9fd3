"""Working conditions 2 and 3 end to end: full SITL sessions (plant + HIL server + the embedded autopilot
process over real sockets), flown by real MAVSDK, the arm moved on the plant side, both arms.

Short runs (one 10 s period of motion each) to keep CI time down: wc3 through the CLI in a
subprocess (``--json`` stdout must parse: MAVSDK's C++ log is kept off it), wc2 through the library
with a shorter settle. A PX4 variant runs when ``PX4_SITL_BIN`` is set.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from atdm_sitl.cli import main
from atdm_sitl.errors import UsageError
from atdm_sitl.studies import hover, motions

pytest.importorskip("mavsdk.asyncio")
RERUN = Path(sys.executable).with_name("rerun")
CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]


def _check_shape(doc: dict, *, upright_after_landing: bool = True) -> None:
    for arm in ("atdm", "serial"):
        for key in ("position", "attitude", "tilt", "heading"):
            m = doc[arm][key]
            assert set(m) == {"mav", "rmsv"}
            assert math.isfinite(m["mav"]) and math.isfinite(m["rmsv"])
            assert 0 < m["mav"] <= m["rmsv"]  # RMS >= mean of a magnitude
        assert isinstance(doc["instability"][arm], bool)
        assert doc["sessions"][arm]["ended_by"] == "done"
        assert doc["sessions"][arm]["final_on_ground"] is True
        if upright_after_landing:  # landed with the arm stowed: on its feet, not tipped over by the arm
            assert doc["sessions"][arm]["final_tilt_deg"] < 10.0
    for key in ("position", "attitude", "tilt", "heading"):
        r = doc["ratio"][key]
        assert r["rmsv"] == pytest.approx(doc["atdm"][key]["rmsv"] / doc["serial"][key]["rmsv"])
    assert doc["assumptions"]["instability"] == doc["instability"]["criterion"]


def _verify_rrd(path: Path) -> None:
    assert path.is_file() and path.stat().st_size > 0
    verify = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr


@pytest.fixture(scope="module")
def wc3_cli(tmp_path_factory):
    out = tmp_path_factory.mktemp("wc3")
    # Two periods of the motion: the growth test compares whole periods (studies.hover, Instability).
    proc = subprocess.run(
        CLI + ["experiment", "wc3", "--json", "-o", str(out), "--duration", "20", "--instance", "86"],
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout), out, proc.stderr


@pytest.mark.slow
def test_wc3_cli_json_outputs_and_recordings(wc3_cli):
    doc, out, stderr = wc3_cli
    assert doc["condition"] == "wc3"
    _check_shape(doc)
    assert "real time" in stderr  # progress went to stderr, stdout was the JSON alone
    for name in ("wc3_atdm.csv", "wc3_serial.csv", "wc3_deviation.png", "wc3_components.png"):
        assert (out / name).stat().st_size > 0
    csv = np.genfromtxt(out / "wc3_atdm.csv", delimiter=",", names=True)
    window = csv["in_metrics_window"] == 1
    assert csv["time_s"][window].max() == pytest.approx(20.0, abs=0.01)  # two whole periods, t in [0, 20)
    assert np.mean(csv["dp_abs_m"][window]) == pytest.approx(doc["atdm"]["position"]["mav"], rel=1e-6)
    # The arm really moved on the plant side: the elbow followed the commanded sinusoid.
    assert np.ptp(csv["th1_rad"][window]) > 1.2
    for arm in ("atdm", "serial"):
        _verify_rrd(out / f"{arm}.rrd")
        assert doc["sessions"][arm]["recording"] == str(out / f"{arm}.rrd")


@pytest.mark.slow
def test_wc3_atdm_displaces_the_hover_less_than_serial(wc3_cli):
    """The paper's point, in the condition where it is robust (elbow and wrist moving): with the
    actuators on the base the vehicle deviates less, in position and in attitude, and stays stable."""
    doc, _, _ = wc3_cli
    print(json.dumps({k: doc[k] for k in ("atdm", "serial", "ratio", "instability")}, indent=1))
    assert doc["ratio"]["position"]["rmsv"] < 0.8
    assert doc["ratio"]["tilt"]["rmsv"] < 1.0  # (the heading part carries the autopilot's heading drift)
    assert doc["instability"]["atdm"] is False
    assert doc["atdm"]["position_max_m"] < 0.5


@pytest.mark.slow
def test_wc2_library_both_arms_bounded(vehicle, tmp_path):
    options = hover.HoverOptions(condition="wc2", duration_s=20.0, settle_s=5.0, instance=87)
    result = hover.run_hover(vehicle, options, tmp_path, record=False)
    doc = result.to_json()
    _check_shape(doc)
    for r in (result.atdm, result.serial):
        assert not r.stability.unstable
        assert r.position_max_m < 0.3  # wrist-only motion: the hover holds
        assert math.degrees(r.attitude_max_rad) < 5.0
    for run in result.runs:
        assert run.recording is None and not (tmp_path / f"{run.arm}.rrd").exists()
        assert run.session["landed"]
        # the elbow held zero, the wrist roll swung its pi/2
        assert np.abs(run.commanded_angles_rad[run.window, 0]).max() == 0.0
        assert np.ptp(run.angles_rad[run.window, 3]) > 2.5


@pytest.mark.px4
@pytest.mark.skipif(not os.environ.get("PX4_SITL_BIN"), reason="PX4_SITL_BIN not set")
def test_wc3_with_px4(vehicle, tmp_path):
    from atdm_sitl.campaign.ports import lease_instance

    # PX4 gives each instance its own API port only below 10 (HoverOptions refuses the others).
    with lease_instance(range(10), deadline_s=120.0) as lease:
        options = hover.HoverOptions(
            condition="wc3",
            duration_s=10.0,
            settle_s=5.0,
            instance=lease.instance,
            autopilot="px4",
            px4_bin=Path(os.environ["PX4_SITL_BIN"]),
        )
        result = hover.run_hover(vehicle, options, tmp_path, record=True)
    doc = result.to_json()
    print(json.dumps({k: doc[k] for k in ("atdm", "serial", "ratio", "instability", "sessions")}, indent=1))
    # PX4's landing sometimes tips the serial-arm vehicle over at touchdown ("Attitude failure (roll)"):
    # after the metrics window, so reported (sessions.final_tilt_deg), not asserted here.
    _check_shape(doc, upright_after_landing=False)
    _verify_rrd(tmp_path / "atdm.rrd")
    assert result.position_ratio.rmsv < 1.0


# ---- fast: options and the instability criterion on synthetic runs ---------------------------------


@pytest.mark.parametrize(
    "args",
    [
        ["--duration", "0"],
        ["--duration", "nan"],
        ["--instance", "-1"],
        ["--autopilot", "px4"],
        ["--autopilot", "gazebo"],
    ],
)
def test_bad_values_are_usage_errors(args, monkeypatch):
    monkeypatch.delenv("PX4_SITL_BIN", raising=False)
    for wc in ("wc2", "wc3"):
        result = CliRunner().invoke(main, ["experiment", wc, *args])
        assert result.exit_code == 2, result.output


def test_px4_instances_from_10_on_are_refused_before_any_session(tmp_path, monkeypatch):
    """From instance 10 on PX4 sends every instance's API link to one port (14549): the options
    refuse it before either arm's session starts; below 10 MAVSDK listens on 14540+N."""
    monkeypatch.delenv("PX4_SITL_BIN", raising=False)
    px4_bin = tmp_path / "px4"
    px4_bin.write_text("")
    with pytest.raises(UsageError, match="use an instance below 10"):
        hover.HoverOptions(condition="wc3", autopilot="px4", px4_bin=px4_bin, instance=10)
    assert hover.HoverOptions(autopilot="px4", px4_bin=px4_bin, instance=9).api_url() == "udpin://127.0.0.1:14549"
    assert hover.HoverOptions(instance=12).api_url() == "udpin://127.0.0.1:14552"
    result = CliRunner().invoke(
        main, ["experiment", "wc3", "--autopilot", "px4", "--px4-bin", str(px4_bin), "--instance", "10"]
    )
    assert result.exit_code == 2 and "use an instance below 10" in result.output, result.output


def _synthetic_run(growth_1_s: float, duration_s: float = 30.0, climb_m_s: float = 0.0) -> hover.HoverRun:
    t = np.arange(-1.5, duration_s, 0.004)
    env = 0.05 * np.exp(growth_1_s * np.clip(t, 0, None))
    dp = np.column_stack([env * np.sin(2 * np.pi * t / 5), env * np.cos(2 * np.pi * t / 10), -climb_m_s * t])
    att = 0.01 * np.exp(growth_1_s * np.clip(t, 0, None)) * (1.1 + np.sin(2 * np.pi * t / 10))
    n = len(t)
    rpy = np.column_stack([att, 0 * t, 0.001 * t])  # tilt = att, plus a steady heading drift of 0.057 deg/s
    return hover.HoverRun(
        "atdm",
        t,
        (t >= 0) & (t < duration_s),
        dp,
        np.zeros(3),
        dp,
        att,
        rpy,
        att,
        np.zeros((n, 4)),
        np.zeros((n, 4)),
        False,
        {},
        None,
    )


def test_instability_flags_growth_not_a_steady_oscillation():
    motion = motions.working_condition_3()
    steady = hover.stability(_synthetic_run(0.0), motion, 30.0)
    assert not steady.unstable and steady.segment_s == 10.0
    assert abs(steady.position_growth_rate_1_s) < 0.01
    assert steady.heading_drift_deg_s == pytest.approx(math.degrees(0.001), rel=1e-6)  # reported, not flagged
    growing = hover.stability(_synthetic_run(0.05), motion, 30.0)  # x2.7 over 20 s
    assert growing.unstable and not growing.diverged
    assert growing.position_growth_rate_1_s == pytest.approx(0.05, rel=0.1)
    # A slow climb of the hover point (0.5 m over the run) is drift, not a growing oscillation.
    climbing = hover.stability(_synthetic_run(0.0, climb_m_s=0.5 / 30), motion, 30.0)
    assert not climbing.unstable and climbing.position_drift_m == pytest.approx(0.5 * 20 / 30, rel=0.01)
    assert steady.growth_assessed and growing.growth_assessed
    # One period only: no two segments of the same excitation, so divergence is all that is checked.
    short = hover.stability(_synthetic_run(0.15, 10.0), motion, 10.0)
    assert not short.growth_assessed and short.segment_s == 10.0 and not short.unstable
    diverged = hover.stability(dataclasses.replace(_synthetic_run(0.15, 10.0), diverged=True), motion, 10.0)
    assert diverged.unstable and diverged.diverged
    # Two periods, the second's oscillation 2.1x the first's (a 0.075 1/s growth): flagged.
    assert hover.stability(_synthetic_run(0.075, 20.0), motion, 20.0).unstable
