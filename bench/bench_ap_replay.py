"""The embedded autopilot's flight-core cost per sensor tick on a RECORDED flight, and the regression
check for optimisations that must not change numbers. CPU us (thread time); prints figures, asserts
nothing.

``record`` flies the real plant and sensors in one process against the autopilot of this checkout
(the bytes the plant sends per tick are built as :meth:`atdm_sitl.sim.lockstep.LockstepLoop.tick`
builds them: HIL_SENSOR, HIL_GPS when due, HIL_STATE_QUATERNION every 5000 us as PX4 asks) through a
real loopback TCP connection, with a fixed command schedule: arm 10 s after the estimator is ready,
take off, a DO_REPOSITION 3 m north-east, land, auto-disarm. It saves the per-tick wire bytes and
the command schedule (a pickle of plain values).

``replay`` feeds those bytes, open loop, to an :class:`AutopilotApp` (its real HilClient over a real
loopback socket, the loop body of :meth:`AutopilotApp.run`: receive, step, queue_reply, flush,
after_reply) and issues the commands at the recorded ticks. It prints the flight core's thread CPU per
tick (mean and median, split into the receive / step / reply phases and the work after the reply) and saves the outputs per tick (motors, aux,
armed, setpoint, estimate) to an .npz; ``compare`` prints the largest differences between two such
files. To check a change against an older commit, replay the same recording with the old package
first on the path::

    git worktree add /tmp/ap_old <commit>
    .venv/bin/python bench/bench_ap_replay.py record /tmp/flight.pkl
    PYTHONPATH=/tmp/ap_old .venv/bin/python bench/bench_ap_replay.py replay /tmp/flight.pkl /tmp/old.npz
    .venv/bin/python bench/bench_ap_replay.py replay /tmp/flight.pkl /tmp/new.npz
    .venv/bin/python bench/bench_ap_replay.py compare /tmp/old.npz /tmp/new.npz

(this script uses only the app's public seams, so it runs against older checkouts too).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import pickle
import socket
import statistics
import time
from pathlib import Path

import numpy as np

TICK_US = 4000
#: Command schedule of the recorded flight, in seconds after the estimator first reports ready.
ARM_AFTER_READY_S = 10.0
REPOSITION_AFTER_ARM_S = 15.0
LAND_AFTER_ARM_S = 35.0


def _server() -> tuple[socket.socket, int]:
    lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    lsock.bind(("127.0.0.1", 0))
    lsock.listen(1)
    return lsock, lsock.getsockname()[1]


def _app(port: int):
    from atdm_sitl.autopilot.app import AutopilotApp
    from atdm_sitl.autopilot.hil_client import HilClient
    from atdm_sitl.vehicle.loader import load_vehicle

    app = AutopilotApp(load_vehicle(), instance=0)
    app.hil = HilClient(0, port=port)
    # The latest estimate, as the app's step got it (the commander's status holds the one of its
    # last run, which need not be this frame's).
    update = app.estimator.update

    def capture(frame, **kwargs):
        app.last_estimate = update(frame, **kwargs)
        return app.last_estimate

    app.estimator.update = capture
    return app


def _connect(app, lsock: socket.socket) -> socket.socket:
    app.hil.connect(time.monotonic() + 5.0)
    conn, _ = lsock.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    conn.settimeout(5.0)
    conn.recv(65536)  # the client's HEARTBEAT + SET_MESSAGE_INTERVAL
    return conn


def _recv_reply(conn: socket.socket, rx, time_us: int):
    """The HIL_ACTUATOR_CONTROLS for ``time_us`` (every blocking read has the socket's deadline)."""
    from atdm_sitl.mavlink import hil_messages as hm

    while True:
        for msg in rx.decode(conn.recv(65536)):
            if isinstance(msg, hm.ActuatorControls) and msg.time_us >= time_us:
                return msg


def _command(app, cmd: tuple):
    from atdm_sitl.autopilot.commands import CommandRequest

    return app.commander.handle_command(CommandRequest(*cmd))


def record(path: Path, seconds: float) -> None:
    from atdm_sitl.mavlink import hil_messages as hm
    from atdm_sitl.mavlink.codec import MavCodec
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.sensors.cadence import Cadence
    from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
    from atdm_sitl.sim.hil_convert import hil_state_quaternion
    from atdm_sitl.sim.lockstep import encode_sensor_frames
    from atdm_sitl.vehicle.loader import load_vehicle

    vehicle = load_vehicle()
    plant = Plant(vehicle, "atdm")
    sensors = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(1))
    steps = round(TICK_US * 1e-6 / plant.physics_dt_s)
    plant.step(steps)
    tx = MavCodec(1, 200)
    rx = MavCodec(1, 200, vocabulary=(hm.ActuatorControls,))
    gt = Cadence(5000, plant.time_us)
    lsock, port = _server()
    app = _app(port)
    conn = _connect(app, lsock)
    ticks: list[bytes] = []
    commands: list[tuple[int, tuple]] = []
    ready_at = armed_at = None
    hover: list[tuple] = []  # (s since arming, truth NED position)
    schedule: list[tuple[float, tuple]] = []
    try:
        for k in range(int(round(seconds * 1e6 / TICK_US))):
            truth = plant.truth()
            frame = sensors.sample(truth)
            out = encode_sensor_frames(tx, frame)
            if gt.due(truth.time_us):
                out += tx.encode_value(hil_state_quaternion(truth, sensors.geodetic.linear(truth.position_ned_m)))
            ticks.append(out)
            t_s = truth.time_us * 1e-6
            if ready_at is None and app.commander.status().ready_to_arm:
                ready_at = t_s
                schedule = [(ready_at + ARM_AFTER_READY_S, (400, 1.0, 0.0)), (ready_at + ARM_AFTER_READY_S, (22,))]
            while schedule and t_s >= schedule[0][0]:
                cmd = schedule.pop(0)[1]
                res = _command(app, cmd)
                commands.append((k, cmd))
                print(f"  t={t_s:7.3f} s command {cmd[0]} -> result {res.result} {res.text}")
                if cmd[0] == 400:
                    armed_at = t_s
                    est = app.commander.status().estimate
                    lat, lon = _geo_offset(est, 3.0, 3.0)
                    schedule += [
                        (
                            armed_at + REPOSITION_AFTER_ARM_S,
                            (192, -1.0, 1.0, 0.0, float("nan"), lat, lon, float("nan")),
                        ),
                        (armed_at + LAND_AFTER_ARM_S, (21,)),
                    ]
            conn.sendall(out)
            for f in app.hil.receive(timeout_s=1.0):
                o, armed = app.step(f)
                app.hil.queue_reply(f.time_us, o, armed)
            app.hil.flush()
            getattr(app, "after_reply", lambda: None)()
            if armed_at is not None:
                hover.append((t_s - armed_at, *truth.position_ned_m.tolist()))
            ctl = _recv_reply(conn, rx, truth.time_us)
            armed = bool(ctl.mode & 128)
            plant.set_rotor_commands(np.asarray(ctl.controls[:6]) if armed else np.zeros(6))
            plant.step(steps)
    finally:
        conn.close()
        lsock.close()
        app.hil.close()
        app.link.close()
    st = app.commander.status()
    print(
        f"recorded {len(ticks)} ticks, {len(commands)} commands; end: armed {st.armed}, landed {st.landed_state!r}, "
        f"truth z {plant.truth().position_ned_m[2]:.3f} m"
    )
    h = np.array(hover)
    for lo, hi, what in (
        (8.0, REPOSITION_AFTER_ARM_S, "hover after take-off"),
        (REPOSITION_AFTER_ARM_S + 8.0, LAND_AFTER_ARM_S, "hover after the reposition"),
    ):
        seg = h[(h[:, 0] >= lo) & (h[:, 0] < hi), 1:]
        if len(seg):
            dev = seg - seg.mean(axis=0)
            print(
                f"  {what} ({lo:g}-{hi:g} s after arming): truth within {np.hypot(dev[:, 0], dev[:, 1]).max():.4f} m "
                f"horizontally, {np.abs(dev[:, 2]).max():.4f} m vertically of its mean"
            )
    path.write_bytes(pickle.dumps({"ticks": ticks, "commands": commands}))


