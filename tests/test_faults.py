"""Faults: what a flight, a recording and the command line do when things go wrong.

- The embedded flight stack SIGKILLed in the air and restarted, ten times in a row, on ONE running
  plant (``autopilot="external"``; we start/kill ``atdm-sitl autopilot`` ourselves; MAVSDK waits
  until the new stack is armable, arms, takes off to 2.5 m and comes down to the low hover where
  the next kill happens). ``ATDM_FAULT_CYCLES`` sets the number of cycles (10 in CI, about 90 s;
  more on demand: ``ATDM_FAULT_CYCLES=30 .venv/bin/python -m pytest -q tests/test_faults.py -k
  restart -s``), ``ATDM_FAULT_ALT_M`` / ``ATDM_FAULT_KILL_M`` the take-off and kill heights.
- A peer that stops answering in lockstep: bounded waits, counted, the peer dropped, the summary says so.
- SIGINT and SIGTERM at seeded random moments during ``atdm-sitl run --record`` (with ``--can-log``
  on every other run): the .rrd passes ``rerun rrd verify``, the CAN log reads back, no traceback.
  ``ATDM_FAULT_SIGNALS`` sets the number of runs (4 in CI).
- Bad vehicle files, bad CLI values, ports in use: one clear line, exit code 2, no traceback.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import click
import numpy as np
import pytest
from click.testing import CliRunner
from support.cli_runs import external_run, run_args
from support.hil_peer import REPLY, SILENT, ScriptedPeer
from support.observers import Hooks

from atdm_sitl.cli import main
from atdm_sitl.mavlink.hil_protocol import port_for_instance
from atdm_sitl.sim.lockstep import LockstepConfig
from atdm_sitl.sim.options import RunOptions
from atdm_sitl.sim.session import Session

CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]
CYCLES = int(os.environ.get("ATDM_FAULT_CYCLES", "10"))
SIGNAL_RUNS = int(os.environ.get("ATDM_FAULT_SIGNALS", "4"))
SEED = int(os.environ.get("ATDM_FAULT_SEED", "11"))
RERUN = Path(sys.executable).with_name("rerun")
#: Each cycle takes off to ALTITUDE_M (MIS_TAKEOFF_ALT's default, a real first hover), comes down
#: to a low hover at KILL_HEIGHT_M and is SIGKILLed there. Why so low: the vehicle then falls with
#: its rotors stopped, and the stowed gripper hangs only 6 cm above the ground. A fall from 0.4 m
#: or more often slams the gripper into the ground and snaps the elbow cable (tendons.py latches a
#: break above its 270 N breaking load, as a real 0.6 mm cable would part); the limp arm then swings
#: and the next fall lands on it and flips the vehicle. That is damage a real vehicle would suffer
#: too, so the scenario avoids it rather than the simulation hiding it. Measured with seeded falls
#: from a hover (plant.mjcf.GEAR_SOLREF's comment): a cable broken after 0.2 / 0.3 / 0.4 / 0.6 m in
#: 0 / 0 / 7 / 21 of 30, the vehicle upright in all. (With the old stiff feet a cable broke in
#: almost every fall, even from 0.2 m: why 10 cycles at a 0.6 m take-off passed about 1 in 5.)
#: The gear itself keeps the vehicle on its feet from a few metres (test_plant_gear.py).
ALTITUDE_M = float(os.environ.get("ATDM_FAULT_ALT_M", "2.5"))
KILL_HEIGHT_M = float(os.environ.get("ATDM_FAULT_KILL_M", "0.25"))


def _kill_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


def _stop(proc: subprocess.Popen) -> None:
    for sig, wait_s in ((signal.SIGINT, 10.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            return
        _kill_group(proc, sig)
        try:
            proc.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            continue


# ---------------------------------------------------------------------------------------------------
# The flight stack killed in the air and restarted, CYCLES times, on one plant

mavsdk = pytest.importorskip("mavsdk.asyncio")


async def _first(gen, predicate, timeout_s: float):
    async def scan():
        async for value in gen:
            if predicate(value):
                return value

    return await asyncio.wait_for(scan(), timeout_s)


async def _our_autopilot(mav, instance: int, timeout_s: float):
    """The system with OUR system id (instance + 1). Not ``first_autopilot``: on a shared machine an
    autopilot of instance N - 10 sends its ground-station stream to 14550 + N - 10 = 14540 + N, our
    API port, and MAVSDK would happily fly that one."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for system in await mav.get_systems():
            if await system.get_system_id() == instance + 1 and await system.has_autopilot():
                return system
        await asyncio.sleep(0.2)
    raise AssertionError(f"no heartbeat from system {instance + 1} within {timeout_s} s")


