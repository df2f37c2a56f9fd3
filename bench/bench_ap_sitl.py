"""Benchmark: full SITL with the embedded autopilot (bench/RESULTS.md): plant and autopilot in separate
processes over real sockets, MAVSDK flying, sim seconds per wall second over a hover.

Starts ``atdm-sitl autopilot`` and ``atdm-sitl run --autopilot external``, arms and takes off with
MAVSDK, then reads the autopilot's clock (ATTITUDE.time_boot_ms is simulation time) on the ground
station port 14550+N while the vehicle hovers for ``--hover`` simulated seconds. Prints the
real-time factor of the hover (target >= 20x), the estimated horizontal drift, and the machine load
(the figure depends on it: 2 shared cores here).

Where the time goes: the CPU time (user + system, from /proc/PID/stat) each process spent during the
hover, per 4 ms sensor tick, beside the wall time per tick (lockstep is a ping-pong, so with the
ends sleeping in turn wall ~= plant CPU + autopilot CPU + the socket round trips + scheduling, less
the autopilot's work after its reply; with the ends polling each one's CPU is about the wall). ``--profile DIR`` runs both
processes under cProfile (which slows them ~1.5-2x; use it for the distribution, not the total) and
prints each one's top functions in microseconds of own time per tick; the .prof files stay in DIR.

Placement (``--lockstep-cpu``, default ``auto``, resolved as ``atdm-sitl run`` resolves it for the
embedded autopilot, :mod:`atdm_sitl.sim.affinity`): ``spread`` puts the two lockstep threads on
two cores, each polling for the other's next message; ``pair`` on one core, sleeping in turn;
``none`` leaves them to the scheduler. It matters: with the ends on different cores and sleeping,
every hand-off is a cross-core wake-up and the autopilot's flight core measured ~215 us CPU per
tick instead of ~120 us on the same recorded flight (bench/bench_ap_replay.py --separate, with and
without --cpu). The last line says what was used.

``--autopilot-path DIR`` runs the autopilot from another checkout (e.g. a ``git worktree`` of an
older commit) against this checkout's plant: an A/B of an autopilot change.

    .venv/bin/python bench/bench_ap_sitl.py [--hover 60] [--instance 12] [--profile DIR]
        [--lockstep-cpu auto|spread|pair|none|N]
        [--autopilot-path DIR]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = [sys.executable, "-c", "from atdm_sitl.cli import main; main()"]
#: The console script (a Python file), so cProfile can run it as a script.
CLI_SCRIPT = Path(sys.executable).with_name("atdm-sitl")
TARGET_X = 20.0
TICK_S = 0.004  # one IMU period: one HIL_SENSOR / HIL_ACTUATOR_CONTROLS round trip


def start(args: list[str], log: Path, profile: Path | None = None, pythonpath: Path | None = None) -> subprocess.Popen:
    cmd = (
        CLI + args
        if profile is None
        else [sys.executable, "-m", "cProfile", "-o", str(profile), str(CLI_SCRIPT), *args]
    )
    env = None
    if pythonpath is not None:  # another checkout's atdm_sitl first on the path (A/B of a change)
        paths = [str(pythonpath), os.environ.get("PYTHONPATH", "")]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in paths if p))
    # cwd outside any checkout: `python -c` puts the cwd first on sys.path, ahead of PYTHONPATH.
    return subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=open(log, "wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
        env=env,
        cwd=log.parent,
    )


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads) so far."""
    return _stat_cpu_s(Path(f"/proc/{pid}/stat"))


