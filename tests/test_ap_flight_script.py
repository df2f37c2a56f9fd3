"""The scripted take-off (atdm_sitl.autopilot.flight_script): the commander on simulation time with the
point-mass follower (tests/support/ap_follower.py), the option checks, and the command line the
session hands the autopilot process."""

from __future__ import annotations

import pytest
from click.testing import CliRunner
from support.ap_follower import DT_US, Follower

from atdm_sitl.autopilot import commander as cm
from atdm_sitl.autopilot.commands import CMD_COMPONENT_ARM_DISARM, CommandRequest, LandedState
from atdm_sitl.autopilot.flight_script import FlightScript, ScriptedTakeoff
from atdm_sitl.autopilot.params import NAVIGATION_PARAMS, ParamStore
from atdm_sitl.autopilot.process import EmbeddedAutopilotProcess
from atdm_sitl.autopilot.px4_modes import FlightMode
from atdm_sitl.cli import main
from atdm_sitl.errors import UsageError


def fly(script: FlightScript, seconds: float, *, converged_at_us: int = 0, before=None):
    """The commander, the follower and the script stepped as the app steps them: (the script, the
    commander, the follower, the follower's altitude every step)."""
    params = ParamStore(NAVIGATION_PARAMS)
    commander, vehicle, takeoff = cm.Commander(params), Follower(), ScriptedTakeoff(script)
    trace = []
    for _ in range(int(seconds * 1e6 / DT_US)):
        vehicle.converged = vehicle.t_us >= converged_at_us
        if before is not None:
            before(commander, vehicle.t_us)
        est = vehicle.estimate()
        sp = commander.step(est)
        takeoff.step(commander, est.time_us)
        vehicle.advance(sp)
        trace.append(-vehicle.pos[2])
    return takeoff, commander, vehicle, trace


def test_takes_off_at_the_scripted_time_to_the_scripted_altitude_then_holds():
    takeoff, commander, vehicle, trace = fly(FlightScript(takeoff_at_s=3.0, takeoff_alt_m=4.0), 15.0)
    # Ready to arm from about 1.2 s on (converged, at rest): the script waits for 3 s all the same.
    assert takeoff.took_off_at_us == 3_000_000
    n_before = (3_000_000 - 1_000_000) // DT_US  # the follower's clock starts at 1 s
    assert max(trace[:n_before]) == 0.0
    status = commander.status()
    assert status.armed and status.mode is FlightMode.HOLD and status.landed_state is LandedState.IN_AIR
    assert trace[-1] == pytest.approx(4.0, abs=0.05)
    # The same script flies the same flight, step for step.
    assert fly(FlightScript(takeoff_at_s=3.0, takeoff_alt_m=4.0), 15.0)[3] == trace


def test_waits_past_the_scripted_time_for_the_pre_arm_checks():
    takeoff, commander, _, trace = fly(FlightScript(0.0), 15.0, converged_at_us=4_000_000)
    # At rest from the start, converged at 4 s: armed on the first step the checks pass, not before.
    assert takeoff.took_off_at_us == 4_000_000 and not takeoff.pending
    params = ParamStore(NAVIGATION_PARAMS)
    assert trace[-1] == pytest.approx(params.get("MIS_TAKEOFF_ALT"), abs=0.05)  # no altitude: MIS_TAKEOFF_ALT
    assert commander.status().mode is FlightMode.HOLD


def test_stands_down_when_a_ground_station_armed_first():
    def ground_station(commander, t_us):
        if t_us == 2_000_000:
            commander.handle_command(CommandRequest(CMD_COMPONENT_ARM_DISARM, 1.0, 0.0))

    takeoff, commander, _, trace = fly(FlightScript(2.5, 4.0), 6.0, before=ground_station)
    assert takeoff.stood_down and takeoff.took_off_at_us is None
    assert max(trace) == 0.0  # armed by command, nobody asked for a take-off
    assert commander.status().landed_state is LandedState.ON_GROUND


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"takeoff_at_s": -1.0}, "--takeoff-at"),
        ({"takeoff_at_s": float("nan")}, "--takeoff-at"),
        ({"takeoff_alt_m": 0.1}, "--takeoff-alt"),
        ({"takeoff_alt_m": 81.0}, "--takeoff-alt"),
    ],
)
def test_script_options_are_checked(kwargs, message):
    with pytest.raises(UsageError, match=message):
        FlightScript(**kwargs)


def test_the_session_hands_the_script_to_the_autopilot_process(tmp_path):
    script = FlightScript(0.1 + 0.2, 5.0)
    cmd = EmbeddedAutopilotProcess(0, tmp_path / "ap.log", flight_script=script).command()
    i = cmd.index("--takeoff-at")
    assert float(cmd[i + 1]) == script.takeoff_at_s  # the exact float, not a rounded one
    assert cmd[i + 2 : i + 4] == ["--takeoff-alt", "5.0"]
    assert "--takeoff-at" not in EmbeddedAutopilotProcess(0, tmp_path / "ap.log").command()


def test_cli_takeoff_alt_needs_takeoff_at():
    result = CliRunner().invoke(main, ["autopilot", "--takeoff-alt", "5", "--duration", "0.1"])
    assert result.exit_code == 2 and "--takeoff-alt needs --takeoff-at" in result.output


@pytest.mark.parametrize("autopilot", ["external", "px4"])
def test_only_the_embedded_autopilot_takes_a_script(autopilot, tmp_path):
    from atdm_sitl.sim.affinity import LockstepPlacement
    from atdm_sitl.sim.flight_stacks import make_autopilot
    from atdm_sitl.sim.options import RunOptions

    px4_bin = tmp_path / "px4" if autopilot == "px4" else None
    options = RunOptions(autopilot, tmp_path, px4_bin=px4_bin, flight_script=FlightScript(0.0, 5.0))
    with pytest.raises(UsageError, match="scripted take-off"):
        make_autopilot(options, LockstepPlacement())
    embedded = make_autopilot(
        RunOptions("embedded", tmp_path, flight_script=FlightScript(0.0, 5.0)), LockstepPlacement()
    )
    assert "--takeoff-at" in embedded.command()
