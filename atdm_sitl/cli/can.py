"""``atdm-sitl can``: watch and poke the arm's CAN buses, and the bus-load report.

``monitor`` and ``send`` talk to a running simulator's socketcand port (``atdm-sitl can serve``, or
``atdm-sitl run --can``): ``--port`` (or ATDM_CAN_PORT) names it, or else the simulator's
``buses.json`` does (``--buses``; by default ``./buses.json``, which ``can serve`` writes, then
``runs/latest/buses.json``, which ``run --can`` writes once its flight stack engages lockstep).
``bus-load`` needs no simulator.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import click

from atdm_sitl.cli.types import OUTPUT_FILE, FiniteFloat
from atdm_sitl.errors import UsageError

#: Where ``--buses`` looks when not given: ``can serve``'s default, then ``run``'s default ``--out``.
DEFAULT_BUSES = (Path("buses.json"), Path("runs/latest/buses.json"))

_host = click.option(
    "--host",
    default="127.0.0.1",
    envvar="ATDM_CAN_HOST",
    show_default=True,
    metavar="ADDR",
    help="socketcand host. Env: ATDM_CAN_HOST.",
)
_port = click.option(
    "--port",
    default=None,
    type=click.IntRange(1, 65535),
    envvar="ATDM_CAN_PORT",
    metavar="PORT",
    help="socketcand port. Default: the one in --buses. Env: ATDM_CAN_PORT.",
)
_buses = click.option(
    "--buses",
    "buses_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    metavar="FILE",
    help="buses.json of the running simulator, read when --port is not given. "
    "Default: ./buses.json, else runs/latest/buses.json.",
)
_channel = click.option(
    "--channel",
    default="can0",
    envvar="ATDM_CAN_CHANNEL",
    show_default=True,
    metavar="CH",
    help="CAN channel. Env: ATDM_CAN_CHANNEL.",
)


@click.group()
def can() -> None:
    """The arm's CAN buses: monitor, send, bus-load, serve."""


