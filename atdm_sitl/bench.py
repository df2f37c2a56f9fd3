"""Benchmarks measured side by side in one run (``atdm-sitl bench``): what each layer costs on this machine.

Every measurement uses the real components (the real atdm MuJoCo model, real loopback sockets, the
embedded autopilot as its own process) and returns :class:`Figure` rows, each with the issue's target
where there is one:

==========================  =================================================  ===========================
row                         what                                               target (issue)
==========================  =================================================  ===========================
``mj_step``                 bare ``mujoco.mj_step`` of the atdm model          (the physics floor)
``plant_step``              ``Plant.step`` (rotor lag, tendons, drives) + truth
``hil_echo``                plant + sensors + HIL server in lockstep against   >= 40x real time; bridge
                            an echo peer process                               <= 3x the physics
``sitl_embedded``           ``run_session`` with the embedded autopilot        >= 20x real time
                            (separate process, lockstep), vehicle on the
                            ground, disarmed
``wc1_both_arms``           working condition 1, both arms                     < 2 s wall
``wc1_sweep``               the WC1 sweep                                      < 30 s wall
``can_round_trip``          InnfosDriver CVP request -> reply on the simulated
                            bus (no physics)
``can_devices_step``        the actuator rig's buses + 5 devices per 1 ms      < one mj_step
                            step, idle
``recording_overhead``      plant + FlightRecorder vs plant alone (CPU)
==========================  =================================================  ===========================

``quick=True`` shrinks every duration so the whole run takes seconds (for tests: figures then mean
little). Wall time is used for pacing figures only; nothing here asserts on them.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import socket
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True, slots=True)
class Figure:
    """One measured figure. ``target``/``target_kind``: ``min`` (value must be >= target), ``max``
    (<=), or None. ``ratio`` = value / target (how far from the target, > 1 is above it)."""

    name: str
    what: str
    value: float
    unit: str
    target: float | None = None
    target_kind: str | None = None

    @property
    def met(self) -> bool | None:
        if self.target is None or not math.isfinite(self.value):
            return None
        return self.value >= self.target if self.target_kind == "min" else self.value <= self.target

    @property
    def ratio(self) -> float | None:
        return None if self.target is None else self.value / self.target

    def as_dict(self) -> dict:
        return {**asdict(self), "met": self.met, "ratio": self.ratio}


@dataclass(frozen=True, slots=True)
class BenchReport:
    machine: dict
    figures: tuple[Figure, ...]

    def as_dict(self) -> dict:
        return {"machine": self.machine, "figures": {f.name: f.as_dict() for f in self.figures}}


def machine() -> dict:
    """nproc, the CPU model (/proc/cpuinfo) and the 1-minute load when the run started."""
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return {"nproc": os.cpu_count(), "cpu": model, "load_1min": round(load, 2)}


# ---------------------------------------------------------------------------------------------------

def _echo_peer(port: int, hover: float, ready) -> None:
    """A minimal flight stack in its own process: replies to each HIL_SENSOR at once, exits on EOF."""
    from atdm_sitl.mavlink.codec import MavCodec, mavlink

    codec = MavCodec(1, 1)
    sock = socket.create_connection(("127.0.0.1", port), timeout=5.0)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    ready.set()
    controls = [hover] * 6 + [0.0] * 10
    while True:
        try:
            data = sock.recv(65536)
        except OSError:
            return
        if not data:
            return
        out = b"".join(codec.encode(mavlink.MAVLink_hil_actuator_controls_message(m.time_usec, controls, 129, 1))
                       for m in codec.decode(data) if m.get_type() == "HIL_SENSOR")
        if out:
            sock.sendall(out)


def physics(vehicle, sim_s: float) -> tuple[Figure, Figure, float, float]:
    """Bare mj_step and Plant.step + truth over ``sim_s``; also returns both wall times."""
    import mujoco

    from atdm_sitl.plant.plant import Plant

    steps = max(4, int(sim_s * 1000))
    bare = Plant(vehicle, physics_dt_s=0.001)
    bare.set_rotor_commands(np.full(6, bare.hover_command()))
    m, d = bare.model, bare.data
    t = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(m, d)
    t_bare = time.perf_counter() - t
    plant = Plant(vehicle, physics_dt_s=0.001)
    plant.set_rotor_commands(np.full(6, plant.hover_command()))
    t = time.perf_counter()
    for _ in range(steps // 4):
        plant.step(4)
        plant.truth()
    t_plant = time.perf_counter() - t
    sim = steps * 1e-3
    return (Figure("mj_step", "bare mujoco.mj_step, atdm model", sim / t_bare, "x real time"),
            Figure("plant_step", "Plant.step + truth (rotors, tendons, drives)", sim / t_plant, "x real time"),
            t_bare / sim, t_plant / sim)


def hil_echo(vehicle, sim_s: float, bare_s_per_sim_s: float) -> list[Figure]:
    """Plant + HIL server in lockstep against the echo peer; real-time factor and ratio to bare physics."""
    from atdm_sitl.mavlink.hil_server import HilServer
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.sensors.suite import SensorsConfig, SensorSuite
    from atdm_sitl.sim.arm_channels import ArmChannelMap
    from atdm_sitl.sim.lockstep import LockstepConfig, LockstepLoop

    plant = Plant(vehicle, physics_dt_s=0.001)
    with HilServer(0) as server:
        sensors = SensorSuite(SensorsConfig(), vehicle.environment, np.random.default_rng(0))
        loop = LockstepLoop(plant, sensors, server, ArmChannelMap(vehicle), config=LockstepConfig(connect_timeout_s=20))
        ctx = mp.get_context("spawn")
        ready = ctx.Event()
        peer = ctx.Process(target=_echo_peer, args=(server.port, plant.hover_command(), ready), daemon=True)
        peer.start()
        try:
            loop.run(0.05)  # connect; the free-run phase is paced at real time, not measured
            if not loop.lockstep:
                loop.run(0.5)
            t = time.perf_counter()
            loop.run(sim_s)
            wall = time.perf_counter() - t
        finally:
            server.disconnect()
            peer.join(5.0)
            if peer.is_alive():
                peer.terminate()
    per_sim = wall / sim_s
    return [Figure("hil_echo", "plant + HIL server, lockstep vs echo peer", 1 / per_sim, "x real time", 40.0, "min"),
            Figure("hil_over_mj_step", "HIL loop wall / bare mj_step wall", per_sim / bare_s_per_sim_s, "x",
                   3.0, "max")]


def sitl_embedded(vehicle, sim_s: float, instance: int) -> Figure:
    """The whole SITL (plant process + embedded autopilot process in lockstep), on the ground."""
    from atdm_sitl.sim.runner import RunOptions, run_session

    with tempfile.TemporaryDirectory() as tmp:
        summary = run_session(RunOptions(autopilot="embedded", out_dir=Path(tmp), instance=instance,
                                         duration_s=sim_s), vehicle)
    if summary.ended_by != "duration":
        return Figure("sitl_embedded", f"full SITL, embedded autopilot (ended by {summary.ended_by})",
                      float("nan"), "x real time", 20.0, "min")
    # Exclude the free-run phase (paced at 1x while the autopilot boots): lockstep ticks only.
    lockstep_sim_s = summary.lockstep_ticks * 0.004
    free_s = summary.free_run_ticks * 0.004
    rtf = lockstep_sim_s / max(1e-9, summary.wall_time_s - free_s)
    return Figure("sitl_embedded", "full SITL, embedded autopilot process, lockstep (landed)", rtf,
                  "x real time", 20.0, "min")


def wc1_figures(vehicle, duration_s: float, sweep: bool) -> list[Figure]:
    from atdm_sitl.studies import wc1

    options = wc1.Wc1Options(duration_s=duration_s)
    t = time.perf_counter()
    wc1.run_wc1(vehicle, options)
    out = [Figure("wc1_both_arms", f"WC1, both arms, {duration_s:g} s", time.perf_counter() - t, "s wall",
                  2.0, "max")]
    if sweep:
        t = time.perf_counter()
        wc1.run_sweep(vehicle, options)
        out.append(Figure("wc1_sweep", f"WC1 sweep, {duration_s:g} s each", time.perf_counter() - t, "s wall",
                          30.0, "max"))
    return out


def can_figures(vehicle, n: int, mj_step_us: float) -> list[Figure]:
    from atdm_sitl.can.drivers.innfos import InnfosDriver
    from atdm_sitl.can.innfos_codec import Mode
    from atdm_sitl.can.rig import ActuatorRig
    from atdm_sitl.can.simbus import SimCanBus

    rig = ActuatorRig(vehicle, rng=np.random.default_rng(0))
    medium = rig.network["can0"]
    host = SimCanBus(medium=medium, node_name="bench-host")
    try:
        medium.advance = None  # self-clocked: bus + driver + device, no physics
        drv = InnfosDriver(host)
        drv.configure(1, Mode.POSITION)
        t = time.perf_counter()
        for _ in range(n):
            drv.read_cvp(1)
        round_trip_us = (time.perf_counter() - t) / n * 1e6
    finally:
        host.shutdown()
        rig.close()
    rig = ActuatorRig(vehicle, rng=np.random.default_rng(0))
    try:
        t = time.perf_counter()
        for _ in range(n):
            rig.step()
        step_us = (time.perf_counter() - t) / n * 1e6
    finally:
        rig.close()
    return [Figure("can_round_trip", "INNFOS CVP read round trip (driver + bus + device)", round_trip_us, "us wall"),
            Figure("can_devices_step", "rig step: buses + 5 devices, idle, per 1 ms", step_us, "us wall",
                   mj_step_us, "max")]


def recording_overhead(vehicle, sim_s: float) -> Figure:
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.recording.recorder import FlightRecorder, RecordTarget

    steps = max(20, int(sim_s * 1000))
    plant = Plant(vehicle, fix_uav=True)
    plant.set_rotor_commands(np.full(6, plant.hover_command()))
    cpu = time.process_time()
    plant.step(steps)
    plain = time.process_time() - cpu
    with tempfile.TemporaryDirectory() as tmp:
        plant = Plant(vehicle, fix_uav=True)
        plant.set_rotor_commands(np.full(6, plant.hover_command()))
        cpu = time.process_time()
        rec = FlightRecorder(plant, RecordTarget(path=Path(tmp) / "bench.rrd"))
        for _ in range(steps):
            plant.step()
            rec.sample(plant)
        rec.close()
        recorded = time.process_time() - cpu
    return Figure("recording_overhead", "FlightRecorder CPU over the plant's (open + samples + close)",
                  (recorded / max(plain, 1e-9) - 1) * 100, "% CPU")


def run_all(vehicle, *, quick: bool = False, instance: int = 90, sweep: bool = True) -> BenchReport:
    """Every measurement, one after the other in this process (and its children)."""
    info = machine()
    sim_s = 0.2 if quick else 20.0
    mj, plant, bare_per_sim, _ = physics(vehicle, sim_s)
    figures = [mj, plant]
    figures += hil_echo(vehicle, sim_s, bare_per_sim)
    figures.append(sitl_embedded(vehicle, 1.0 if quick else 30.0, instance))
    figures += wc1_figures(vehicle, 0.5 if quick else 20.0, sweep=sweep)
    figures += can_figures(vehicle, 50 if quick else 5000, bare_per_sim * 1e3)  # us per 1 ms step
    figures.append(recording_overhead(vehicle, sim_s))
    return BenchReport(info, tuple(figures))
