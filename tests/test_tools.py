"""CI runs each MAVSDK mission script end to end: ``tools/takeoff_land.py`` and
``tools/survey_mission.py`` (their importable ``run()``) against ``atdm-sitl run --autopilot embedded``
started as a separate process (the real plant, HIL server and embedded autopilot over real sockets)."""

from __future__ import annotations

import importlib.util
import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from support.cli_runs import run_args
from support.processes import reap

ROOT = Path(__file__).resolve().parents[1]


def load_tool(name: str):
    spec = importlib.util.spec_from_file_location(f"tools_{name}", ROOT / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Sitl:
    """``atdm-sitl run`` in a subprocess; stop() ends it with SIGTERM (summary written) within a deadline."""

    def __init__(self, out: Path, instance: int, *extra: str, duration_s: float = 600.0) -> None:
        self.out = out
        self.instance = instance
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                "from atdm_sitl.cli import main; main()",
                *run_args("embedded", instance, duration_s, out, *extra),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )

    @property
    def url(self) -> str:
        return f"udpin://127.0.0.1:{14540 + self.instance}"

    def stop(self, timeout_s: float = 30.0) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
            raise
        finally:
            out = self.proc.stdout
            self.log = out.read() if out and not out.closed else ""
            if out:
                out.close()
        return json.loads((self.out / "summary.json").read_text())


@pytest.fixture
def sitl_factory(tmp_path):
    started: list[Sitl] = []

    def start(instance: int, *extra: str) -> Sitl:
        s = Sitl(tmp_path / f"run{instance}", instance, *extra)
        started.append(s)
        return s

    yield start
    for s in started:  # never leave a simulator behind, whatever the test did
        reap(s.proc)
        if s.proc.stdout:
            s.proc.stdout.close()


def test_takeoff_land_script_flies_the_embedded_autopilot(sitl_factory):
    sitl = sitl_factory(71)
    tool = load_tool("takeoff_land")
    result = tool.run(sitl.url, altitude_m=3.0, hover_s=2.0, timeout_s=90.0)
    summary = sitl.stop()
    assert result.takeoff_altitude_m == pytest.approx(3.0)
    assert abs(result.reached_altitude_m - 3.0) < 0.5
    assert result.landed_distance_from_home_m < 1.0
    assert summary["ended_by"] == "interrupted" and summary["lockstep_timeouts"] == 0


def test_survey_script_flies_a_square_and_returns(sitl_factory):
    sitl = sitl_factory(72)
    tool = load_tool("survey_mission")
    waypoints = tool.square(10.0, 5.0)
    result = tool.run(sitl.url, waypoints, speed_m_s=5.0, timeout_s=150.0)
    sitl.stop()
    assert result.waypoints == 4 and result.reached == 4
    assert result.landed_distance_from_home_m < 1.5  # return to launch, then land


def _script(name: str, *args: str, timeout_s: float, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "tools" / f"{name}.py"), *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=cwd,
    )


@pytest.mark.parametrize("name", ["takeoff_land", "survey_mission", "aerial_grasp"])
def test_a_mission_script_without_an_autopilot_ends_with_one_line_and_exit_1(name):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a port nobody serves: bound, then freed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = _script(name, "--url", f"udpin://127.0.0.1:{port}", "--connect-timeout", "1", timeout_s=60)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0] == f"{name}.py: mission failed: no autopilot on udpin://127.0.0.1:{port} within 1 s " + (
        "(is `atdm-sitl run` running, with this instance?)"
    )


@pytest.mark.slow
def test_the_readme_two_terminal_flow(tmp_path):
    """README, "Connecting MAVSDK or QGroundControl": terminal 1 `atdm-sitl run --instance N` (real
    time, no end), terminal 2 the mission script on udpin 14540+N; the run outlives the mission and
    ends with Ctrl-C."""
    instance = 47
    atdm_sitl = Path(sys.executable).parent / "atdm-sitl"
    run = subprocess.Popen(
        [str(atdm_sitl), "run", "--instance", str(instance)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        mission = _script(
            "takeoff_land",
            "--url",
            f"udpin://127.0.0.1:{14540 + instance}",
            "--altitude",
            "2",
            "--hover",
            "1",
            timeout_s=240,
            cwd=tmp_path,
        )
        assert mission.returncode == 0, mission.stderr
        assert mission.stdout.startswith("took off to "), mission.stdout
        assert run.poll() is None, "the run ended before it was interrupted"
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=60)
    finally:
        reap(run)
    assert run.returncode == 0, out
    summary = json.loads((tmp_path / "runs" / "latest" / "summary.json").read_text())
    assert summary["ended_by"] == "interrupted"
    assert summary["speed"] == 1.0 and summary["requested_duration_s"] is None
    assert 0.5 < summary["real_time_factor"] < 1.2  # paced at real time
    assert summary["flight_log"] == "flight.ulg" and (tmp_path / "runs" / "latest" / "flight.ulg").is_file()
