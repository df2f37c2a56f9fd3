"""``atdm-sitl run --can``'s buses.json: written at the fixed ``--can-port`` only once the flight stack
has engaged lockstep (the devices run on simulation time), and what ``can send`` / ``can monitor``
read when no ``--port`` is given. Real sockets: a scripted flight stack on the HIL port, a python-can
socketcand client on the CAN port."""

from __future__ import annotations

import json
import socket
import threading
import time

import can
import pytest
from click.testing import CliRunner
from support.hil_peer import REPLY, SILENT, ScriptedPeer

from atdm_sitl.can.serve import CanSimulator
from atdm_sitl.cli import main
from atdm_sitl.mavlink.hil_protocol import port_for_instance
from atdm_sitl.sim.lockstep import LockstepConfig
from atdm_sitl.sim.options import RunOptions
from atdm_sitl.sim.session import Session, SessionObserver

INSTANCE = 53
#: READ_CURRENT_FULL_SCALE: one byte request, answered by every INNFOS drive.
READ_REQUEST = b"\x53"


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Watch(SessionObserver):
    """Whether buses.json existed before lockstep engaged, and when it engaged; ends the session on ``done``."""

    def __init__(self, buses_json) -> None:
        self.buses_json = buses_json
        self.seen_before_lockstep = False
        self.ticks_before_lockstep = 0
        self.engaged = threading.Event()
        self.done = threading.Event()

    def on_tick(self, plant) -> None:
        if not self.engaged.is_set():
            self.ticks_before_lockstep += 1
            self.seen_before_lockstep |= self.buses_json.exists()

    def on_lockstep(self, session) -> None:
        self.engaged.set()

    def should_stop(self) -> bool:
        return self.done.is_set()


def _ask_drive_1(port: int, timeout_s: float = 10.0) -> can.Message:
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="can0")
    try:
        bus.send(can.Message(arbitration_id=1, data=READ_REQUEST, is_extended_id=False))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = bus.recv(timeout=0.5)
            if msg is not None and msg.arbitration_id == 1 and bytes(msg.data[:1]) == READ_REQUEST and msg.dlc > 1:
                return msg
        raise AssertionError(f"drive 1 did not answer within {timeout_s} s")
    finally:
        bus.shutdown()


def test_run_writes_buses_json_at_the_fixed_port_once_lockstep_engages(vehicle, tmp_path, monkeypatch):
    out = tmp_path / "run"
    can_port = _free_tcp_port()
    watch = _Watch(out / "buses.json")
    options = RunOptions(
        autopilot="external",
        out_dir=out,
        instance=INSTANCE,
        duration_s=None,  # until the test is done
        lockstep=LockstepConfig(connect_timeout_s=30.0),
        lockstep_cpu="none",
        can=True,
        can_port=can_port,
    )
    # Free-run (sensors unanswered) for 100 ticks first: the devices must not be announced then.
    peer = ScriptedPeer(port_for_instance(INSTANCE), lambda i, m: SILENT if i < 100 else REPLY, connect_timeout_s=30.0)
    result = {}

    def session() -> None:
        with Session(options, vehicle, observers=[watch]) as s:
            result["summary"] = s.run()

    sim = threading.Thread(target=session, name="session")
    sim.start()
    peer.start()
    try:
        assert watch.engaged.wait(60.0), "lockstep never engaged"
        buses = json.loads((out / "buses.json").read_text())
        assert buses["socketcand"]["port"] == can_port and buses["socketcand"]["host"] == "127.0.0.1"
        reply = _ask_drive_1(can_port)  # the devices answer: the plant advances in lockstep
        assert reply.dlc > 1
        monkeypatch.chdir(tmp_path)  # no ./buses.json here: --buses names the run's
        sent = CliRunner().invoke(main, ["can", "send", "--buses", str(out / "buses.json"), "001#53"])
        assert sent.exit_code == 0, sent.output
        assert "sent 001#53 on can0" in sent.stdout
    finally:
        watch.done.set()
        sim.join(60.0)
        peer.stop()
        peer.join(10.0)
    assert not sim.is_alive()
    assert watch.ticks_before_lockstep >= 100 and not watch.seen_before_lockstep
    assert result["summary"].ended_by == "done" and result["summary"].requested_duration_s is None
    assert json.loads((out / "summary.json").read_text())["requested_duration_s"] is None


def test_send_and_monitor_find_the_port_in_buses_json(vehicle, tmp_path, monkeypatch):
    sim = CanSimulator(vehicle, port=0)
    t = threading.Thread(target=sim.run, daemon=True)
    t.start()
    try:
        monkeypatch.chdir(tmp_path)
        sim.write_buses_json(tmp_path / "buses.json")  # where `can serve` writes it by default
        r = CliRunner()
        sent = r.invoke(main, ["can", "send", "001#53"])
        assert sent.exit_code == 0, sent.output
        client = threading.Thread(target=lambda: (time.sleep(0.7), _ask_drive_1(sim.server.port)))
        client.start()
        watched = r.invoke(main, ["can", "monitor", "--count", "2", "--duration", "8"])
        client.join(timeout=15)
        assert watched.exit_code == 0, watched.output
        assert "READ_CURRENT_FULL_SCALE" in watched.stdout, watched.stdout
    finally:
        sim.stop()
        t.join(timeout=5)
        sim.close()


@pytest.mark.parametrize("command", [["send", "001#53"], ["monitor", "--count", "1"]])
def test_neither_port_nor_buses_json_is_one_clear_line(tmp_path, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("ATDM_CAN_PORT", raising=False)
    res = CliRunner().invoke(main, ["can", *command])
    assert res.exit_code == 2
    assert "no --port given and no buses.json found (neither buses.json nor runs/latest/buses.json exists)" in (
        res.stderr
    )
    assert "Traceback" not in res.output
    (tmp_path / "broken.json").write_text("{}")
    res = CliRunner().invoke(main, ["can", *command, "--buses", "broken.json"])
    assert res.exit_code == 2 and "broken.json: not a buses.json" in res.stderr