def _geo_offset(est, north_m: float, east_m: float) -> tuple[float, float]:
    from atdm_sitl.autopilot.geo import ned_to_geo

    lat, lon = ned_to_geo(
        est.origin.lat_deg,
        est.origin.lon_deg,
        float(est.position_ned_m[0]) + north_m,
        float(est.position_ned_m[1]) + east_m,
    )
    return lat, lon  # COMMAND_LONG carries degrees (only COMMAND_INT's x/y are deg*1e7)


def _feed(ticks: list[bytes], lsock: socket.socket, cpu: int | None, plant_load: bool) -> None:
    """The plant's end in another process: each tick's bytes, then wait for its reply (lockstep).
    ``plant_load``: also step a real plant and sensor suite per tick (results unused), so the
    autopilot shares its core with the plant's working set as in the full SITL."""
    from atdm_sitl.mavlink import hil_messages as hm
    from atdm_sitl.mavlink.codec import MavCodec

    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    load = None
    if plant_load:
        from atdm_sitl.plant.plant import Plant
        from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
        from atdm_sitl.sim.hil_convert import hil_sensor
        from atdm_sitl.vehicle.loader import load_vehicle

        vehicle = load_vehicle()
        plant = Plant(vehicle, "atdm")
        sensors = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(1))
        tx = MavCodec(1, 200)
        plant.step(4)  # the HIL clock starts above zero
        load = lambda: tx.encode_value(hil_sensor(sensors.sample(plant.truth())))
    rx = MavCodec(1, 200, vocabulary=(hm.ActuatorControls,))
    conn, _ = lsock.accept()
    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    conn.settimeout(5.0)
    conn.recv(65536)
    for data in ticks:
        if load is not None:
            load()
        conn.sendall(data)
        _recv_reply(conn, rx, 0)
        if load is not None:
            plant.set_rotor_commands(np.full(6, 0.5))
            plant.step(4)
    conn.close()