async def _fly_a_cycle(
    instance: int, altitude_m: float, kill_height_m: float, descend: str = "reposition", true_height_m=None
) -> tuple[float, list[str]]:
    """MAVSDK: connect, wait until the new stack reports armable (estimator converged, vehicle upright
    and at rest), arm, take off past 80 % of ``altitude_m``, then come down to ``kill_height_m``
    above home: ``descend="reposition"`` holds a hover there (goto_location), ``"land"`` returns as
    the landing descent passes it (PX4 v1.16 refuses MAVSDK 4's goto_location: "frame invalid for
    command 192"), by the plant's truth (``true_height_m()``: height above the vehicle's rest on the
    ground), not by the stack's estimate: PX4's relative altitude read 0.25 m with the vehicle still
    0.51 m above its rest, a fall at 3.0 m/s instead of 2.3 that parts the arm's cables. Returns the
    relative altitude reached and the STATUSTEXTs seen."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    texts: list[str] = []
    async with Mavsdk(config) as mav:
        await mav.add_any_connection(f"udpin://127.0.0.1:{14540 + instance}")
        system = await _our_autopilot(mav, instance, 30.0)
        telemetry, action, param = TelemetryAsync(system), ActionAsync(system), ParamAsync(system)

        async def collect():
            async for t in telemetry.subscribe_status_text():
                texts.append(t.text)

        collector = asyncio.create_task(collect())
        try:
            try:
                await _first(telemetry.subscribe_health(), lambda h: h.is_armable, 120)
            except TimeoutError:
                try:  # say why: the refusal carries the reason
                    await action.arm()
                except Exception as exc:
                    texts.append(f"arm: {exc!r}")
                await asyncio.sleep(0.5)
                raise AssertionError(f"never armable; status texts {texts}") from None
            await param.set_param_float("MIS_TAKEOFF_ALT", altitude_m)
            await action.arm()
            await _first(telemetry.subscribe_armed(), bool, 10)
            await action.takeoff()
            pos = await _first(telemetry.subscribe_position(), lambda p: p.relative_altitude_m > 0.8 * altitude_m, 90)
            await _first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 60)
            if descend == "reposition":
                home = await telemetry.home()
                await action.goto_location(
                    pos.latitude_deg, pos.longitude_deg, home.absolute_altitude_m + kill_height_m, math.nan
                )
                await _first(
                    telemetry.subscribe_position(), lambda p: abs(p.relative_altitude_m - kill_height_m) < 0.05, 60
                )
                await _first(telemetry.subscribe_velocity_ned(), lambda v: abs(v.down_m_s) < 0.05, 30)
            else:  # on the landing approach (MPC_LAND_SPEED), killed as it passes kill_height_m
                await action.land()
                end = time.monotonic() + 60
                while true_height_m() >= kill_height_m:
                    if time.monotonic() > end:
                        raise TimeoutError(f"still {true_height_m():.2f} m up 60 s after the land command")
                    await asyncio.sleep(0.002)
            return pos.relative_altitude_m, texts
        finally:
            collector.cancel()


def _pose(plant) -> str:
    """Where the vehicle is and how far it is tilted (deg from upright), for failure messages."""
    t = plant.truth()
    w, x, y, z = t.quat_ned_frd
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1, 1)))
    return (
        f"vehicle at NED {np.round(t.position_ned_m, 2).tolist()} m, tilted {tilt:.0f} deg, sim t {plant.time_s:.1f} s"
    )


def _log_count(path: Path, text: str) -> int:
    return path.read_text(errors="replace").count(text) if path.exists() else 0


class _EmbeddedStack:
    """``atdm-sitl autopilot`` in its own session (so a SIGKILL takes its whole group)."""

    def __init__(self, instance: int, log_path: Path) -> None:
        self._log = open(log_path, "wb")
        self._proc = subprocess.Popen(
            CLI + ["autopilot", "--instance", str(instance), "--verbose"],
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    def alive(self) -> bool:
        return self._proc.poll() is None

    def kill(self) -> None:
        _kill_group(self._proc, signal.SIGKILL)  # mid-flight, no clean shutdown
        self._proc.wait(10)
        self._log.close()


class _Px4Stack:
    """A PX4 SITL binary flying our airframe (``PX4_SITL_BIN``), in a fresh working directory per
    boot: PX4 keeps its parameters there, and the copy of its ROMFS must not exist yet."""

    def __init__(self, instance: int, workdir: Path) -> None:
        from atdm_sitl.sim.px4_process import Px4Process

        self._px4 = Px4Process(Path(os.environ["PX4_SITL_BIN"]), instance, workdir)
        self._px4.start(logging.getLogger("test_faults.px4"))

    def alive(self) -> bool:
        return self._px4.poll() is None

    def kill(self) -> None:
        if self._px4.pid is not None:
            try:
                os.killpg(self._px4.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self._px4.stop(10.0)


@pytest.mark.parametrize(
    "stack",
    [
        "embedded",
        pytest.param(
            "px4", marks=pytest.mark.skipif(not os.environ.get("PX4_SITL_BIN"), reason="PX4_SITL_BIN not set")
        ),
    ],
)
def test_flight_stack_killed_mid_flight_and_restarted_on_one_plant(vehicle, tmp_path, stack):
    """CYCLES times: start the flight stack, wait until it is armable, arm, take off to ALTITUDE_M,
    come down to a hover at KILL_HEIGHT_M and SIGKILL it there. The vehicle falls with its rotors
    stopped (the plant pauses while no stack is connected and runs on when the next one connects);
    the next stack must reconnect, converge on the ground, pass its arming checks and fly again.
    With real PX4 (``PX4_SITL_BIN``): ``ATDM_FAULT_PX4_CYCLES`` cycles (3), killed on the landing
    approach as its true height above its rest passes KILL_HEIGHT_M (0.7 m/s down: a ~0.28 m fall's
    impact speed) instead of a hover."""
    # PX4 sends its API stream to 14540 + N only for N <= 9 (px4-rc.mavlink: 14549 above).
    instance = 83 if stack == "embedded" else 6
    cycles = CYCLES if stack == "embedded" else int(os.environ.get("ATDM_FAULT_PX4_CYCLES", "3"))
    descend = "reposition" if stack == "embedded" else "land"
    stop = threading.Event()
    box: dict = {}
    run_log = tmp_path / "run" / "run.log"
    heights: dict[str, float] = {}

    def on_tick(plant) -> None:  # the simulation thread: the true height, for the kill on the approach
        h = -float(plant.truth().position_ned_m[2])
        heights.setdefault("rest", h)  # the plant starts at rest on its feet
        heights["now"] = h

    def session() -> None:
        try:
            options = external_run(tmp_path / "run", instance, 36000, connect_timeout_s=120)
            hooks = Hooks(
                on_tick=on_tick,
                should_stop=stop.is_set,
                on_start=lambda session: box.setdefault("plant", session.plant),
            )
            with Session(options, vehicle, observers=[hooks]) as running:
                box["summary"] = running.run()
        except BaseException as exc:
            box["error"] = exc

    plant = threading.Thread(target=session, name="plant", daemon=True)
    plant.start()
    reached, walls = [], []
    try:
        for cycle in range(cycles):
            t0 = time.monotonic()
            ap = (
                _EmbeddedStack(instance, tmp_path / f"autopilot{cycle}.log")
                if stack == "embedded"
                else _Px4Stack(instance, tmp_path / f"px4_{cycle}")
            )
            try:
                try:
                    alt, texts = asyncio.run(
                        asyncio.wait_for(
                            _fly_a_cycle(
                                instance,
                                ALTITUDE_M,
                                KILL_HEIGHT_M,
                                descend,
                                true_height_m=lambda: heights["now"] - heights["rest"],
                            ),
                            240,
                        )
                    )
                except Exception as exc:
                    raise AssertionError(
                        f"cycle {cycle}: the new stack did not fly ({exc}); {_pose(box['plant'])}"
                    ) from exc
                assert ap.alive(), f"cycle {cycle}: the flight stack exited by itself"
                # This cycle's stack is a new connection (the first one, or a reconnect after a kill).
                assert _log_count(run_log, "flight stack connected") == cycle + 1, f"cycle {cycle}"
                assert stack != "embedded" or "Armed" in texts, f"cycle {cycle}: {texts}"  # PX4 words it its way
                reached.append(alt)
            finally:
                ap.kill()
            walls.append(time.monotonic() - t0)
            assert "error" not in box, box.get("error")
            assert plant.is_alive(), f"cycle {cycle}: the plant stopped"
    finally:
        stop.set()
        plant.join(60)
    tendons = box["plant"].tendon_state()
    broken = [n for n, b in zip(tendons.names, tendons.broken) if b] if tendons is not None else []
    print(
        f"\n{stack}: {cycles} kill/restart cycles (take-off to {ALTITUDE_M} m, killed at {KILL_HEIGHT_M} m, {descend}): "
        f"altitudes {[round(a, 2) for a in reached]}, wall s per cycle {[round(w, 1) for w in walls]}, "
        f"broken cables {broken or 'none'}"
    )
    assert "error" not in box, box.get("error")
    summary = box["summary"]
    assert len(reached) == cycles and all(a > 0.8 * ALTITUDE_M for a in reached)
    assert summary.connections == cycles and summary.reconnects == cycles - 1, summary
    assert summary.disconnects >= cycles - 1 and summary.ended_by == "done", summary
    assert _log_count(run_log, "flight stack disconnected") >= cycles - 1


# ---------------------------------------------------------------------------------------------------
# A peer that stops answering in lockstep


def test_silent_peer_in_lockstep_is_bounded_counted_and_reported(vehicle, tmp_path):
    instance = 84
    answered = 100
    peer = ScriptedPeer(port_for_instance(instance), lambda i, m: REPLY if i < answered else SILENT)
    peer.start()
    config = LockstepConfig(reply_deadline_s=0.05, peer_lost_after_s=1.0, connect_timeout_s=2.0)
    t0 = time.monotonic()
    options = RunOptions(
        autopilot="external", out_dir=tmp_path / "run", instance=instance, duration_s=3600, lockstep=config
    )
    with Session(options, vehicle) as session:
        summary = session.run()
    wall = time.monotonic() - t0
    peer.stop()
    peer.join(5)
    assert peer.error is None, peer.error
    # No deadlock: the plant went on with the last controls at one bounded wait per tick, dropped
    # the peer after its silence, then gave up waiting for a new one. All in the summary.
    assert summary.lockstep_timeouts >= 10, summary
    assert summary.peers_lost == 1 and summary.ended_by == "no_peer", summary
    assert summary.lockstep_ticks > answered, summary
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert on_disk["lockstep_timeouts"] == summary.lockstep_timeouts and on_disk["peers_lost"] == 1
    log = (tmp_path / "run" / "run.log").read_text()
    assert "lockstep timeout #1" in log and "flight stack lost" in log
    # Bounded: timeouts x deadline + the silence + the connect deadline, with slack for a loaded box.
    assert wall < 30, wall


# ---------------------------------------------------------------------------------------------------
# SIGINT / SIGTERM at random moments during a recorded run


def _wait_for(path: Path, text: str, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if path.exists() and text in path.read_text(errors="replace"):
            return True
        time.sleep(0.05)
    return False


def _talk_can(buses_json: Path, seconds: float) -> None:
    """Handshake the elbow drive over socketcand (buses.json) for ``seconds``."""
    import can

    from atdm_sitl.can.drivers.innfos import InnfosDriver
    from atdm_sitl.can.errors import ReplyTimeoutError

    end = time.monotonic() + seconds
    assert _wait_for(buses_json, "socketcand", 30)
    sc = json.loads(buses_json.read_text())["socketcand"]
    bus = can.Bus(interface="socketcand", host=sc["host"], port=sc["port"], channel="can0")
    try:
        drv = InnfosDriver(bus, timeout_s=0.1, retries=1)
        while True:
            try:
                drv.handshake(1)
            except ReplyTimeoutError:
                pass  # the plant is busy booting the autopilot; the request is on the wire anyway
            if time.monotonic() >= end:
                return
            time.sleep(0.05)
    finally:
        bus.shutdown()


def test_sigint_and_sigterm_at_random_moments_leave_verified_recordings(tmp_path):
    import can

    rng = np.random.default_rng(SEED)
    for k in range(SIGNAL_RUNS):
        sig = (signal.SIGINT, signal.SIGTERM)[k % 2]
        out, rrd = tmp_path / f"run{k}", tmp_path / f"run{k}.rrd"
        can_log = tmp_path / f"can{k}.blf" if k % 4 >= 2 else None
        args = CLI + [
            "run",
            "--speed",
            "max",
            "--instance",
            str(85),
            "--duration",
            "600",
            "--out",
            str(out),
            "--record",
            str(rrd),
        ]
        if can_log is not None:
            args += ["--can", "--can-log", str(can_log)]
        stderr_path = tmp_path / f"stderr{k}.txt"
        with open(stderr_path, "wb") as err:
            proc = subprocess.Popen(
                args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err, start_new_session=True
            )
            try:
                # The moment: from just after the session started (recorder open) into the flight.
                assert _wait_for(stderr_path, "session:", 60), stderr_path.read_text()
                delay = float(rng.uniform(0.0, 4.0))
                if can_log is not None:  # a host on the bus meanwhile, so the log has frames to keep
                    _talk_can(out / "buses.json", delay)
                else:
                    time.sleep(delay)
                proc.send_signal(sig)  # the run itself; it stops its autopilot child
                rc = proc.wait(60)
            finally:
                _stop(proc)
        stderr = stderr_path.read_text(errors="replace")
        ctx = f"run {k}: {sig.name} after {delay:.2f} s"
        assert "Traceback" not in stderr, f"{ctx}\n{stderr[-3000:]}"
        assert rc == 0, f"{ctx}: exit {rc}\n{stderr[-2000:]}"
        summary = json.loads((out / "summary.json").read_text())
        assert summary["ended_by"] == "interrupted", ctx
        if not rrd.exists():  # stopped before the recorder had opened its file: nothing was recorded
            assert summary["sim_time_s"] == 0.0, f"{ctx}: simulated {summary['sim_time_s']} s, no recording"
            continue
        verify = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
        assert verify.returncode == 0, f"{ctx}: {verify.stderr[-2000:]}"
        if can_log is not None:
            frames = list(can.BLFReader(str(can_log)))
            assert len(frames) >= 2, f"{ctx}: the CAN log lost the host's frames"
            assert all(b.timestamp >= a.timestamp for a, b in zip(frames, frames[1:])), ctx


# ---------------------------------------------------------------------------------------------------
# Bad vehicle files


def _packaged_toml() -> str:
    from importlib.resources import files

    return files("atdm_sitl.vehicle").joinpath("atdm.toml").read_text(encoding="utf-8")


def _bad_vehicles(text: str) -> dict[str, str]:
    mass = re.search(r"^mass_kg\s*=\s*([0-9.]+)", text, re.M)
    assert mass, "the packaged vehicle file has no mass_kg line"
    line = mass.group(0)
    return {
        "syntax error": text.replace(line, "mass_kg = = 2.7", 1),
        "missing key": text.replace(line + "\n", "", 1),
        "wrong type": text.replace(line, 'mass_kg = "heavy"', 1),
        "unknown key": text.replace(line, line + "\nmass_typo_kg = 2.7", 1),
        "negative mass": text.replace(line, "mass_kg = -2.7", 1),
        "not a table": "uav = 3\n",
        "empty": "",
    }


@pytest.mark.parametrize("case", list(_bad_vehicles(_packaged_toml())))
def test_bad_vehicle_file_is_one_clear_line_and_exit_2(tmp_path, case):
    path = tmp_path / "vehicle.toml"
    path.write_text(_bad_vehicles(_packaged_toml())[case], encoding="utf-8")
    result = CliRunner().invoke(main, ["--vehicle", str(path), "design", "tendons", "--json"])
    assert result.exit_code == 2, f"{case}: exit {result.exit_code}\n{result.output}"
    assert isinstance(result.exception, SystemExit), f"{case}: {result.exception!r}"
    assert "Traceback" not in result.output
    lines = [ln for ln in result.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error:") and "vehicle.toml" in lines[0], result.output


def test_bad_vehicle_file_through_the_real_process_has_no_traceback(tmp_path):
    path = tmp_path / "vehicle.toml"
    path.write_text(_bad_vehicles(_packaged_toml())["negative mass"], encoding="utf-8")
    for args in (
        ["run", "--speed", "max", "--duration", "1", "--out", str(tmp_path / "o")],
        ["autopilot", "--duration", "1"],
    ):
        r = subprocess.run(CLI + ["--vehicle", str(path), *args], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert "Traceback" not in r.stderr and "mass_kg" in r.stderr, (args, r.stderr)


# ---------------------------------------------------------------------------------------------------
# Bad CLI values


def _every_command():
    ctx = click.Context(main, info_name="atdm-sitl")

    def walk(group, gctx, prefix):
        for name in group.list_commands(gctx):
            cmd = group.get_command(gctx, name)
            if isinstance(cmd, click.Group):
                yield from walk(cmd, click.Context(cmd, info_name=name, parent=gctx), prefix + [name])
            else:
                yield prefix + [name], cmd

    return list(walk(main, ctx, []))


def _malformed(param: click.Option) -> str | None:
    """A value the option's type must refuse at parse time, or None for free-form types."""
    t = param.type
    if isinstance(t, click.Choice):
        return "no-such-choice"
    if isinstance(t, (click.IntRange, click.FloatRange)):
        if t.max is not None:
            return str(t.max + 1)
        if t.min is not None:
            return str(t.min - 1)
        return "not-a-number"
    if isinstance(t, (click.types.IntParamType, click.types.FloatParamType)):
        return "not-a-number"
    return None


