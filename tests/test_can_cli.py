"""The ``atdm-sitl can`` commands, through click's CliRunner; monitor/send against a served rig."""

from __future__ import annotations

import json
import threading

from click.testing import CliRunner

from atdm_sitl.cli import main


def test_help_on_every_can_command():
    r = CliRunner()
    for args in (
        ["can", "--help"],
        ["can", "monitor", "--help"],
        ["can", "send", "--help"],
        ["can", "bus-load", "--help"],
        ["can", "serve", "--help"],
    ):
        res = r.invoke(main, args)
        assert res.exit_code == 0, res.output


def test_bus_load_json_and_table():
    r = CliRunner()
    res = r.invoke(main, ["can", "bus-load", "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    by = {b["bus"]: b for b in d["buses"]}
    assert by["can0"]["fits"] and by["can1"]["fits"] and not by["(one bus)"]["fits"]
    assert 0.9 < by["(one bus)"]["load"] < 0.95 and d["innfos_cycle_bits_worst"] == 305
    res = r.invoke(main, ["can", "bus-load"])
    assert res.exit_code == 0 and "NO" in res.stdout


def test_send_and_monitor_against_a_running_simulator(atdm_rig):
    """The rig runs in real time in its own thread (the plugin's default); the CLI connects to it."""
    r = CliRunner()
    port = str(atdm_rig.port)
    res = r.invoke(main, ["can", "send", "--port", port, "001#00"])
    assert res.exit_code == 0, res.output
    import time

    import can

    def poke():  # another process-like client: a plain python-can socketcand bus
        time.sleep(0.7)
        b = can.Bus(interface="socketcand", host="127.0.0.1", port=int(port), channel="can0")
        time.sleep(0.1)
        b.send(can.Message(arbitration_id=1, data=b"\x53", is_extended_id=False))
        time.sleep(0.3)
        b.shutdown()

    th = threading.Thread(target=poke)
    th.start()
    res = r.invoke(main, ["can", "monitor", "--port", port, "--count", "2", "--duration", "8"])
    th.join(timeout=10)
    assert res.exit_code == 0, res.output
    assert "READ_CURRENT_FULL_SCALE = 16.5" in res.stdout, res.stdout


def test_unreachable_port_is_a_usage_error():
    res = CliRunner().invoke(main, ["can", "send", "--port", "1", "001#00"])
    assert res.exit_code == 2
