"""Loud faults: a broken or slack cable, a joint past its limit, a drive alarm, a lockstep timeout
and a lost peer each reach run.log (WARNING), the ground station (STATUSTEXT on real UDP sockets
bound to the instance's GCS and API ports), the recording (events read back from the .rrd) and
summary.json (``faults``); a crashed flight stack makes ``atdm-sitl run`` exit 3.

Real sessions throughout: the scripted PX4-like peer (tests/support/hil_peer.py) over the real HIL
socket, the real plant, the real recorder and the embedded autopilot as a real child process.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support.cli_runs import external_run
from support.hil_peer import REPLY, SILENT, ScriptedPeer, hover_controls
from support.observers import Hooks
from support.processes import reap

from atdm_sitl.mavlink.codec import MavCodec, mavlink
from atdm_sitl.mavlink.hil_protocol import port_for_instance
from atdm_sitl.recording import blueprint as bp
from atdm_sitl.recording.recorder import RecordTarget
from atdm_sitl.sim.faults import FAULT_KINDS
from atdm_sitl.sim.lockstep import LockstepConfig
from atdm_sitl.sim.options import RunOptions
from atdm_sitl.sim.session import EXIT_FLIGHT_STACK_CRASHED, Session
from atdm_sitl.sim.status_text import ground_ports

RERUN = Path(sys.executable).with_name("rerun")
CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]


class GroundSocket:
    """A UDP socket bound where a ground station (or MAVSDK) listens: 127.0.0.1:port."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)

    def statustexts(self) -> list[tuple[int, int, int, str]]:
        """Every STATUSTEXT received so far: (sysid, compid, severity, text)."""
        codec, out = MavCodec(255, 190), []
        while True:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                return out
            for m in codec.decode(data):
                if m.get_type() == "STATUSTEXT":
                    out.append((m.get_srcSystem(), m.get_srcComponent(), m.severity, m.text))

    def close(self) -> None:
        self.sock.close()


def _events(path: Path) -> list[str]:
    """The texts of the recording's event log (as tests/test_recording.py reads them back)."""
    from rerun.chunk import RrdReader

    texts = []
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path != "/" + bp.EVENTS or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if "TextLog:text" in batch.schema.names:
            texts += [row[0] for row in batch.column("TextLog:text").to_pylist() if row]
    return texts


def _run_with_ground(options, vehicle, peer, observers=()):
    api_port, gcs_port = ground_ports(options.instance)
    gcs, api = GroundSocket(gcs_port), GroundSocket(api_port)
    try:
        peer.start()
        with Session(options, vehicle, observers=observers) as session:
            summary = session.run()
        peer.stop()
        peer.join(5)
        return summary, gcs.statustexts(), api.statustexts()
    finally:
        gcs.close()
        api.close()


def test_arm_driven_into_the_ground_breaks_a_cable_and_says_so_everywhere(vehicle, tmp_path):
    """The arm swung into the ground (elbow channel -1, as ``set_actuator(1, -1.0)`` does), then
    commanded back to its stowed pose: the drive out-pulls the elbow- cable's breaking load, the
    elbow+ cable goes slack, and pulled by its drive alone the elbow passes its upper limit."""
    instance = 37
    elbow_down = hover_controls(0.0, np.array([-1.0, 0.0, 0.0, 0.0, 0.0]))
    stowed = hover_controls(0.0, np.array([1.0, 0.0, 0.0, 0.0, 0.0]))
    peer = ScriptedPeer(
        port_for_instance(instance), lambda i, m: REPLY, controls=lambda i, m: elbow_down if i < 150 else stowed
    )
    rrd = tmp_path / "strike.rrd"
    options = external_run(tmp_path / "run", instance, 1.4, record=RecordTarget(path=rrd))
    summary, gcs, api = _run_with_ground(options, vehicle, peer)
    assert peer.error is None, peer.error
    faults = summary.faults
    assert list(faults) == list(FAULT_KINDS), faults
    assert faults["cable_broken"] >= 1 and faults["cable_slack"] >= 1 and faults["joint_limit"] >= 1, faults
    assert faults["drive_alarm"] == 0 and faults["peer_lost"] == 0, faults
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert on_disk["faults"] == faults and on_disk["lockstep_timeouts"] == summary.lockstep_timeouts
    # run.log: one WARNING line per fault, naming the cable and the joint.
    log = (tmp_path / "run" / "run.log").read_text()
    assert " WARNING fault cable_broken: cable elbow- broken at sim time" in log, log
    assert " WARNING fault cable_slack: cable elbow+ slack" in log, log
    assert " WARNING fault joint_limit: elbow at " in log, log
    # The ground station and MAVSDK's port both heard it, from the simulator's own component of
    # vehicle N+1: CRITICAL for the break, WARNING for the rest.
    for heard in (gcs, api):
        assert (instance + 1, 200, mavlink.MAV_SEVERITY_CRITICAL, "SIM: cable elbow- broken") in heard, heard
        assert (instance + 1, 200, mavlink.MAV_SEVERITY_WARNING, "SIM: cable elbow+ slack") in heard, heard
        assert any(t.startswith("SIM: elbow past limit") for *_, t in heard), heard
    # The recording holds the same events.
    verified = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert verified.returncode == 0, verified.stderr
    events = _events(rrd)
    assert "SIM: cable elbow- broken" in events and "SIM: cable elbow+ slack" in events, events


