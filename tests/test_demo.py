"""The README's main job: ``atdm-sitl demo`` flies a survey with the embedded autopilot through
unmodified MAVSDK and writes a recording that verifies and carries the mission's events."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]


def test_demo_flies_the_mission_and_writes_a_complete_recording(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        CLI + ["demo", "--instance", "43", "--out", str(out), "--side", "10", "--altitude", "5"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "mission: 4/4 waypoints" in proc.stdout
    landed_m = float(proc.stdout.split("landed ")[1].split(" m")[0])
    assert landed_m < 1.0
    # Piped, the progress comes as plain lines (no status-line escapes): sim time, real-time factor,
    # the mission's last event.
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("demo: sim ")]
    assert len(lines) >= 2, proc.stderr
    assert all("x real time)" in ln for ln in lines) and "\x1b" not in proc.stderr
    sims = [float(ln.split()[2]) for ln in lines]
    assert sims == sorted(sims) and sims[-1] > sims[0]
    assert any("mission item" in ln or "flight mode" in ln or "armed" in ln for ln in lines), lines
    rrd = out / "flight.rrd"
    assert f"recording: {rrd}" in proc.stdout
    verify = subprocess.run(
        [str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(rrd)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert verify.returncode == 0, verify.stderr

    from rerun.chunk import RrdReader

    texts = [
        t[0]
        for c in RrdReader(rrd).stream().to_chunks()
        if c.entity_path == "/events"
        for t in c.to_record_batch().column("TextLog:text").to_pylist()
    ]
    assert "armed" in texts and "landed and disarmed" in texts
    assert any(t.startswith("mission item 4/4") for t in texts), texts
    assert any("flight mode MISSION" in t for t in texts), texts