def _port_from_buses(buses_path: Path | None) -> tuple[int, str]:
    """socketcand's port from a buses.json, and where it came from (for the messages)."""
    candidates = (buses_path,) if buses_path is not None else DEFAULT_BUSES
    path = next((p for p in candidates if p.is_file()), None)
    if path is None:
        tried = (
            f"{candidates[0]} does not exist"
            if len(candidates) == 1
            else ("neither " + " nor ".join(str(p) for p in candidates) + " exists")
        )
        raise UsageError(
            f"no --port given and no buses.json found ({tried}): start `atdm-sitl run --can` "
            "(it writes DIR/buses.json once its flight stack engages lockstep) or `atdm-sitl can serve`, "
            "then pass --buses DIR/buses.json or --port PORT"
        )
    try:
        port = int(json.loads(path.read_text(encoding="utf-8"))["socketcand"]["port"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"{path}: not a buses.json of atdm-sitl run --can / can serve ({exc})") from exc
    return port, f" (from {path})"


def _connect(host: str, port: int | None, channel: str, buses_path: Path | None):
    import can as pycan

    source = ""
    if port is None:
        port, source = _port_from_buses(buses_path)
    try:
        return pycan.Bus(interface="socketcand", host=host, port=port, channel=channel)
    except (OSError, TimeoutError, pycan.CanError) as exc:
        raise UsageError(f"cannot reach socketcand at {host}:{port}{source} channel {channel}: {exc}") from exc


@can.command()
@_host
@_port
@_buses
@_channel
@click.option("--count", type=int, default=0, metavar="N", help="Stop after N frames (0: until --duration or Ctrl-C).")
@click.option(
    "--duration",
    type=FiniteFloat(min=0.0),
    default=0.0,
    metavar="S",
    help="Stop after S seconds of wall time (0: no limit).",
)
def monitor(host: str, port: int | None, buses_path: Path | None, channel: str, count: int, duration: float) -> None:
    """Print every frame on CHANNEL, decoded as INNFOS where it can be."""
    from atdm_sitl.can import innfos_codec as ic
    from atdm_sitl.can.innfos_commands import COMMANDS

    bus = _connect(host, port, channel, buses_path)
    n, t_end = 0, (time.monotonic() + duration) if duration > 0 else None
    try:
        while (count == 0 or n < count) and (t_end is None or time.monotonic() < t_end):
            msg = bus.recv(timeout=0.2)
            if msg is None:
                continue
            n += 1
            if msg.is_error_frame:
                click.echo(f"{msg.timestamp:12.6f}  ERROR FRAME")
                continue
            data = bytes(msg.data)
            spec = COMMANDS.get(data[0]) if data else None
            reply = spec is not None and len(data) == spec.reply_dlc and len(data) != spec.request_dlc
            text = ic.describe(data, reply=reply) if msg.arbitration_id <= 0xFF else ""
            click.echo(f"{msg.timestamp:12.6f}  {msg.arbitration_id:03X}  [{len(data)}] {data.hex(' '):<23}  {text}")
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()


@can.command()
@_host
@_port
@_buses
@_channel
@click.argument("frame", metavar="ID#HEX")
def send(host: str, port: int | None, buses_path: Path | None, channel: str, frame: str) -> None:
    """Send one frame, candump style: ``001#0A3C000000`` (position 60 R to drive 1)."""
    import can as pycan

    try:
        arb, hexdata = frame.split("#", 1)
        msg = pycan.Message(arbitration_id=int(arb, 16), data=bytes.fromhex(hexdata), is_extended_id=False)
    except ValueError as exc:
        raise UsageError(f"frame must look like 001#0A3C000000, got {frame!r}") from exc
    bus = _connect(host, port, channel, buses_path)
    try:
        bus.send(msg)
        time.sleep(0.05)  # let the TCP write reach the server before the socket closes
    finally:
        bus.shutdown()
    click.echo(f"sent {msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()} on {channel}")


@can.command("bus-load")
@click.option(
    "--rate",
    "rate_hz",
    type=FiniteFloat(min=0.0, min_open=True),
    default=1000.0,
    show_default=True,
    metavar="HZ",
    help="INNFOS control rate.",
)
@click.option(
    "--servo-rate",
    "servo_rate_hz",
    type=FiniteFloat(min=0.0, min_open=True),
    default=100.0,
    show_default=True,
    metavar="HZ",
    help="Dynamixel cycle rate through the gateway.",
)
@click.option("--json", "as_json", is_flag=True, help="Machine-readable output.")
@click.pass_obj
def bus_load(obj, rate_hz: float, servo_rate_hz: float, as_json: bool) -> None:
    """Worst-case load of each CAN bus of the vehicle's layout, and of everything on one bus."""
    from atdm_sitl.can.bus_layout import BusLayout, load_report, report_dict

    rows = load_report(BusLayout.from_vehicle(obj.vehicle()), innfos_rate_hz=rate_hz, servo_rate_hz=servo_rate_hz)
    if as_json:
        click.echo(json.dumps(report_dict(rows, innfos_rate_hz=rate_hz, servo_rate_hz=servo_rate_hz), indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(
        title=f"CAN bus load at {rate_hz:g} Hz (INNFOS) / {servo_rate_hz:g} Hz (servos), 1 Mbit/s, worst-case stuffing"
    )
    for col in ("bus", "devices", "frames/s", "load", "budget", "fits"):
        t.add_column(col)
    for r in rows:
        t.add_row(
            r.bus,
            r.devices,
            f"{r.frames_per_s:,.0f}",
            f"{r.load:.1%}",
            f"{r.budget:.0%}",
            "yes" if r.fits else "[bold red]NO[/]",
        )
    Console().print(t)
    click.echo(
        "One INNFOS cycle = position write (5 B) + CVP request (1 B) + CVP reply (8 B) = 305 bit times worst case."
    )


@can.command()
@click.option(
    "--port",
    default=29536,
    type=int,
    envvar="ATDM_CAN_PORT",
    show_default=True,
    metavar="PORT",
    help="socketcand port to serve on 127.0.0.1 (0: any free). Env: ATDM_CAN_PORT.",
)
@click.option(
    "--buses-json",
    type=OUTPUT_FILE,
    default=Path("buses.json"),
    show_default=True,
    metavar="FILE",
    help="Where to write the endpoints.",
)
@click.option(
    "--duration",
    type=FiniteFloat(min=0.0, min_open=True),
    default=None,
    metavar="S",
    help="Stop after S seconds (default: Ctrl-C).",
)
@click.option(
    "--can-log",
    type=OUTPUT_FILE,
    default=None,
    metavar="FILE",
    help="Log every CAN frame (.blf, .asc, .log, .csv).",
)
@click.pass_obj
def serve(obj, port: int, buses_json: Path, duration: float | None, can_log: Path | None) -> None:
    """Run the actuator rig alone (rigid capstan load, no MuJoCo) behind socketcand and ptys."""
    from atdm_sitl.can.serve import CanSimulator

    sim = CanSimulator(obj.vehicle(), port=port, log_path=can_log)
    try:
        sim.write_buses_json(buses_json)
        click.echo(f"socketcand on {sim.server.host}:{sim.server.port}; endpoints in {buses_json}")
        sim.run(duration_s=duration)
    except KeyboardInterrupt:
        pass
    finally:
        sim.close()
