"""Progress on a terminal, nothing extra when piped: the studies report as they go, the CLI shows
a bar or a status line only when stderr is a terminal (a real pty here), and a first numba compile
is announced on the command's own status line."""

from __future__ import annotations

import json
import os
import pty
import select
import subprocess
import sys
import time

import numpy as np
import pytest
from click.testing import CliRunner

from atdm_sitl.cli import main
from atdm_sitl.cli import progress as cli_progress
from atdm_sitl.jit import HAVE_NUMBA, njit
from atdm_sitl.studies import wc1
from atdm_sitl.vehicle.loader import load_vehicle

CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]


def test_wc1_reports_each_arm_and_ends_at_one():
    reports: list[tuple[str, float]] = []
    wc1.run_wc1(load_vehicle(None), wc1.Wc1Options(duration_s=0.5), progress=lambda *r: reports.append(r))
    labels = [label for label, _ in reports]
    fractions = [f for _, f in reports]
    assert labels[0] == "atdm" and labels[-1] == "serial" and set(labels) == {"atdm", "serial"}
    assert fractions == sorted(fractions) and fractions[-1] == pytest.approx(1.0)
    half = [f for label, f in reports if label == "atdm"][-1]
    assert half == pytest.approx(0.5)  # the atdm arm is the first half of the study


def test_the_sweep_counts_each_distinct_arm_run_once():
    cases = wc1.sweep_cases()[:4]  # one wrist drive and placement: both COMs, both gravity modes
    reports: list[tuple[str, float]] = []
    wc1.run_sweep(load_vehicle(None), wc1.Wc1Options(duration_s=0.2), cases, progress=lambda *r: reports.append(r))
    ends = [(label, f) for label, f in reports if f in (0.25, 0.5, 0.75, 1.0)]
    assert len({label for label, _ in reports}) == 4  # 2 COMs x 2 arms; gravity reads the same runs
    assert [f for _, f in ends] == [0.25, 0.5, 0.75, 1.0]
    assert all("wrist" in label for label, _ in reports)


@pytest.mark.parametrize(
    "args",
    [
        ["experiment", "wc1", "--json", "--duration", "0.3"],
        ["experiment", "wc1", "--sweep", "--json", "--duration", "0.2"],
    ],
    ids=["wc1", "sweep"],
)
def test_piped_json_is_the_json_alone(args):
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert res.stderr == ""
    assert res.stdout.count("\n") == 1
    json.loads(res.stdout)


def test_piped_workspace_prints_its_results_only(tmp_path):
    res = CliRunner().invoke(main, ["workspace", "--case", "hover", "-o", str(tmp_path), "--samples", "512"])
    assert res.exit_code == 0, res.output
    assert res.stderr == ""
    assert res.stdout.startswith("case hover: 512 points") and "\x1b" not in res.stdout


def _run_with_tty_stderr(args: list[str], timeout_s: float) -> tuple[int, str, str]:
    """The CLI with stderr on a pseudo-terminal (what a user's shell gives it) and stdout piped."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(CLI + args, stdout=subprocess.PIPE, stderr=slave, env={**os.environ, "COLUMNS": "160"})
    os.close(slave)
    chunks = []
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            readable, _, _ = select.select([master], [], [], 0.2)
            if readable:
                try:
                    data = os.read(master, 65536)
                except OSError:  # the child closed its end
                    break
                if not data:
                    break
                chunks.append(data)
            elif proc.poll() is not None:
                break
        stdout, _ = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        os.close(master)
    return proc.returncode, stdout.decode(), b"".join(chunks).decode(errors="replace")


def test_on_a_terminal_wc1_shows_its_bar_and_stdout_stays_clean():
    code, stdout, terminal = _run_with_tty_stderr(["experiment", "wc1", "--json", "--duration", "2"], 240)
    assert code == 0, terminal
    json.loads(stdout)  # the results alone on stdout
    assert "wc1" in terminal and "━" in terminal and "serial" in terminal, terminal[-2000:]


@pytest.mark.skipif(not HAVE_NUMBA, reason="needs numba (the [fast] extra)")
def test_a_compile_is_announced_on_the_status_it_is_given(monkeypatch):
    monkeypatch.setattr(cli_progress, "interactive", lambda: True)

    @njit
    def _progress_probe_kernel(x):  # a fresh function: never in numba's cache
        return x * 2.0 + 1.0

    shown: list[str] = []
    with cli_progress.compile_status(shown.append):
        assert _progress_probe_kernel(np.float64(1.5)) == 4.0
        _progress_probe_kernel(np.float64(2.5))  # compiled now: no second notice
    assert len(shown) == 1 and "_progress_probe_kernel" in shown[0] and "first run" in shown[0]
    _progress_probe_kernel(np.int64(3))  # a new compile after the block: nobody listens any more
    assert len(shown) == 1


def test_nothing_listens_when_piped(monkeypatch):
    monkeypatch.setattr(cli_progress, "interactive", lambda: False)  # as under CliRunner or a pipe, even with -s
    with cli_progress.compile_status(), cli_progress.progress_bar("x") as bar, cli_progress.status_line("y") as st:
        assert bar is None
        st("z")  # a no-op
