"""The template process (:mod:`atdm_sitl.process.zygote`): children forked warm and supervised as any
other (exit codes, signals, console, their own session), a failed warm-up reported, nothing left
behind; and sessions whose embedded autopilot is forked from it, one after the other."""

from __future__ import annotations

import logging
import os
import signal
import time

import pytest
from test_ap_ground_link import Gcs

from atdm_sitl.autopilot.ground_link import API_BASE_PORT
from atdm_sitl.autopilot.process import CLI_ENTRY, autopilot_zygote
from atdm_sitl.campaign.worker import lockstep_cpu_for
from atdm_sitl.process.supervisor import SupervisedProcess
from atdm_sitl.process.zygote import Zygote, ZygoteError
from atdm_sitl.sim.options import RunOptions
from atdm_sitl.sim.session import Session


@pytest.fixture(scope="module")
def zygote():
    with autopilot_zygote() as z:
        yield z


def test_a_forked_child_runs_the_cli_with_its_exit_code_and_console(zygote, tmp_path):
    ok = zygote.spawn(CLI_ENTRY, ["--help"], tmp_path / "help.log")
    assert ok.wait(20.0) == 0
    assert "Usage:" in (tmp_path / "help.log").read_text()
    bad = zygote.spawn(CLI_ENTRY, ["autopilot", "--instance", "nope"], tmp_path / "bad.log")
    assert bad.wait(20.0) == 2  # click's usage error, as from a fresh interpreter
    assert "Invalid value for '--instance'" in (tmp_path / "bad.log").read_text()


def test_a_forked_autopilot_is_supervised_like_a_started_one(zygote, tmp_path, caplog):
    # No simulator on instance 93: the autopilot keeps retrying its HIL connect and serves MAVLink.
    instance = 93
    gcs = Gcs(API_BASE_PORT + instance)
    proc = SupervisedProcess("the forked autopilot")
    try:
        proc.start_forked(zygote, CLI_ENTRY, ["autopilot", "--instance", str(instance)], tmp_path / "ap.log")
        pid = proc.pid
        assert pid is not None and pid != zygote.pid
        assert os.getsid(pid) == pid  # its own session: its process group is signalled, nothing else
        hb = gcs.wait_for("HEARTBEAT", timeout_s=15.0)
        assert hb is not None and hb.get_srcSystem() == instance + 1, (tmp_path / "ap.log").read_text()
        with caplog.at_level(logging.INFO):
            t = time.monotonic()
            code = proc.stop(10.0, logging.getLogger("test"))
    finally:
        proc.stop(10.0)
        gcs.close()
    assert code == 0, (tmp_path / "ap.log").read_text()  # SIGINT: KeyboardInterrupt, a clean end
    assert time.monotonic() - t < 5.0
    assert "with SIGTERM" not in caplog.text
    assert "autopilot 93:" in (tmp_path / "ap.log").read_text()  # its closing line


def test_a_killed_child_reports_the_signal_and_a_dead_zygote_its_children(tmp_path):
    with autopilot_zygote() as z:
        child = z.spawn(CLI_ENTRY, ["autopilot", "--instance", "94"], tmp_path / "a.log")
        assert child.poll() is None
        os.kill(child.pid, signal.SIGKILL)
        assert child.wait(10.0) == -signal.SIGKILL
        orphan = z.spawn(CLI_ENTRY, ["autopilot", "--instance", "94"], tmp_path / "b.log")
    # The zygote has gone, and with it its child (the parent-death signal).
    assert orphan.wait(10.0) == -signal.SIGTERM
    with pytest.raises(ZygoteError, match="not running"):
        z.spawn(CLI_ENTRY, ["--help"], tmp_path / "c.log")


def test_a_failed_warm_up_is_reported_and_leaves_nothing_behind():
    with pytest.raises(ZygoteError, match="ModuleNotFoundError.*no_such_module"):
        Zygote(preload=("atdm_sitl.no_such_module",)).start()
    with pytest.raises(ZygoteError, match="warm-up"):
        Zygote(warm_up=("atdm_sitl.errors:AtdmError.nope",)).start()


def test_sessions_fork_their_autopilot_from_one_zygote(zygote, vehicle, tmp_path):
    pids = []
    for i in range(2):
        options = RunOptions(autopilot="embedded", out_dir=tmp_path / f"s{i}", instance=95, duration_s=0.2)
        session = Session(options, vehicle, zygote=zygote)
        summary = session.run()
        assert summary.ended_by == "duration" and summary.lockstep_ticks > 0, (
            tmp_path / f"s{i}" / "run.log"
        ).read_text()
        assert summary.autopilot_exit_code == 0 and summary.flight_log == "flight.ulg"
        assert (
            "forking the embedded autopilot from its template process" in (tmp_path / f"s{i}" / "run.log").read_text()
        )
        assert session.autopilot is not None
        pids.append(session.autopilot.pid)  # type: ignore[attr-defined]
    assert pids[0] != pids[1]


def test_one_worker_spreads_and_several_sleep_unpinned():
    assert lockstep_cpu_for(1) == "auto"  # alone: spread over two idle cores, polling
    assert lockstep_cpu_for(2) == lockstep_cpu_for(8) == "none"  # beside each other: nothing pinned, nobody polls
