"""``atdm-sitl run`` with its default flight stack (the embedded autopilot, a separate process) and a
Rerun recording: the whole chain over real sockets, the recording verified by Rerun's own CLI."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

from atdm_sitl.sim.session import SessionObserver

CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]


def test_default_run_flies_lockstep_with_the_embedded_autopilot_and_records(tmp_path):
    out = tmp_path / "run"
    rrd = tmp_path / "flight.rrd"
    proc = subprocess.run(
        CLI + ["run", "--speed", "max", "--instance", "41", "--duration", "6", "--out", str(out), "--record", str(rrd)],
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


# ---- a campaign: many sessions in one process leave nothing behind ------------------------------


def _threads() -> list[str]:
    return sorted(t.name for t in threading.enumerate())


def _fds() -> list[str]:
    """Open descriptors as "fd -> what", so a descriptor number reused for another file counts as new."""
    out = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            out.append(f"{fd} -> {os.readlink(f'/proc/self/fd/{fd}')}")
        except FileNotFoundError:  # the descriptor listdir itself had open
            continue
    return sorted(out)


def _log_handlers() -> int:
    loggers = [
        logging.getLogger(),
        *(v for v in logging.Logger.manager.loggerDict.values() if isinstance(v, logging.Logger)),
    ]
    return sum(len(lg.handlers) for lg in loggers)


def _children() -> list[int]:
    """Our live or unreaped child processes (Linux: each thread's /proc children list)."""
    out: list[int] = []
    for task in Path("/proc/self/task").iterdir():
        try:
            out += [int(pid) for pid in (task / "children").read_text().split()]
        except FileNotFoundError:  # a thread that just ended
            continue
    return sorted(out)


def _resources() -> dict:
    return {"threads": _threads(), "fds": _fds(), "handlers": _log_handlers(), "children": _children()}


def _added(now: dict, before: dict) -> dict:
    """What ``now`` holds that ``before`` did not: threads (by name, counted), descriptors, log
    handlers, children. Only additions: a thread or process an earlier test left may end meanwhile."""
    return {
        "threads": sorted((Counter(now["threads"]) - Counter(before["threads"])).elements()),
        "fds": sorted(set(now["fds"]) - set(before["fds"])),
        "handlers": max(0, now["handlers"] - before["handlers"]),
        "children": sorted(set(now["children"]) - set(before["children"])),
    }


class _Census(SessionObserver):
    """A session observer that takes the census once, mid-session (so the test would see a leak)."""

    def __init__(self) -> None:
        self.during: dict | None = None
        self.summary = None

    def on_end(self, summary) -> None:
        self.summary = summary

    def on_tick(self, plant) -> None:
        if self.during is None and plant.time_us >= 500_000:
            self.during = _resources()


def _first_recording_of_the_process(vehicle, path: Path) -> None:
    """The Rerun SDK starts a process-wide runtime (an event loop's epoll and eventfd, a socket pair)
    with the first recording and keeps it for the life of the process: not a session's to tear down."""
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.recording.recorder import FlightRecorder, RecordTarget

    with FlightRecorder(Plant(vehicle), RecordTarget(path=path)):
        pass


def test_a_campaign_of_sessions_in_one_process_leaks_nothing(tmp_path, vehicle):
    """Back to back in one process: three sessions against a scripted peer with every resource a
    session can hold (HIL port, run.log, the CAN buses' socketcand server and ptys with a frame log, a
    Rerun recording, scene objects), then one that starts the embedded autopilot process. After each,
    no thread, open file descriptor, log handler or child process is left that was not there before."""
    from support.hil_peer import REPLY, ScriptedPeer

    from atdm_sitl.mavlink.hil_protocol import port_for_instance
    from atdm_sitl.recording.recorder import RecordTarget
    from atdm_sitl.scenarios.scenario import load_scenario
    from atdm_sitl.sim.lockstep import LockstepConfig
    from atdm_sitl.sim.objects import OBJECTS_JSON
    from atdm_sitl.sim.options import RunOptions
    from atdm_sitl.sim.session import Session

    scenario = load_scenario("grasp")
    plant_vehicle = scenario.apply_to(vehicle)
    instance = 44
    _first_recording_of_the_process(vehicle, tmp_path / "warm-up.rrd")
    before = _resources()
    for k in range(4):
        embedded = k == 3
        out = tmp_path / f"session{k}"
        options = RunOptions(
            autopilot="embedded" if embedded else "external",
            out_dir=out,
            instance=instance,
            duration_s=2.0 if embedded else 1.0,
            lockstep=LockstepConfig(connect_timeout_s=120.0 if embedded else 20.0),
            lockstep_cpu="none",
            record=None if embedded else RecordTarget(path=tmp_path / f"session{k}.rrd"),
            can=not embedded,
            can_log=None if embedded else tmp_path / f"session{k}.blf",
            objects=scenario.scene_objects(),
            fixtures=scenario.scene_fixtures(),
        )
        peer = (
            None if embedded else ScriptedPeer(port_for_instance(instance), lambda i, m: REPLY, connect_timeout_s=30.0)
        )
        census = _Census()
        if peer is not None:
            peer.start()
        try:
            with Session(options, plant_vehicle if not embedded else vehicle, observers=[census]) as session:
                summary = session.run()
        finally:
            if peer is not None:
                peer.stop()
                peer.join(10.0)
        assert summary.ended_by == "duration" and summary.lockstep_ticks > 100, (k, summary)
        assert census.summary is summary
        assert (out / "summary.json").is_file() and (out / OBJECTS_JSON).is_file()
        during = census.during
        assert during is not None, f"session {k} never reached 0.5 s"
        # The census sees what a session holds while it runs: the measure could see a leak.
        held = _added(during, before)
        assert held["fds"], (k, during, before)
        if embedded:
            assert len(held["children"]) == 1, held
        else:
            assert peer.error is None, peer.error
            assert held["threads"], held  # the CAN transports'
        left = _added(_resources(), before)
        assert left == {"threads": [], "fds": [], "handlers": 0, "children": []}, f"after session {k}: {left}"