def test_every_typed_option_of_every_command_refuses_a_malformed_value():
    runner = CliRunner()
    checked = 0
    for path, cmd in _every_command():
        for param in cmd.params:
            if not isinstance(param, click.Option) or param.is_flag:
                continue
            bad = _malformed(param)
            if bad is None:
                continue
            result = runner.invoke(main, [*path, param.opts[0], bad])
            where = f"atdm-sitl {' '.join(path)} {param.opts[0]} {bad}"
            assert result.exit_code == 2, f"{where}: exit {result.exit_code}\n{result.output}"
            assert isinstance(result.exception, SystemExit), f"{where}: {result.exception!r}"
            assert "Traceback" not in result.output, where
            checked += 1
    assert checked > 20, checked


#: Values of the right type that the commands themselves must refuse (UsageError -> exit 2).
OUT_OF_RANGE = [
    ["run", "--speed", "-1"],
    ["run", "--speed", "0"],
    ["run", "--duration", "0"],
    ["run", "--duration", "nan"],
    ["run", "--spawn", "--web"],
    ["run", "--can-log", "x.blf"],
    ["run", "--autopilot", "px4"],
    ["run", "--scenario", "no-such-scenario"],
    ["autopilot", "--duration", "-5"],
    ["kinematics", "fk", "0", "0", "0"],
    ["kinematics", "fk", "a", "0", "0", "0"],
    ["design", "antiparallelogram", "--rc", "-40", "--w", "12"],
    ["design", "antiparallelogram", "--rc", "40", "--w", "0"],
    ["workspace", "--case", "hover"],
    ["review", "no-such-file.rrd"],
    ["model", "export", "--variant", "atdm"],
]


