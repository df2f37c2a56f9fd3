"""``atdm-sitl autopilot``: registered, documented, bad input is a usage error (exit 2)."""

from __future__ import annotations

from click.testing import CliRunner

from atdm_sitl.cli import main


def test_autopilot_help_and_usage_errors():
    runner = CliRunner()
    result = runner.invoke(main, ["autopilot", "--help"])
    assert result.exit_code == 0 and "--instance" in result.stdout and "14540+N" in result.stdout
    assert runner.invoke(main, ["autopilot", "--duration", "-1"]).exit_code == 2
    assert runner.invoke(main, ["autopilot", "--instance", "500"]).exit_code == 2
    assert "autopilot" in runner.invoke(main, ["--help"]).stdout
