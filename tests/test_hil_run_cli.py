"""`atdm-sitl run`: the CLI, the session's summary.json and log, and its user-facing errors."""

from __future__ import annotations

import json
import os
import socket
import stat

import pytest
from click.testing import CliRunner
from support.cli_runs import run_args
from support.hil_peer import REPLY, SILENT, ScriptedPeer

from atdm_sitl.cli import main
from atdm_sitl.mavlink.hil_protocol import BASE_PORT
from atdm_sitl.mavlink.hil_server import HilServer
from atdm_sitl.sim import px4_process


def free_instance() -> int:
    """An instance number whose HIL port is free right now (other tests and helpers share the host)."""
    for instance in range(60, 100):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", BASE_PORT + instance))
                return instance
            except OSError:
                continue
    pytest.skip("no free HIL port in 4620..4659")


@pytest.fixture
def cli() -> CliRunner:
    return CliRunner(env={"PX4_SITL_BIN": None, "ATDM_VEHICLE": None})


def test_help(cli):
    result = cli.invoke(main, ["run", "--help"])
    assert result.exit_code == 0
    for opt in ("--autopilot", "--px4-bin", "--instance", "--speed", "--duration", "--out"):
        assert opt in result.stdout


def test_external_run_writes_summary_and_log(cli, tmp_path):
    instance = free_instance()
    peer = ScriptedPeer(BASE_PORT + instance, lambda i, m: SILENT if i < 25 else REPLY, connect_timeout_s=30.0)
    peer.start()
    out = tmp_path / "run"
    result = cli.invoke(main, run_args("external", instance, 2, out))
    peer.stop()
    peer.join(5.0)
    assert result.exit_code == 0, result.output
    assert peer.error is None
    summary = json.loads((out / "summary.json").read_text())
    assert summary["autopilot"] == "external" and summary["port"] == BASE_PORT + instance
    assert summary["ended_by"] == "duration"
    assert summary["sim_time_s"] >= 2.0
    assert summary["wall_time_s"] > 0 and summary["real_time_factor"] == pytest.approx(
        summary["sim_time_s"] / summary["wall_time_s"]
    )
    assert summary["lockstep_timeouts"] == 0 and summary["reconnects"] == 0
    assert summary["messages_out"]["HIL_SENSOR"] == summary["ticks"] == len(peer.log.sensors)
    assert summary["messages_in"]["HIL_ACTUATOR_CONTROLS"] == peer.log.replies
    assert summary["messages_in"]["HEARTBEAT"] == 1
    log = (out / "run.log").read_text()
    assert "lockstep engaged" in log and "summary:" in log


def test_port_in_use_exits_2_with_a_clear_message(cli, tmp_path):
    instance = free_instance()
    with HilServer(BASE_PORT + instance):
        result = cli.invoke(main, run_args("external", instance, 1, tmp_path / "r"))
    assert result.exit_code == 2
    assert "already in use" in result.stderr
    assert "Traceback" not in result.output


def test_no_peer_is_reported(cli, tmp_path):
    instance = free_instance()
    result = cli.invoke(main, run_args("external", instance, 1, tmp_path / "r", "--peer-timeout", "0.3"))
    assert result.exit_code == 1
    assert "no flight stack connected" in result.stderr
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["ended_by"] == "no_peer"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--autopilot", "nope"], "is not one of"),
        (["--autopilot", "px4", "--instance", "9"], "needs --px4-bin"),
        (["--autopilot", "px4", "--instance", "9", "--px4-bin", "/nonexistent/px4"], "not an executable file"),
        (["--autopilot", "px4", "--instance", "10", "--px4-bin", "/bin/true"], "same MAVLink API port (14549)"),
        (["--autopilot", "external", "--speed", "0"], "'--speed': 0.0 is not in the range x>0.0"),
        (["--autopilot", "external", "--speed", "inf"], "'--speed': 'inf' is not a finite number"),
        (["--autopilot", "external", "--duration", "-1"], "'--duration': -1.0 is not in the range x>0.0"),
        (["--autopilot", "external", "--duration", "inf"], "'--duration': 'inf' is not a finite number"),
        (["--autopilot", "external", "--peer-timeout", "-1"], "'--peer-timeout': -1.0 is not in the range x>0.0"),
        (["--autopilot", "external", "--can-port", "29536"], "--can-port needs --can"),
    ],
)
def test_bad_input_exits_2(cli, tmp_path, args, message):
    instance = [] if "--instance" in args else ["--instance", str(free_instance())]
    result = cli.invoke(main, ["run", *args, *instance, "--out", str(tmp_path / "r")])
    assert result.exit_code == 2, result.output
    assert message in result.stderr