def thread_cpu_s(pid: int) -> dict[int, float]:
    """CPU seconds per thread id of a process (/proc/PID/task/TID/stat)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out[int(task.name)] = _stat_cpu_s(task / "stat")
        except (FileNotFoundError, ProcessLookupError):
            continue  # the thread ended meanwhile
    return out


def _stat_cpu_s(path: Path) -> float:
    user, system = _stat_user_sys_s(path)
    return user + system


def _stat_user_sys_s(path: Path) -> tuple[float, float]:
    fields = path.read_text().rsplit(")", 1)[1].split()
    tck = os.sysconf("SC_CLK_TCK")
    return int(fields[11]) / tck, int(fields[12]) / tck


def user_sys_s(pid: int) -> tuple[float, float]:
    """(user, system) CPU seconds of a process so far: system time is the kernel's share (socket
    syscalls, loopback TCP delivery, wake-ups)."""
    return _stat_user_sys_s(Path(f"/proc/{pid}/stat"))


def stop(proc: subprocess.Popen) -> None:
    for sig, wait_s in ((signal.SIGINT, 15.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            return
        try:
            os.killpg(proc.pid, sig)
            proc.wait(timeout=wait_s)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            continue


def hover_clock(instance: int, hover_s: float, deadline_s: float, on_edge=lambda: None) -> tuple[float, float, float]:
    """(sim seconds, wall seconds, max horizontal drift of the estimate in m) over the hover;
    ``on_edge()`` runs at its start and at its end (CPU snapshots)."""
    from atdm_sitl.mavlink.codec import MavCodec

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 14550 + instance))
    sock.settimeout(1.0)
    codec = MavCodec(255, 191)
    first = None
    start_xy = None
    drift = 0.0
    end = time.monotonic() + deadline_s
    try:
        while time.monotonic() < end:
            try:
                data, _ = sock.recvfrom(65535)
            except TimeoutError:
                continue
            now = time.monotonic()
            for msg in codec.decode(data):
                if msg.get_type() == "LOCAL_POSITION_NED":
                    if start_xy is None:
                        start_xy = (msg.x, msg.y)
                    drift = max(drift, math.hypot(msg.x - start_xy[0], msg.y - start_xy[1]))
                if msg.get_type() != "ATTITUDE":
                    continue
                t_sim = msg.time_boot_ms * 1e-3
                if first is None:
                    on_edge()
                    first = (t_sim, now)
                elif t_sim - first[0] >= hover_s:
                    on_edge()
                    return t_sim - first[0], now - first[1], drift
    finally:
        sock.close()
    raise TimeoutError("the hover did not complete in time")


async def take_off(instance: int) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.telemetry import FlightMode

    async def first(gen, pred):
        async for v in gen:
            if pred(v):
                return v

    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mav:
        await mav.add_any_connection(f"udpin://127.0.0.1:{14540 + instance}")
        system = await mav.first_autopilot(timeout_s=10.0)
        telemetry, action = TelemetryAsync(system), ActionAsync(system)
        await asyncio.wait_for(first(telemetry.subscribe_health_all_ok(), bool), 120)
        await asyncio.wait_for(first(telemetry.subscribe_health(), lambda h: h.is_armable), 60)
        await action.arm()
        await action.takeoff()
        await asyncio.wait_for(first(telemetry.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD), 120)


def codec_cost_per_tick_us(ticks: int = 5000) -> dict[str, float]:
    """CPU us per tick of the HIL frames both ends handle (pymavlink pack + parse), per CRC implementation.

    Per 4 ms tick the plant encodes a HIL_SENSOR, 0.8 HIL_STATE_QUATERNION (PX4 asks for one every
    5000 us) and 0.04 HIL_GPS (10 Hz), and decodes one HIL_ACTUATOR_CONTROLS; the autopilot does the
    converse. pymavlink computes its CRC with ``fastcrc`` when installed, else in pure Python per byte.
    """
    from pymavlink.dialects.v20 import development as dialect

    from atdm_sitl.mavlink.codec import MavCodec, mavlink
    from atdm_sitl.sim.hil_frames import hil_sensor

    sensor = hil_sensor(1, 4095)
    quat = mavlink.MAVLink_hil_state_quaternion_message(
        1, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 473977000, 85456000, 488000, 1, 2, 3, 4, 5, 6, 7, 8
    )
    gps = mavlink.MAVLink_hil_gps_message(1, 3, 473977000, 85456000, 488000, 80, 120, 5, 1, 2, 3, 0, 14, 0, 0)
    controls = mavlink.MAVLink_hil_actuator_controls_message(1, [0.5] * 6 + [0.0] * 10, 129, 1)
    out = {}
    original = dialect.x25crc
    impls = [
        ("pure Python", getattr(dialect, "_x25crc_slow", None)),
        ("fastcrc", getattr(dialect, "_x25crc_fast", None)),
    ]
    try:
        for name, impl in impls:
            if impl is None or (name == "fastcrc" and original is not impl):
                continue  # fastcrc not installed
            dialect.x25crc = impl  # looked up at call time by pack and decode
            plant, ap = MavCodec(1, 200), MavCodec(13, 1)
            t = time.process_time()
            for k in range(ticks):
                wire = (
                    plant.encode(sensor)
                    + (plant.encode(quat) if k % 5 else b"")
                    + (plant.encode(gps) if k % 25 == 0 else b"")
                )
                ap.decode(wire)
                plant.decode(ap.encode(controls))
            out[name] = (time.process_time() - t) / ticks * 1e6
    finally:
        dialect.x25crc = original
    return out


#: The function each process runs once per tick (its call count is the process's tick count).
TICK_FUNCTIONS = {"plant": ("lockstep.py", "tick"), "autopilot": ("app.py", "step")}


#: Per-tick layers, as (file suffix, function, line; 0 = all, -1 = the largest) whose cumulative time
#: is summed. Waiting for the peer shows up inside select/send (lockstep is a ping-pong), so it is
#: listed apart.
LAYERS = {
    "plant": {
        "physics (Plant.step: rotors, tendons, drives, 4 x mj_step)": [("plant/plant.py", "step", 238)],
        "truth (mj_forward + readouts)": [("plant/plant.py", "truth", 0)],
        "sensors (IMU, mag, baro, GPS models)": [("sensors/suite.py", "sample", 0)],
        "HIL frames: build (hil_convert + hil_messages)": [
            ("sim/hil_convert.py", "hil_sensor", 0),
            ("sim/hil_convert.py", "hil_gps", 0),
            ("sim/hil_convert.py", "hil_state_quaternion", 0),
            ("mavlink/hil_messages.py", "pack_payload", 0),
        ],
        "HIL frames: pack + parse (codec)": [
            ("mavlink/codec.py", "encode", 0),
            ("mavlink/codec.py", "encode_value", 0),
            ("mavlink/codec.py", "decode", 0),
        ],
        "actuation (controls -> rotors/arm)": [("sim/lockstep.py", "_apply_controls", 0)],
        "socket wait + syscalls (select, send)": [
            ("~", "<built-in method select.select>", 0),
            ("~", "<method 'send' of '_socket.socket' objects>", 0),
        ],
    },
    "autopilot": {
        "estimator (EKF)": [("estimation/estimator.py", "update", 0)],
        "controller (cascade, observers, allocation)": [("control/controller.py", "update", -1)],
        "commander + navigator": [("autopilot/commander.py", "step", 0)],
        "HIL frames: parse (codec) + unpack": [
            ("mavlink/codec.py", "decode", 0),
        ],
        "HIL reply: build + pack": [
            ("autopilot/hil_client.py", "actuator_controls", 0),
            ("mavlink/codec.py", "encode_value", 0),
        ],
        "socket wait + syscalls (select, sendall)": [
            ("~", "<built-in method select.select>", 0),
            ("~", "<method 'sendall' of '_socket.socket' objects>", 0),
        ],
    },
}


def _layer_us(stats: dict, keys, ticks: int) -> float:
    """Cumulative time of the functions named by (file suffix, name, line): line 0 = every function
    of that name in the file, -1 = the one with the most cumulative time (a method whose name other
    classes of the file share, e.g. Controller.update around _Eso.update)."""
    total = 0.0
    for suffix, name, want_line in keys:
        found = [
            v[3]
            for (file, line, func), v in stats.items()
            if func == name and file.endswith(suffix) and want_line in (0, -1, line)
        ]
        total += max(found, default=0.0) if want_line == -1 else sum(found)
    return total / ticks * 1e6


def print_profile(path: Path, name: str, top: int = 18) -> None:
    import pstats

    if not path.exists():
        print(f"  ({name}: no profile written)")
        return
    st = pstats.Stats(str(path))
    total = st.total_tt
    file_end, func_name = TICK_FUNCTIONS[name]
    ticks = max((v[1] for k, v in st.stats.items() if k[0].endswith(file_end) and k[2] == func_name), default=1)
    rows = sorted(st.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:top]
    print(
        f"{name}: cProfile over the whole process life ({ticks} ticks, {total:.1f} s own time; cProfile "
        f"inflates every Python call, so read the split, not the totals); top by own time, us per tick:"
    )
    for (file, line, func), (cc, nc, tt, ct, _) in rows:
        where = f"{Path(file).name}:{line}" if line else file
        print(f"  {tt / ticks * 1e6:8.1f} us/tick own  {ct / ticks * 1e6:8.1f} cum  {nc:>9}  {func}  ({where})")
    print(f"{name}: by layer (cumulative us per tick under cProfile):")
    for layer, keys in LAYERS[name].items():
        print(f"  {_layer_us(st.stats, keys, ticks):8.1f}  {layer}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hover", type=float, default=60.0, help="simulated seconds of hover to time")
    parser.add_argument("--instance", type=int, default=12)
    parser.add_argument(
        "--profile",
        type=Path,
        default=None,
        metavar="DIR",
        help="run both processes under cProfile and print their top functions",
    )
    parser.add_argument(
        "--lockstep-cpu",
        default="auto",
        metavar="auto|spread|pair|none|N",
        help="where the plant's simulation thread and the autopilot's flight-core thread run, "
        "as `atdm-sitl run` places them for the embedded autopilot (auto: the runner's "
        "policy for it)",
    )
    parser.add_argument(
        "--autopilot-path",
        type=Path,
        default=None,
        metavar="DIR",
        help="run the autopilot from another checkout (its atdm_sitl first on PYTHONPATH), the "
        "plant from this one: an A/B of an autopilot change on the same plant",
    )
    args = parser.parse_args()
    from atdm_sitl.sim import affinity

    # The runner's policy for its own embedded autopilot. This bench starts the autopilot itself
    # (--autopilot external, so it can run under cProfile), so it pins the autopilot's main thread
    # (the flight core, tid == pid) itself, after its ground-link thread exists, as the runner does,
    # and tells both ends how long to poll.
    placement = affinity.resolve_placement(affinity.parse_lockstep_cpu(args.lockstep_cpu), "embedded")
    plant_policy = (
        "none" if placement.plant_cpu is None else "spread" if placement.busy_wait_s > 0 else str(placement.plant_cpu)
    )
    busy_wait_us = str(round(placement.busy_wait_s * 1e6))
    if args.profile is not None:
        args.profile.mkdir(parents=True, exist_ok=True)
    prof = (lambda name: None) if args.profile is None else (lambda name: args.profile / f"{name}.prof")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        poll = ["--busy-wait-us", busy_wait_us] if placement.busy_wait_s > 0 else []  # older checkouts lack it
        autopilot = start(
            ["autopilot", "--instance", str(args.instance), *poll],
            tmp / "autopilot.log",
            prof("autopilot"),
            args.autopilot_path,
        )
        plant = start(
            [
                "run",
                "--speed",
                "max",
                "--autopilot",
                "external",
                "--instance",
                str(args.instance),
                "--duration",
                "100000",
                "--lockstep-cpu",
                plant_policy,
                "--out",
                str(tmp / "run"),
            ],
            tmp / "plant.log",
            prof("plant"),
        )
        snaps: list[tuple[float, float, dict[int, float]]] = []
        try:
            asyncio.run(take_off(args.instance))
            cpu = placement.flight_stack_cpu
            if cpu is not None and not affinity.pin_thread(autopilot.pid, cpu):
                raise RuntimeError("the autopilot process went away")
            sim_s, wall_s, drift_m = hover_clock(
                args.instance,
                args.hover,
                deadline_s=args.hover * 10 + 60,
                on_edge=lambda: snaps.append(
                    (
                        cpu_s(plant.pid),
                        cpu_s(autopilot.pid),
                        thread_cpu_s(autopilot.pid),
                        user_sys_s(plant.pid),
                        user_sys_s(autopilot.pid),
                    )
                ),
            )
        finally:
            stop(plant)
            stop(autopilot)
    load1, _, _ = os.getloadavg()
    ticks = round(sim_s / TICK_S)
    x = sim_s / wall_s
    print(
        f"hover: {sim_s:.1f} sim s in {wall_s:.1f} wall s = {x:.2f}x real time "
        f"(target >= {TARGET_X:g}x: {'met' if x >= TARGET_X else f'NOT met, {TARGET_X / x:.1f}x short'})"
    )
    (p0, a0, th0, pus0, aus0), (p1, a1, th1, pus1, aus1) = snaps
    plant_us, ap_us, wall_us = (p1 - p0) / ticks * 1e6, (a1 - a0) / ticks * 1e6, wall_s / ticks * 1e6
    # The main thread (tid = pid) runs the flight core; the others are the ground link (wall-clock
    # timers: a cost per wall second, so per tick it shrinks as the simulation gets faster).
    core_us = (th1.get(autopilot.pid, 0.0) - th0.get(autopilot.pid, 0.0)) / ticks * 1e6
    if placement.busy_wait_s > 0:
        # Both ends poll while the other computes: each one's CPU is about the wall time, and the work
        # overlaps (the autopilot's fusion step and commander run while the plant steps).
        print(
            f"per 4 ms tick ({ticks} ticks): wall {wall_us:.0f} us; CPU, polling included: plant process "
            f"{plant_us:.0f} us, autopilot process {ap_us:.0f} us"
        )
    else:
        print(
            f"per 4 ms tick ({ticks} ticks): wall {wall_us:.0f} us = plant process CPU {plant_us:.0f} us + "
            f"autopilot process CPU {ap_us:.0f} us + {wall_us - plant_us - ap_us:.0f} us neither "
            f"(socket round trips, scheduling, the other jobs on the machine; minus the overlap)"
        )
    print(f"  autopilot: flight-core thread {core_us:.0f} us, ground-link and other threads {ap_us - core_us:.0f} us")
    per_tick = lambda a, b: (b - a) / ticks * 1e6
    print(
        f"  user / system CPU: plant {per_tick(pus0[0], pus1[0]):.0f} / {per_tick(pus0[1], pus1[1]):.0f} us, "
        f"autopilot {per_tick(aus0[0], aus1[0]):.0f} / {per_tick(aus0[1], aus1[1]):.0f} us"
    )
    if placement.busy_wait_s == 0:
        print(
            f"  ceiling if the other process cost nothing: plant alone {TICK_S * 1e6 / plant_us:.1f}x, "
            f"autopilot alone {TICK_S * 1e6 / ap_us:.1f}x real time"
        )
    costs = codec_cost_per_tick_us()
    print(
        "HIL frames per tick, both ends together (pack + parse, CPU): "
        + ", ".join(f"CRC {k} {v:.0f} us" for k, v in costs.items())
        + ("" if "fastcrc" in costs else "  (install fastcrc: pymavlink uses it when present)")
    )
    print(f"estimated horizontal drift during the hover: {drift_m:.3f} m")
    print(f"load average {load1:.2f} on {os.cpu_count()} cores; lockstep ends {placement.name}")
    if args.profile is not None:
        for name in ("plant", "autopilot"):
            print_profile(prof(name), name)


if __name__ == "__main__":
    main()