def replay(
    path: Path, out: Path | None, *, separate: bool = False, cpu: int | None = None, plant_load: bool = False
) -> dict[str, float]:
    """See the module docstring. ``separate``: the plant's end runs in a child process (as in the
    full SITL, where the hand-off between processes costs wake-ups and caches); ``cpu``: both ends
    pinned to that core."""
    from atdm_sitl.mavlink import hil_messages as hm
    from atdm_sitl.mavlink.codec import MavCodec

    rec = pickle.loads(path.read_bytes())
    ticks, commands = rec["ticks"], rec["commands"]
    lsock, port = _server()
    app = _app(port)
    child = None
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    if separate:
        child = multiprocessing.get_context("fork").Process(target=_feed, args=(ticks, lsock, cpu, plant_load))
        child.start()
        app.hil.connect(time.monotonic() + 5.0)
        conn = None
    else:
        conn = _connect(app, lsock)
    rx = MavCodec(1, 200, vocabulary=(hm.ActuatorControls,))
    cmd_at: dict[int, list[tuple]] = {}
    for k, cmd in commands:
        cmd_at.setdefault(k, []).append(cmd)
    n = len(ticks)
    log = {
        "motors": np.zeros((n, 6)),
        "aux": np.zeros((n, 6)),
        "armed": np.zeros(n, bool),
        "sp_pos": np.zeros((n, 3)),
        "sp_vel": np.zeros((n, 3)),
        "sp_yaw": np.zeros(n),
        "est_pos": np.zeros((n, 3)),
        "est_vel": np.zeros((n, 3)),
        "est_quat": np.zeros((n, 4)),
    }
    t_rx, t_step, t_tx, t_after = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
    clock = time.thread_time
    # The work the reply does not wait for (newer apps): the estimator's filter side, the commander,
    # the controller's position loops.
    after_reply = getattr(app, "after_reply", lambda: None)
    try:
        for k, data in enumerate(ticks):
            for cmd in cmd_at.get(k, ()):
                _command(app, cmd)
            if conn is not None:
                conn.sendall(data)
            a = clock()
            frames = app.hil.receive(timeout_s=1.0)
            b = clock()
            for f in frames:
                o, armed = app.step(f)
                c = clock()
                app.hil.queue_reply(f.time_us, o, armed)
            app.hil.flush()
            d = clock()
            after_reply()
            t_rx[k], t_step[k], t_tx[k], t_after[k] = b - a, c - b, d - c, clock() - d
            if conn is not None:
                _recv_reply(conn, rx, 0)
            log["motors"][k] = np.asarray(o.motors, dtype=float)[:6]
            log["aux"][k] = np.asarray(o.aux, dtype=float)[:6]
            log["armed"][k] = armed
            st = app.commander.status()
            sp, est = st.setpoint, app.last_estimate
            if sp is not None:
                log["sp_pos"][k], log["sp_vel"][k], log["sp_yaw"][k] = (
                    sp.position_ned_m,
                    sp.velocity_ned_m_s,
                    sp.yaw_rad,
                )
            log["est_pos"][k], log["est_vel"][k], log["est_quat"][k] = (
                est.position_ned_m,
                est.velocity_ned_m_s,
                est.quat_ned_frd,
            )
    finally:
        if conn is not None:
            conn.close()
        if child is not None:
            child.join(10.0)
        lsock.close()
        app.hil.close()
        app.link.close()
        if cpu is not None:
            os.sched_setaffinity(0, range(os.cpu_count() or 1))
    if out is not None:
        np.savez(out, **log)
    total = (t_rx + t_step + t_tx + t_after) * 1e6
    armed = log["armed"]
    res = {
        "ticks": n,
        "armed_ticks": int(armed.sum()),
        "core_mean_us": float(total.mean()),
        "core_median_us": float(np.median(total)),
        "core_max_us": float(total.max()),  # a compile in flight would show here (ms)
        "armed_core_mean_us": float(total[armed].mean()) if armed.any() else float("nan"),
        "receive_mean_us": float(t_rx.mean() * 1e6),
        "step_mean_us": float(t_step.mean() * 1e6),
        "reply_mean_us": float(t_tx.mean() * 1e6),
        "after_reply_mean_us": float(t_after.mean() * 1e6),
        "to_reply_mean_us": float((t_rx + t_step + t_tx).mean() * 1e6),
        "armed_step_mean_us": float(t_step[armed].mean() * 1e6) if armed.any() else float("nan"),
    }
    return res


