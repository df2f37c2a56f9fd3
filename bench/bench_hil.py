"""Benchmark: the plant + HIL bridge in lockstep against a minimal echo peer.

The peer (a separate process, so it does not share our GIL) answers every HIL_SENSOR with a
HIL_ACTUATOR_CONTROLS at hover, as fast as it can: what remains is the cost of our side. Printed:

- bare ``mujoco.mj_step`` of the plant's own model (the physics floor),
- ``Plant.step`` + ``Plant.truth`` (physics + rotor lag + tendon transmission + drives, and the
  one truth read per tick the loop needs),
- the full lockstep loop (sensors, MAVLink encode/decode, TCP, plant) at 250 Hz sensors / 1 kHz physics,

as real-time factors, and the bridge's cost as a multiple of the plant's: in wall time (includes
the round trip to the peer process, which suffers most when other jobs share the 2 cores) and in
CPU time of our process. Targets (issue 3): >= 40x real time and a bridge costing at most 3x the
physics. The plant alone runs at ~20-37x real time on this machine, so 40x is out of reach for the
loop whatever the bridge costs.

    .venv/bin/python bench/bench_hil.py [--seconds 20]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import socket
import time

import numpy as np


def echo_peer(port: int, hover: float, ready) -> None:
    """Connects, sends PX4's handshake, replies to every HIL_SENSOR at once; exits on EOF."""
    from atdm_sitl.mavlink.codec import MavCodec, mavlink

    codec = MavCodec(1, 1)
    sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    ready.set()
    req = mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                               115.0, 5000.0, 0, 0, 0, 0, 0)
    sock.sendall(codec.encode(req))
    controls = [hover] * 6 + [0.0] * 10
    while True:
        try:
            data = sock.recv(65536)
        except (TimeoutError, OSError):
            return
        if not data:
            return
        out = b"".join(codec.encode(mavlink.MAVLink_hil_actuator_controls_message(m.time_usec, controls, 129, 1))
                       for m in codec.decode(data) if m.get_type() == "HIL_SENSOR")
        if out:
            sock.sendall(out)


def bare_mj_step_s(model, data, steps: int) -> float:
    import mujoco

    t = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return time.perf_counter() - t


def run(seconds: float = 20.0) -> dict[str, float]:
    """Run the three measurements for ``seconds`` of simulation time each; returns the figures."""
    from atdm_sitl.mavlink.hil_server import HilServer
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
    from atdm_sitl.sim.arm_channels import ArmChannelMap
    from atdm_sitl.sim.lockstep import LockstepConfig, LockstepLoop
    from atdm_sitl.vehicle.config import load_vehicle

    vehicle = load_vehicle()
    steps = int(seconds * 1000)

    bare = Plant(vehicle, physics_dt_s=0.001)
    bare.set_rotor_commands(np.full(6, bare.hover_command()))
    t_bare = bare_mj_step_s(bare.model, bare.data, steps)

    plant_only = Plant(vehicle, physics_dt_s=0.001)
    plant_only.set_rotor_commands(np.full(6, plant_only.hover_command()))
    t, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps // 4):
        plant_only.step(4)
        plant_only.truth()  # the loop reads the truth once per tick too
    t_plant = time.perf_counter() - t
    cpu_plant = time.process_time() - cpu

    plant = Plant(vehicle, physics_dt_s=0.001)
    hover = plant.hover_command()
    with HilServer(0) as server:
        sensors = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(0))
        loop = LockstepLoop(plant, sensors, server, ArmChannelMap(vehicle), config=LockstepConfig(connect_timeout_s=10))
        ctx = mp.get_context("spawn")
        ready = ctx.Event()
        peer = ctx.Process(target=echo_peer, args=(server.port, hover, ready), daemon=True)
        peer.start()
        # Connect and reach lockstep (the free-run phase is paced at real time), then time lockstep only.
        loop.run(0.05)
        if not loop.lockstep:
            loop.run(0.5)
        assert loop.lockstep, "the echo peer never engaged lockstep"
        before = loop.counters.lockstep_timeouts
        t, cpu = time.perf_counter(), time.process_time()
        loop.run(seconds)
        t_hil = time.perf_counter() - t
        cpu_hil = time.process_time() - cpu  # our process only: excludes waiting for the peer
        timeouts = loop.counters.lockstep_timeouts - before
        server.disconnect()
        peer.join(5.0)
        if peer.is_alive():
            peer.terminate()
    figures = {
        "sim_s": seconds,
        "bare_mj_step_rtf": seconds / t_bare,
        "plant_step_rtf": seconds / t_plant,
        "hil_lockstep_rtf": seconds / t_hil,
        "hil_over_mj_step": t_hil / t_bare,
        "hil_over_plant_step": t_hil / t_plant,
        "bridge_over_plant": (t_hil - t_plant) / t_plant,
        "bridge_cpu_over_plant_cpu": (cpu_hil - cpu_plant) / cpu_plant,
        "us_cpu_per_tick_hil": cpu_hil / (seconds * 250) * 1e6,
        "us_per_tick_hil": t_hil / (seconds * 250) * 1e6,
        "lockstep_timeouts": timeouts,
    }
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulation seconds per measurement")
    args = parser.parse_args()
    f = run(args.seconds)
    print(f"simulated {f['sim_s']:g} s per measurement (250 Hz sensors, 1 kHz physics)")
    print(f"  bare mj_step         {f['bare_mj_step_rtf']:8.1f}x real time")
    print(f"  Plant.step + truth   {f['plant_step_rtf']:8.1f}x real time")
    print(f"  HIL lockstep loop    {f['hil_lockstep_rtf']:8.1f}x real time   ({f['us_per_tick_hil']:.0f} us per 4 ms tick, "
          f"{f['lockstep_timeouts']} timeouts)")
    print(f"  loop / bare mj_step  {f['hil_over_mj_step']:8.2f}   loop / Plant.step {f['hil_over_plant_step']:.2f}   "
          f"bridge (wall) / Plant.step {f['bridge_over_plant']:.2f}")
    print(f"  loop CPU {f['us_cpu_per_tick_hil']:.0f} us per tick; bridge CPU / Plant CPU "
          f"{f['bridge_cpu_over_plant_cpu']:.2f} (our process only, without the peer's turnaround)")
    print(f"  targets: >= 40x real time -> {'met' if f['hil_lockstep_rtf'] >= 40 else 'NOT met'}; "
          f"bridge <= 3x physics -> wall {'met' if f['bridge_over_plant'] <= 3 else 'NOT met'}, "
          f"CPU {'met' if f['bridge_cpu_over_plant_cpu'] <= 3 else 'NOT met'}")


if __name__ == "__main__":
    main()