@pytest.mark.parametrize("args", OUT_OF_RANGE, ids=lambda a: " ".join(a))
def test_out_of_range_values_are_one_clear_line_and_exit_2(args, tmp_path):
    # Without the tester's PX4_SITL_BIN: it is --px4-bin's env fallback, and `run --autopilot px4`
    # must be refused for want of a binary, not fly one.
    result = CliRunner(env={"PX4_SITL_BIN": None}).invoke(main, args)
    assert result.exit_code == 2, f"{args}: exit {result.exit_code}\n{result.output}"
    assert isinstance(result.exception, SystemExit), f"{args}: {result.exception!r}"
    assert "Traceback" not in result.output
    assert result.output.strip().splitlines()[-1].startswith("Error:"), result.output


# ---------------------------------------------------------------------------------------------------
# Ports already in use


def _occupy(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", port))
    s.listen(1)
    return s


@pytest.mark.parametrize("what", ["hil", "socketcand"])
def test_port_in_use_is_one_clear_line_and_exit_2(what, tmp_path):
    if what == "hil":
        instance = 93
        held = _occupy(port_for_instance(instance))
        args = run_args("external", instance, 1, tmp_path / "o")
    else:
        held = _occupy(0)
        args = [
            "can",
            "serve",
            "--port",
            str(held.getsockname()[1]),
            "--duration",
            "1",
            "--buses-json",
            str(tmp_path / "b.json"),
        ]
    try:
        r = subprocess.run(CLI + args, capture_output=True, text=True, timeout=60)
    finally:
        held.close()
    assert r.returncode == 2, (args, r.returncode, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("Error:")]
    assert (len(errors) == 1 and "in use" in errors[0].lower()) or "cannot listen" in errors[0], r.stderr


# ---------------------------------------------------------------------------------------------------
# A stack that boots under a toppled vehicle


def test_a_toppled_vehicle_is_refused_arming_by_the_real_flight_core(vehicle):
    """The real plant lying on its side (what a hard fall leaves), the real sensors and estimator:
    once the estimator has converged the commander still refuses to arm, saying why (an upright
    vehicle arming through the same flight core: test_ap_closed_loop)."""
    from support.ap_harness import ClosedLoop

    from atdm_sitl.autopilot import commander as cm
    from atdm_sitl.autopilot.commands import CMD_COMPONENT_ARM_DISARM, RESULT_TEMPORARILY_REJECTED, CommandRequest
    from atdm_sitl.sensors.gps import GpsConfig
    from atdm_sitl.sensors.suite import SensorsConfig

    gps = GpsConfig(eph_initial_m=0.8, epv_initial_m=1.2)
    loop = ClosedLoop(vehicle, seed=4, sensors=SensorsConfig(gps=gps), overrides={"EKF2_REQ_GPS_H": 2.0})
    commander = cm.Commander(loop.params)
    loop.commander = commander
    m, d = loop.plant.model, loop.plant.data
    q0 = m.joint("uav_free").qposadr[0]
    d.qpos[q0 + 2] = 0.4
    d.qpos[q0 + 3 : q0 + 7] = [math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0]  # rolled 90 deg
    arm = CommandRequest(CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
    for _ in range(300):  # it falls over onto its side and lies still; the estimator converges
        loop.run(0.1)
        if loop.est.converged and commander.status().not_ready_reason.startswith("vehicle tilted"):
            break
    w, x, y, z = loop.truth.quat_ned_frd
    tilt_deg = math.degrees(math.acos(float(np.clip(1 - 2 * (x * x + y * y), -1, 1))))
    assert tilt_deg > 60, f"the vehicle did not stay on its side ({tilt_deg:.0f} deg)"
    assert loop.est.converged, loop.est.reason
    refused = commander.handle_command(arm)
    assert refused.result == RESULT_TEMPORARILY_REJECTED, refused
    assert refused.text.startswith("Arming denied: vehicle tilted, roll"), refused.text
    assert not commander.armed
    print(f"\n{refused.text} (truth: tilted {tilt_deg:.0f} deg)")