def compare(a: Path, b: Path) -> None:
    x, y = np.load(a), np.load(b)
    for key in x.files:
        u, v = x[key].astype(float), y[key].astype(float)
        both_nan = np.isnan(u) & np.isnan(v)
        d = np.where(both_nan, 0.0, np.abs(u - v))
        d = np.where(np.isnan(d), np.inf, d)
        worst = np.unravel_index(np.argmax(d), d.shape) if d.size else ()
        print(
            f"  {key:8s} max |diff| {float(d.max()):.3e}  (at {worst}; {int((d > 0).sum())} differing values "
            f"of {d.size})"
        )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("path", type=Path)
    r.add_argument("--seconds", type=float, default=70.0)
    q = sub.add_parser("replay")
    q.add_argument("path", type=Path)
    q.add_argument("out", type=Path, nargs="?")
    q.add_argument("--repeat", type=int, default=1, help="replays; the figures of each are printed")
    q.add_argument("--separate", action="store_true", help="the plant's end in a child process")
    q.add_argument("--cpu", type=int, default=None, help="pin both ends to this core")
    q.add_argument("--plant-load", action="store_true", help="with --separate: the child also steps a real plant")
    c = sub.add_parser("compare")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    args = p.parse_args()
    if args.cmd == "record":
        record(args.path, args.seconds)
    elif args.cmd == "replay":
        runs = [
            replay(args.path, args.out, separate=args.separate, cpu=args.cpu, plant_load=args.plant_load)
            for _ in range(args.repeat)
        ]
        for k in runs[0]:
            vals = [r[k] for r in runs]
            print(
                f"{k:22s} "
                + "  ".join(f"{v:9.1f}" for v in vals)
                + (f"   median {statistics.median(vals):9.1f}" if len(vals) > 1 else "")
            )
    else:
        compare(args.a, args.b)


if __name__ == "__main__":
    main()
