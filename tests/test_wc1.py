"""Working condition 1 on the real plant: the complete analytic model against the mount sensor, the
gravity modes, the paper's formula (docs/model.md §7.1), and the ``experiment wc1`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from atdm_sitl.cli import main
from atdm_sitl.studies import wc1, wc1_report
from atdm_sitl.studies.metrics import relative_rms_error

# One whole wrist period (10 s) after the smooth start: the metrics cover whole periods.
DURATION_S = 10.0


@pytest.fixture(scope="module")
def result(vehicle):
    return wc1.run_wc1(vehicle, wc1.Wc1Options(duration_s=DURATION_S))


@pytest.mark.parametrize("gravity", ["rest", "inertial", "total"])
def test_complete_model_agrees_with_the_mount_sensor_within_2_percent_rms(result, gravity):
    for run in result.runs:
        meas, model = run.measured(gravity).window(run.window), run.model(gravity).window(run.window)
        assert relative_rms_error(model.force_frd_n, meas.force_frd_n) < 0.02, (run.variant, gravity)
        assert relative_rms_error(model.torque_frd_n_m, meas.torque_frd_n_m) < 0.02, (run.variant, gravity)


def test_the_run_is_the_commanded_motion_with_tight_virtual_couplings(result):
    for run in result.runs:
        assert run.coupling_error_max_rad < 1e-3
        # The servos lag the sinusoid a little; the disturbance of the commanded trajectory (perfect
        # tracking, rigid cables) is then within a few per cent of the measured one.
        meas = run.measured("rest").window(run.window)
        ideal = run.model("rest", commanded=True).window(run.window)
        rms = lambda x: float(np.sqrt(np.mean(np.sum(x**2, axis=1))))
        assert rms(ideal.force_frd_n) == pytest.approx(rms(meas.force_frd_n), rel=0.03)
        assert rms(ideal.torque_frd_n_m) == pytest.approx(rms(meas.torque_frd_n_m), rel=0.03)
        assert run.time_s[run.window][0] == pytest.approx(0.0, abs=1e-9)
        assert run.window.sum() == round(DURATION_S / 0.001)


def test_gravity_modes_differ_only_by_the_arms_weight(result, vehicle):
    g = vehicle.environment.gravity_m_s2
    for run in result.runs:
        total, rest, inertial = (run.measured(x).window(run.window) for x in ("total", "rest", "inertial"))
        # the weight is constant: removing it (rest) or gravity altogether (inertial) leaves the same force
        assert np.abs(rest.force_frd_n - inertial.force_frd_n).max() < 1e-9
        assert np.mean(total.force_frd_n[:, 2]) == pytest.approx(run.mass_model.mass_kg * g, rel=1e-3)
        # but the torque keeps the moment of the moving weight in "rest", and it dominates at WC1's pace
        # (compared as RMS magnitudes, the metric the study reports: the peaks of the two coincide in
        # time only by chance of the capstans' reaction sense)
        rms = lambda x: float(np.sqrt(np.mean(np.sum(x**2, axis=1))))
        assert rms(rest.torque_frd_n_m) > 3 * rms(inertial.torque_frd_n_m)


def test_reference_formula_force_is_zero_and_its_completion_matches_the_sensor(result):
    for run in result.runs:
        ref = run.reference("rest")
        w = run.window
        assert np.all(ref.force_printed_frd_n == 0)
        meas = run.measured("rest")
        assert relative_rms_error(ref.force_completed_frd_n[w], meas.force_frd_n[w]) < 0.02


def test_atdm_disturbs_less_than_the_serial_arm_and_ratios_are_derived(result):
    assert result.atdm.force.rmsv < result.serial.force.rmsv
    assert result.atdm.torque.rmsv < result.serial.torque.rmsv
    assert result.force_ratio.mav == pytest.approx(result.atdm.force.mav / result.serial.force.mav)
    assert result.torque_ratio.rmsv == pytest.approx(result.atdm.torque.rmsv / result.serial.torque.rmsv)
    # the capstans' reflected rotor inertia is part of the atdm torque, and only there
    assert result.atdm.capstan_reaction_torque.rmsv > 0 and result.serial.capstan_reaction_torque.rmsv == 0


def test_outputs_are_written(result, tmp_path):
    paths = wc1_report.write_outputs(result, tmp_path)
    names = {p.name for p in paths}
    assert names == {"wc1_atdm.csv", "wc1_serial.csv", "wc1_disturbance.png", "wc1_components.png"}
    header = (tmp_path / "wc1_atdm.csv").read_text().splitlines()[0].split(",")
    data = np.loadtxt(tmp_path / "wc1_atdm.csv", delimiter=",", skiprows=1)
    assert data.shape == (len(result.runs[0].time_s), len(header))
    col = header.index("F_measured_abs_n")
    win = data[:, header.index("in_metrics_window")] == 1
    assert np.mean(data[win, col]) == pytest.approx(result.atdm.force.mav, rel=1e-6)
    assert (tmp_path / "wc1_disturbance.png").read_bytes()[:4] == b"\x89PNG"


def test_cli_json_has_the_documented_shape(tmp_path):
    res = CliRunner().invoke(main, ["experiment", "wc1", "--json", "--duration", "0.5", "-o", str(tmp_path)])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert set(out) == {"atdm", "serial", "ratio", "assumptions"}
    for key in ("atdm", "serial", "ratio"):
        assert set(out[key]) == {"force", "torque"}
        for q in ("force", "torque"):
            assert set(out[key][q]) == {"mav", "rmsv"} and all(np.isfinite(list(out[key][q].values())))
    assert out["ratio"]["force"]["mav"] == pytest.approx(out["atdm"]["force"]["mav"] / out["serial"]["force"]["mav"])
    a = out["assumptions"]
    for key in (
        "gravity",
        "link_com",
        "serial_actuator_placement",
        "actuator_kinds",
        "mount",
        "duration_s",
        "physics_dt_s",
        "motion",
    ):
        assert key in a
    assert a["duration_s"] == 0.5 and a["gravity"] == "rest"
    assert (tmp_path / "wc1_serial.csv").exists()


def test_cli_table_and_bad_input(tmp_path):
    res = CliRunner().invoke(main, ["experiment", "wc1", "--duration", "0.3"])
    assert res.exit_code == 0, res.output
    assert "ATDM/serial" in res.stdout and "mount sensor" in res.stdout
    bad = CliRunner().invoke(main, ["experiment", "wc1", "--duration", "0"])
    assert bad.exit_code == 2
    bad = CliRunner().invoke(main, ["experiment", "wc1", "--gravity", "sideways"])
    assert bad.exit_code == 2
    assert CliRunner().invoke(main, ["experiment", "--help"]).exit_code == 0


def test_sweep_varies_the_open_choices_and_reuses_runs(vehicle):
    cases = (
        wc1.SweepCase("qdd_ne30_36", "link_com", "midpoint", "rest"),
        wc1.SweepCase("qdd_ne30_36", "link_com", "midpoint", "inertial"),
        wc1.SweepCase("qdd_ne30_36", "joint", "midpoint", "rest"),
        wc1.SweepCase("xm430_w350", "link_com", "origin", "rest"),
    )
    res = wc1.run_sweep(vehicle, wc1.Wc1Options(duration_s=1.0), cases)
    rows = res.rows
    assert len(rows) == 4 and len(wc1.sweep_cases()) == 16
    # same runs, read without gravity: the force is unchanged, the torque is not
    assert rows[1].atdm.force.rmsv == pytest.approx(rows[0].atdm.force.rmsv, rel=1e-9)
    assert rows[1].atdm.torque.rmsv != pytest.approx(rows[0].atdm.torque.rmsv, rel=1e-3)
    # the serial placement changes only the serial arm
    assert rows[2].atdm.torque.rmsv == rows[0].atdm.torque.rmsv
    assert rows[2].serial.torque.rmsv != pytest.approx(rows[0].serial.torque.rmsv, rel=1e-3)
    for row in rows:
        for arm in (row.atdm, row.serial):
            assert arm.model_force_error < 0.02 and arm.model_torque_error < 0.02
    case = cases[3].vehicle(vehicle)
    assert case.actuator("wrist_pitch").kind == "xm430_w350" and case.arm.link_com == "origin"
    assert set(res.to_json()) == {"cases", "assumptions"}


def test_wc1_writes_one_verified_recording_per_arm_without_changing_the_result(vehicle, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    plain = wc1.run_wc1(vehicle, wc1.Wc1Options(duration_s=2.0))
    recorded = wc1.run_wc1(vehicle, wc1.Wc1Options(duration_s=2.0, record_dir=tmp_path))
    assert recorded.force_ratio.rmsv == plain.force_ratio.rmsv
    assert recorded.torque_ratio.rmsv == plain.torque_ratio.rmsv
    rerun = Path(sys.executable).with_name("rerun")
    for arm in ("atdm", "serial"):
        rrd = tmp_path / f"wc1_{arm}.rrd"
        verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
        assert verify.returncode == 0, verify.stderr
