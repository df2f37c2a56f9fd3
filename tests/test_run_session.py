"""``atdm-sitl run`` with its default flight stack (the embedded autopilot, a separate process) and a
Rerun recording: the whole chain over real sockets, the recording verified by Rerun's own CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]


def test_default_run_flies_lockstep_with_the_embedded_autopilot_and_records(tmp_path):
    out = tmp_path / "run"
    rrd = tmp_path / "flight.rrd"
    proc = subprocess.run(
        CLI + ["run", "--instance", "41", "--duration", "6", "--out", str(out), "--record", str(rrd)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["autopilot"] == "embedded"
    assert summary["ended_by"] == "duration"
    assert summary["sim_time_s"] >= 6.0
    assert summary["lockstep_ticks"] > 1000  # 250 Hz ticks after the first reply
    assert summary["lockstep_timeouts"] == 0
    assert (out / "autopilot.log").exists()
    rerun = Path(sys.executable).with_name("rerun")
    verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr

    from rerun.chunk import RrdReader

    paths = {c.entity_path for c in RrdReader(rrd).stream().to_chunks()}
    assert any(p.startswith("/world/uav") for p in paths), sorted(paths)[:20]