def fake_px4_build(root):
    """The directory layout of build/px4_sitl_default (not PX4 itself: only the files we copy)."""
    (root / "bin").mkdir(parents=True)
    binary = root / "bin" / "px4"
    binary.write_text("#!/bin/sh\nexit 0\n")
    binary.chmod(binary.stat().st_mode | stat.S_IXUSR)
    airframes = root / "etc" / "init.d-posix" / "airframes"
    airframes.mkdir(parents=True)
    (root / "etc" / "init.d-posix" / "rcS").write_text("# rcS\n")
    (root / "etc" / "init.d-posix" / "px4-rc.mavlinksim").write_text(
        "param set-default EKF2_GPS_DELAY 10\nsimulator_mavlink start -c $simulator_tcp_port\n"
    )
    (airframes / "10040_sihsim_quadx").write_text("# stock\n")
    return binary


def test_px4_workdir_is_a_private_copy_with_our_airframe(tmp_path):
    binary = fake_px4_build(tmp_path / "build" / "px4_sitl_default")
    before = sorted(p.relative_to(tmp_path / "build") for p in (tmp_path / "build").rglob("*"))
    etc = px4_process.prepare_workdir(binary, tmp_path / "work")
    after = sorted(p.relative_to(tmp_path / "build") for p in (tmp_path / "build").rglob("*"))
    assert before == after  # the user's tree is untouched
    assert not etc.is_symlink() and etc.is_dir()  # PX4 leaves a real etc/ alone (no symlink to the tree)
    airframe = etc / "init.d-posix" / "airframes" / px4_process.AIRFRAME_NAME
    assert (
        airframe.read_text() == (px4_process.firmware_cfg_dir() / "airframes" / px4_process.AIRFRAME_NAME).read_text()
    )
    assert (etc / "init.d-posix" / "airframes" / "10040_sihsim_quadx").is_file()
    rc = (etc / "init.d-posix" / "px4-rc.mavlinksim").read_text()
    # Our simulator parameters come after PX4's simulator defaults, so they win.
    assert rc.index("EKF2_GPS_DELAY 10") < rc.index("EKF2_GPS_DELAY 120")
    assert (tmp_path / "build" / "px4_sitl_default" / "etc" / "init.d-posix" / "px4-rc.mavlinksim").read_text().count(
        "EKF2_GPS_DELAY"
    ) == 1
    proc = px4_process.Px4Process(binary, 3, tmp_path / "work2")
    cmd = proc.command()
    assert cmd[1:5] == ["-d", "-i", "3", "-w"] and cmd[-3:-1] == ["-s", "etc/init.d-posix/rcS"]
    assert os.path.basename(cmd[-1]) == "etc"


def test_the_session_copies_px4s_newest_ulog_into_the_run_directory(vehicle, tmp_path):
    """PX4 SITL writes log/YYYY-MM-DD/HH_MM_SS.ulg under its working directory; once it has stopped,
    the session copies the newest one to DIR/px4.ulg and names it in summary.json. The 'PX4' here is
    a script with PX4's log layout that exits at once (the real one: tests/test_hil_px4.py)."""
    from atdm_sitl.sim.lockstep import LockstepConfig
    from atdm_sitl.sim.options import RunOptions
    from atdm_sitl.sim.session import Session

    binary = fake_px4_build(tmp_path / "build" / "px4_sitl_default")
    binary.write_text(
        "#!/bin/sh\nmkdir -p log/2026-12-23 log/2026-12-24\n"
        "printf older > log/2026-12-23/23_59_59.ulg\nprintf newest > log/2026-12-24/08_00_00.ulg\nexit 0\n"
    )
    instance = next((n for n in range(10) if _tcp_port_free(BASE_PORT + n)), None)
    if instance is None:
        pytest.skip("no free HIL port of instances 0..9")
    out = tmp_path / "run"
    options = RunOptions(
        autopilot="px4",
        out_dir=out,
        instance=instance,
        px4_bin=binary,
        duration_s=5.0,
        lockstep=LockstepConfig(connect_timeout_s=60.0),
        lockstep_cpu="none",
    )
    with Session(options, vehicle) as session:
        summary = session.run()
    assert summary.ended_by == "autopilot_exited" and summary.flight_log == "px4.ulg"
    assert (out / "px4.ulg").read_text() == "newest"
    assert json.loads((out / "summary.json").read_text())["flight_log"] == "px4.ulg"


def _tcp_port_free(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True
