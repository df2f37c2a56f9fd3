"""CAN layer benchmark: host round trip over the in-process bus, and device+bus cost per physics step.

    .venv/bin/python bench/bench_can.py

Prints wall-clock figures (this machine) next to the simulation-time figures they stand for.
"""

from __future__ import annotations

import math
import time

import numpy as np

from atdm_sitl.can.drivers.innfos import InnfosDriver
from atdm_sitl.can.innfos_commands import Mode
from atdm_sitl.can.rig import ActuatorRig
from atdm_sitl.can.simbus import SimCanBus
from atdm_sitl.vehicle.loader import load_vehicle


def best_of(fn, repeats: int = 3, timer: bool = True) -> float:
    """Least of ``repeats`` runs (this machine is shared: the minimum is the least disturbed figure).
    ``timer``: time ``fn()`` here; else ``fn()`` returns its own seconds."""
    best = math.inf
    for _ in range(repeats):
        if timer:
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        else:
            best = min(best, fn())
    return best


def run() -> dict:
    vehicle = load_vehicle()
    out = {}
    # 1. Host driver round trip (CVP request -> reply) over the in-process simulated bus.
    rig = ActuatorRig(vehicle, rng=np.random.default_rng(0))
    m = rig.network["can0"]
    host = SimCanBus(medium=m, node_name="bench-host")
    m.advance = None  # self-clocked: time the bus + driver + device, no physics
    drv = InnfosDriver(host)
    drv.configure(1, Mode.POSITION)
    n = 5000
    t0 = time.perf_counter()
    s0 = m.now_ns
    for _ in range(n):
        drv.read_cvp(1)
    wall = (time.perf_counter() - t0) / n
    out["round_trip_wall_us"] = wall * 1e6
    out["round_trip_sim_us"] = (m.now_ns - s0) / n / 1e3
    host.shutdown()
    rig.close()

    # 2. Device + bus cost per physics step, all five devices attached, 1 kHz INNFOS traffic on both buses.
    rig = ActuatorRig(vehicle, rng=np.random.default_rng(0))
    hosts = {ch: SimCanBus(medium=med, node_name="bench-host") for ch, med in rig.network.media.items()}
    drivers = {ch: InnfosDriver(h) for ch, h in hosts.items()}
    for a in vehicle.actuators:
        if a.kind == "qdd_ne30_36":
            drivers[a.bus].configure(a.device_id)
    ids = {ch: [d.device_id for d in devs] for ch, devs in rig.layout.can.items()}
    steps = 3000
    pending = {}
    in_rig = 0.0
    t0 = time.perf_counter()
    for k in range(steps):
        for ch, drv in drivers.items():
            pend = drv.cycle_begin({i: 0.0 for i in ids[ch]})
            pending[ch] = pend
        t1 = time.perf_counter()
        rig.step()  # the replies arrive inside the step: cycle_finish does not wait
        in_rig += time.perf_counter() - t1
        for ch, drv in drivers.items():
            drv.cycle_finish(pending[ch])
    per_step = (time.perf_counter() - t0) / steps
    out["step_with_traffic_us"] = per_step * 1e6
    out["rig_step_with_traffic_us"] = in_rig / steps * 1e6
    out["frames_per_step"] = sum(m.stats().frames for m in rig.network.media.values()) / steps
    t0 = time.perf_counter()
    for _ in range(steps):
        rig.step()
    out["step_idle_us"] = (time.perf_counter() - t0) / steps * 1e6
    for h in hosts.values():
        h.shutdown()
    rig.close()

    # 3. Bare mj_step of the REAL atdm model (what the devices + bus must cost less than).
    import mujoco

    from atdm_sitl.can.plant_drive import CanArmDrive
    from atdm_sitl.plant.plant import Plant

    plant = Plant(vehicle, "atdm")
    n = 5000
    out["mj_step_atdm_us"] = best_of(lambda: [mujoco.mj_step(plant.model, plant.data) for _ in range(n)]) / n * 1e6

    # 4. The same inside the MuJoCo plant: the CanArmDrive's call per physics step (buses + devices),
    #    drives powered and holding, idle bus and 1 kHz CVP cycles on both CAN buses.
    plant = Plant(vehicle, "atdm", fix_uav=True)
    rig = ActuatorRig(vehicle, rng=np.random.default_rng(0))
    drive = CanArmDrive(plant, rig)
    hosts = {ch: SimCanBus(medium=med, node_name="bench-host") for ch, med in rig.network.media.items()}
    drivers = {ch: InnfosDriver(h) for ch, h in hosts.items()}
    for a in vehicle.actuators:
        if a.kind == "qdd_ne30_36":
            drivers[a.bus].configure(a.device_id)
    inside = {"s": 0.0}
    call = drive.output_torques_n_m

    def timed(dt_s, angles, rates):
        t1 = time.perf_counter()
        tau = call(dt_s, angles, rates)
        inside["s"] += time.perf_counter() - t1
        return tau

    drive.output_torques_n_m = timed
    steps = 2000

    def idle():
        inside["s"] = 0.0
        plant.step(steps)
        return inside["s"]

    out["plant_drive_idle_us"] = best_of(idle, timer=False) / steps * 1e6
    states = {ch: drv.read_cvps(ids[ch]) for ch, drv in drivers.items()}
    t_plant = best_of(lambda: plant.step(steps)) / steps * 1e6
    out["plant_step_can_idle_us"] = t_plant

    def traffic():
        inside["s"] = 0.0
        for _ in range(steps):
            pend = {ch: drv.cycle_begin({i: states[ch][i].position_r for i in ids[ch]}) for ch, drv in drivers.items()}
            plant.step()
            for ch, drv in drivers.items():
                drv.cycle_finish(pend[ch])
        return inside["s"]

    out["plant_drive_traffic_us"] = best_of(traffic, timer=False) / steps * 1e6
    for h in hosts.values():
        h.shutdown()
    drive.close()
    rig.close()
    return out


if __name__ == "__main__":
    r = run()
    print(
        f"host round trip (CVP read) : {r['round_trip_wall_us']:8.1f} us wall, {r['round_trip_sim_us']:.1f} us of bus time"
    )
    print(f"rig step, 5 devices, idle  : {r['step_idle_us']:8.1f} us wall per 1 ms physics step")
    print(
        f"rig step + 1 kHz CAN cycles: {r['step_with_traffic_us']:8.1f} us wall per step (host drivers included), "
        f"{r['rig_step_with_traffic_us']:.1f} us of it in the rig (devices + buses, "
        f"{r['frames_per_step']:.1f} frames per step)"
    )
    mj = r["mj_step_atdm_us"]
    print(
        f"bare mj_step (atdm model)  : {mj:8.1f} us  -> rig / mj_step = "
        f"{r['step_idle_us'] / mj:.2f}x idle, {r['rig_step_with_traffic_us'] / mj:.2f}x with traffic "
        f"({r['step_with_traffic_us'] / mj:.2f}x with the host drivers)"
    )
    print(
        f"MuJoCo plant + CanArmDrive : {r['plant_step_can_idle_us']:8.1f} us per plant.step (idle bus); in the drive "
        f"(buses + 5 devices): {r['plant_drive_idle_us']:.1f} us idle = {r['plant_drive_idle_us'] / mj:.2f}x mj_step, "
        f"{r['plant_drive_traffic_us']:.1f} us with 1 kHz cycles on both buses = "
        f"{r['plant_drive_traffic_us'] / mj:.2f}x mj_step"
    )
