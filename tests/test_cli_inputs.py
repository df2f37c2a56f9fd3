"""Bad numbers and unwritable outputs are one clear line and exit code 2, before any work starts."""

from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from atdm_sitl.cli import main

NON_FINITE = [
    ["design", "antiparallelogram", "--rc", "nan", "--w", "12"],
    ["design", "antiparallelogram", "--rc", "40", "--w", "inf"],
    ["can", "bus-load", "--rate", "-5"],
    ["can", "bus-load", "--rate", "nan"],
    ["can", "bus-load", "--servo-rate", "0"],
    ["experiment", "wc1", "--duration", "nan"],
    ["experiment", "wc2", "--duration", "inf"],
    ["workspace", "--case", "hover", "-o", "out", "--alpha-m", "nan"],
    ["autopilot", "--duration", "nan"],
    ["run", "--duration", "inf"],
    ["run", "--duration", "nan"],
    ["run", "--speed", "inf"],
    ["run", "--speed", "-1"],
    ["run", "--peer-timeout", "-1"],
    ["run", "--peer-timeout", "nan"],
    ["demo", "--side", "nan"],
    ["demo", "--altitude", "inf"],
    ["demo", "--speed", "nan"],
]


@pytest.mark.parametrize("args", NON_FINITE, ids=lambda a: " ".join(a))
def test_non_finite_or_out_of_range_numbers_exit_2(args, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2, f"{args}: exit {result.exit_code}\n{result.output}"
    assert isinstance(result.exception, SystemExit)
    assert "Traceback" not in result.output
    assert not any(tmp_path.iterdir()), "nothing is written for a refused command"


UNWRITABLE = [
    ["model", "export", "-o", "/proc/x.xml"],
    ["design", "antiparallelogram", "-o", "/proc/zz"],
    ["workspace", "--case", "hover", "-o", "/proc/ws"],
    ["experiment", "wc1", "-o", "/proc/wc1"],
    ["can", "serve", "--buses-json", "/proc/buses.json"],
    ["run", "--out", "/proc/run"],
    ["run", "--record", "/proc/flight.rrd"],
    ["run", "--can", "--can-log", "/proc/can.blf"],
    ["demo", "--out", "/proc/demo"],
]


@pytest.mark.parametrize("args", UNWRITABLE, ids=lambda a: " ".join(a))
def test_unwritable_outputs_name_the_path_and_the_reason(args):
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 2, f"{args}: exit {result.exit_code}\n{result.output}"
    assert isinstance(result.exception, SystemExit)
    assert "/proc/" in result.output and "cannot write" in result.output
    assert "Traceback" not in result.output


def test_a_file_where_a_directory_is_needed_is_refused(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = CliRunner().invoke(main, ["design", "antiparallelogram", "-o", str(blocker / "sub")])
    assert result.exit_code == 2
    assert "cannot write" in result.output


def test_antiparallelogram_writes_no_plot_unless_asked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(main, ["design", "antiparallelogram", "--json"])
    assert result.exit_code == 0, result.output
    assert '"png": null' in result.output
    assert list(Path(tmp_path).iterdir()) == []
