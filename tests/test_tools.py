"""CI runs each MAVSDK mission script end to end: ``tools/takeoff_land.py`` and
``tools/survey_mission.py`` (their importable ``run()``) against ``atdm-sitl run --autopilot embedded``
started as a separate process (the real plant, HIL server and embedded autopilot over real sockets)."""

from __future__ import annotations

import importlib.util
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from support.cli_runs import run_args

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
        if s.proc.poll() is None:
            s.proc.kill()
            s.proc.wait(timeout=10)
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
