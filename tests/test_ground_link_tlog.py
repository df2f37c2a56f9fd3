"""``--tlog``: a real ``atdm-sitl run`` session records the embedded autopilot's ground link, and
pymavlink's own tlog reader replays it: the autopilot's HEARTBEATs, a ground station's COMMAND_LONG
and the COMMAND_ACK that answered it, one record per frame with wall-time stamps that never go back.
Any other flight stack serves its own link: ``--tlog`` is refused there, before anything starts."""

from __future__ import annotations

import subprocess
import time

import pytest
from pymavlink import mavutil
from support.cli_runs import CLI
from test_ap_acceptance import _has_controller
from test_ap_ground_link import Gcs

from atdm_sitl.autopilot.ground_link import API_BASE_PORT, CMD_REQUEST_AUTOPILOT_CAPABILITIES
from atdm_sitl.mavlink.codec import mavlink


@pytest.mark.skipif(not _has_controller(), reason="needs atdm_sitl.autopilot.estimation and .control")
def test_a_session_records_both_directions_of_the_ground_link(tmp_path):
    instance = 47
    out, path = tmp_path / "run", tmp_path / "link.tlog"
    gcs = Gcs(API_BASE_PORT + instance)
    cmd = ["run", "--instance", str(instance), "--speed", "1", "--duration", "8", "--out", str(out)]
    proc = subprocess.Popen(
        CLI + cmd + ["--tlog", str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    started = time.time()
    try:
        hb = gcs.wait_for("HEARTBEAT", timeout_s=60.0)
        assert hb is not None and hb.get_srcSystem() == instance + 1
        ack = None
        for _ in range(5):  # UDP: ask again if an answer was lost
            ack = gcs.command(instance + 1, CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1.0)
            if ack is not None:
                break
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        gcs.close()
    assert proc.returncode == 0, stdout + stderr
    ended = time.time()

    reader = mavutil.mavlink_connection(str(path))
    msgs = []
    while (msg := reader.recv_match()) is not None:
        msgs.append(msg)
    reader.close()
    ours = [m for m in msgs if m.get_srcSystem() == instance + 1]
    theirs = [m for m in msgs if m.get_srcSystem() == 255]
    assert sum(m.get_type() == "HEARTBEAT" for m in ours) >= 3
    assert {"SYS_STATUS", "ATTITUDE", "GPS_RAW_INT"} <= {m.get_type() for m in ours}
    sent = [m for m in theirs if m.get_type() == "COMMAND_LONG"]
    assert sent and all(m.command == CMD_REQUEST_AUTOPILOT_CAPABILITIES for m in sent)
    acks = [m for m in ours if m.get_type() == "COMMAND_ACK" and m.command == CMD_REQUEST_AUTOPILOT_CAPABILITIES]
    assert acks and acks[0]._timestamp >= sent[0]._timestamp
    assert any(m.get_type() == "AUTOPILOT_VERSION" for m in ours)
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps) and started - 1 <= stamps[0] and stamps[-1] <= ended + 1
    # One record per frame: the sequence numbers of the autopilot's frames count up one by one.
    seqs = [m.get_seq() for m in ours]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False)), seqs[:50]


@pytest.mark.parametrize("autopilot", ["px4", "external"])
def test_tlog_with_another_flight_stack_is_refused(tmp_path, autopilot):
    proc = subprocess.run(
        CLI + ["run", "--autopilot", autopilot, "--instance", "48", "--tlog", str(tmp_path / "x.tlog")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "QGroundControl" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "x.tlog").exists()
