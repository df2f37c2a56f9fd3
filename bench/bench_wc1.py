"""Benchmark: working condition 1 (both arms, 20 s of motion at 1 kHz) and the whole sweep.

    .venv/bin/python bench/bench_wc1.py [--duration 20] [--repeats 3] [--no-sweep] [--profile]

Prints figures and ratios, no pass/fail. Targets (bench/RESULTS.md): both arms under 2 s wall on one core, the
whole sweep (16 cases, 12 distinct arm runs) under 30 s. Each figure is the best of ``--repeats``
(the machine is shared; the least disturbed run is the minimum); process CPU time is printed beside
wall time. The split shows where the time goes:

- bare ``mujoco.mj_step`` of the plant's model (the physics floor),
- ``Plant.step`` (+ rotor lag, drives, tendon transmission),
- the study loop (+ recording every sample),
- the analytic models (+ everything after the loop).

Note that each simulated run also covers the 1.5 s smooth start (rest + lead-in) before the
metrics window.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import mujoco
import numpy as np


def _best(fn, repeats: int) -> tuple[float, float, object]:
    best_wall, best_cpu, out = float("inf"), float("inf"), None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu, out


def run(duration_s: float = 20.0, repeats: int = 3, sweep: bool = True, profile: bool = False) -> dict:
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.studies import motions, wc1
    from atdm_sitl.vehicle.loader import load_vehicle

    vehicle = load_vehicle()
    options = wc1.Wc1Options(duration_s=duration_s)
    motion = motions.working_condition_1()
    steps = round((duration_s - motion.start_time_s) / options.physics_dt_s)
    print(
        f"working condition 1: {duration_s:g} s of motion + {-motion.start_time_s:g} s smooth start "
        f"= {steps} steps per arm at {1 / options.physics_dt_s:g} Hz; best of {repeats}"
    )
    figures = {}
    for variant in ("atdm", "serial"):
        plant = Plant(vehicle, variant, fix_uav=True)
        m, d = plant.model, plant.data
        n = min(steps, 5000)

        def bare():
            for _ in range(n):
                mujoco.mj_step(m, d)

        def stepped():
            plant.step(n)

        plant.reset(np.zeros(4))
        t_bare = _best(bare, repeats)[0] / n
        plant.reset(np.zeros(4))
        t_step = _best(stepped, repeats)[0] / n
        wall, cpu, _ = _best(lambda: wc1.simulate_arm(vehicle, variant, motion, options), repeats)
        figures[variant] = wall
        print(
            f"  {variant:6s}: mj_step {t_bare * 1e6:6.1f} us, Plant.step {t_step * 1e6:6.1f} us, "
            f"study {wall / steps * 1e6:6.1f} us/step -> run {wall:5.2f} s wall ({cpu:5.2f} s CPU), "
            f"{steps * options.physics_dt_s / wall:5.1f}x real time; physics is {t_bare * steps / wall:4.0%} of it"
        )

    wall, cpu, result = _best(lambda: wc1.run_wc1(vehicle, options), repeats)
    print(f"both arms (run_wc1, models and metrics included): {wall:.2f} s wall, {cpu:.2f} s CPU (target < 2 s)")
    print(
        f"  ATDM/serial: |F| MAV {result.force_ratio.mav:.4f} RMSV {result.force_ratio.rmsv:.4f}; "
        f"|tau| MAV {result.torque_ratio.mav:.4f} RMSV {result.torque_ratio.rmsv:.4f}"
    )
    print(
        f"  model vs sensor (rel. RMS): atdm F {result.atdm.model_force_error:.2e} tau "
        f"{result.atdm.model_torque_error:.2e}; serial F {result.serial.model_force_error:.2e} tau "
        f"{result.serial.model_torque_error:.2e}"
    )
    figures["both"] = wall
    if profile:
        prof = cProfile.Profile()
        prof.enable()
        wc1.simulate_arm(vehicle, "atdm", motion, options)
        prof.disable()
        print("\nprofile of one atdm run (tottime, top 12):")
        pstats.Stats(prof).sort_stats("tottime").print_stats(12)
    if sweep:
        wall, cpu, res = _best(lambda: wc1.run_sweep(vehicle, options), 1)
        ratios = [r.torque_ratio.rmsv for r in res.rows]
        print(
            f"sweep: {len(res.rows)} cases in {wall:.2f} s wall, {cpu:.2f} s CPU (target < 30 s); "
            f"|tau| RMSV ratio from {min(ratios):.3f} to {max(ratios):.3f}"
        )
        figures["sweep"] = wall
    return figures


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of motion per arm (default 20)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per figure; the best is kept (default 3)")
    ap.add_argument("--no-sweep", action="store_true", help="skip the sweep")
    ap.add_argument("--profile", action="store_true", help="print a cProfile of one atdm run")
    a = ap.parse_args()
    run(a.duration, a.repeats, not a.no_sweep, a.profile)


if __name__ == "__main__":
    main()