def test_a_quiet_session_reports_no_faults(vehicle, tmp_path):
    """Hover controls on the ground, arm stowed: nothing breaks, nothing is slack, nothing is said."""
    instance = 39
    peer = ScriptedPeer(port_for_instance(instance), lambda i, m: REPLY, controls=lambda i, m: hover_controls(0.0))
    options = external_run(tmp_path / "run", instance, 1.0)
    summary, gcs, api = _run_with_ground(options, vehicle, peer)
    assert summary.faults == dict.fromkeys(FAULT_KINDS, 0), summary.faults
    assert gcs == [] and api == []
    assert "fault " not in (tmp_path / "run" / "run.log").read_text()


def test_a_cut_cable_in_a_can_run_is_a_break_and_a_drive_alarm(vehicle, tmp_path):
    """A cable cut through the plant's API while the arm runs over the simulated CAN buses: the
    elbow drive raises its load-lost alarm (the simulator's SIM_LOAD_LOST bit), reported too."""
    instance = 41
    peer = ScriptedPeer(port_for_instance(instance), lambda i, m: REPLY, controls=lambda i, m: hover_controls(0.0))

    def cut(plant) -> None:
        if plant.time_us >= 200_000 and not plant.transmission.broken[0]:
            plant.transmission.broken[0] = True

    options = external_run(tmp_path / "run", instance, 0.6, can=True)
    summary, gcs, _ = _run_with_ground(options, vehicle, peer, observers=[Hooks(on_tick=cut)])
    assert summary.faults["cable_broken"] == 1 and summary.faults["drive_alarm"] >= 1, summary.faults
    log = (tmp_path / "run" / "run.log").read_text()
    assert " WARNING fault drive_alarm: elbow drive raised alarm 0x8000 (SIM_LOAD_LOST)" in log, log
    assert any(t.startswith("SIM: elbow drive alarm") for *_, t in gcs), gcs


def test_lockstep_timeouts_and_a_lost_peer_reach_the_ground_and_the_summary(vehicle, tmp_path):
    instance = 43
    answered = 100
    peer = ScriptedPeer(port_for_instance(instance), lambda i, m: REPLY if i < answered else SILENT)
    config = LockstepConfig(reply_deadline_s=0.05, peer_lost_after_s=1.0, connect_timeout_s=2.0)
    options = RunOptions(
        autopilot="external", out_dir=tmp_path / "run", instance=instance, duration_s=3600, lockstep=config
    )
    summary, gcs, api = _run_with_ground(options, vehicle, peer)
    assert summary.ended_by == "no_peer" and summary.peers_lost == 1, summary
    assert summary.faults["lockstep_timeout"] == summary.lockstep_timeouts >= 10, summary
    assert summary.faults["peer_lost"] == 1, summary.faults
    for heard in (gcs, api):
        texts = [t for *_, t in heard]
        assert "SIM: lockstep timeout #1" in texts and "SIM: flight stack lost (silent in lockstep)" in texts, texts
        # The loop's logging policy: the first ten timeouts, then every hundredth.
        assert sum(t.startswith("SIM: lockstep timeout") for t in texts) <= 10 + summary.lockstep_timeouts // 100


def _autopilot_pid(pid: int) -> int:
    """The embedded autopilot among ``pid``'s children (its command line runs ``autopilot``)."""
    for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split():
        cmdline = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
        if b"autopilot" in cmdline:
            return int(child)
    raise AssertionError(f"process {pid} has no autopilot child")


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["sigkill-crash", "sigterm-clean-exit"])
def test_a_crashed_flight_stack_makes_run_exit_3_and_a_clean_exit_stays_0(tmp_path, sig):
    """SIGKILL: the flight stack crashed (exit 3, its status in the summary and on stderr). SIGTERM:
    the embedded autopilot stops cleanly with code 0, which ends the session as before (exit 0)."""
    out = tmp_path / "run"
    instance = "45" if sig == signal.SIGKILL else "47"
    cmd = [*CLI, "run", "--autopilot", "embedded", "--instance", instance, "--duration", "600", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 120
        log = out / "run.log"
        while time.monotonic() < end and "lockstep engaged" not in (log.read_text() if log.exists() else ""):
            if proc.poll() is not None:  # e.g. the instance's port taken by another run on this machine
                raise AssertionError(f"the run ended before the flight stack flew: {proc.communicate()}")
            time.sleep(0.1)
        assert "lockstep engaged" in log.read_text()
        os.kill(_autopilot_pid(proc.pid), sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        reap(proc)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ended_by"] == "autopilot_exited", summary
    assert "Traceback" not in stderr, stderr
    if sig == signal.SIGKILL:
        assert proc.returncode == EXIT_FLIGHT_STACK_CRASHED, (stdout, stderr)
        assert "crashed: killed by SIGKILL" in stderr, stderr
        assert summary["autopilot_crashed"] is True
        assert summary["autopilot_exit_code"] == -signal.SIGKILL and summary["autopilot_signal"] == "SIGKILL"
        assert " ERROR the flight stack (embedded) crashed: killed by SIGKILL" in log.read_text()
    else:
        assert proc.returncode == 0, (stdout, stderr)
        assert "flight stack (embedded) crashed" not in stderr + log.read_text()
        assert summary["autopilot_crashed"] is False
        assert summary["autopilot_exit_code"] == 0 and summary["autopilot_signal"] is None
