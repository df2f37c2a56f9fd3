"""The embedded autopilot as a separate process (the session's ``Autopilot`` contract): it starts,
heartbeats toward the ground station without any simulator, and stops cleanly on request."""

from __future__ import annotations

import logging

import pytest
from test_ap_acceptance import _has_controller
from test_ap_ground_link import Gcs

from atdm_sitl.autopilot.ground_link import API_BASE_PORT
from atdm_sitl.autopilot.process import EmbeddedAutopilotProcess


@pytest.mark.skipif(not _has_controller(), reason="needs atdm_sitl.autopilot.estimation and .control")
def test_process_heartbeats_without_a_simulator_and_stops_cleanly(tmp_path):
    instance = 34
    gcs = Gcs(API_BASE_PORT + instance)
    proc = EmbeddedAutopilotProcess(instance, tmp_path / "autopilot.log")
    try:
        proc.start(logging.getLogger("test"))
        hb = gcs.wait_for("HEARTBEAT", timeout_s=15.0)
        assert hb is not None, (tmp_path / "autopilot.log").read_text()
        assert hb.get_srcSystem() == instance + 1
        assert proc.poll() is None
    finally:
        code = proc.stop(timeout_s=10.0)
        gcs.close()
    assert code == 0, (tmp_path / "autopilot.log").read_text()
    assert "autopilot 34:" in (tmp_path / "autopilot.log").read_text()
