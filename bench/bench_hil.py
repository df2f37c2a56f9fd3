"""Benchmark: the plant + HIL bridge in lockstep against the echo peer, and where its tick goes.

The targets (bench/RESULTS.md): >= 40x real time at 250 Hz sensors / 1 kHz physics (a 4 ms tick in <= 100 us of
wall time) and the bridge costing at most 3x the bare physics. Printed, all in one run on the same
hover state (``atdm_sitl.bench``; ``atdm-sitl bench`` prints the same rows among the others):

- bare ``mujoco.mj_step`` and ``Plant.step`` + truth, as real-time factors;
- the lockstep loop against the echo peer process, uninterrupted (``hil_echo``), and its wall over
  bare physics, interleaved with it in 0.2 s chunks (``hil_over_mj_step``);
- no bridge: four bare ``mj_step`` + one lockstep round trip per tick (``hil_floor``);
- each stage of a tick on its own (``tick_*``, median us), and what they add up to beside the
  100 us a tick may take at 40x.

    .venv/bin/python bench/bench_hil.py [--seconds 20] [--ticks 5000] [--lockstep-cpu auto]
"""

from __future__ import annotations

import argparse

TICK_BUDGET_US = 100.0  # 4 ms of simulation at 40x real time


def main() -> None:
    import harness as bench  # bench/harness.py, beside this script

    from atdm_sitl.vehicle.loader import load_vehicle

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulation seconds per loop measurement")
    parser.add_argument("--ticks", type=int, default=5000, help="ticks for the per-stage figures")
    parser.add_argument("--lockstep-cpu", default="auto", help="placement, as atdm-sitl run --lockstep-cpu")
    args = parser.parse_args()
    if args.seconds <= 0 or args.ticks < 1:
        parser.error("--seconds must be > 0 and --ticks >= 1")
    cpu = int(args.lockstep_cpu) if args.lockstep_cpu.isdigit() else args.lockstep_cpu

    vehicle = load_vehicle()
    mj, plant, bare_per_sim, _ = bench.physics(vehicle, args.seconds)
    echo, ratio = bench.hil_echo(vehicle, args.seconds, bare_per_sim, cpu)
    floor = bench.lockstep_floor(vehicle, args.seconds, cpu)
    parts = bench.bridge_parts(vehicle, args.ticks)

    def per_tick_us(rtf: float) -> float:
        return 4000.0 / rtf

    print(f"simulated {args.seconds:g} s per loop measurement (250 Hz sensors, 1 kHz physics)")
    for f in (mj, plant, echo, floor):
        print(f"  {f.name:18s} {f.value:7.1f}x real time  {per_tick_us(f.value):6.1f} us per tick   {f.what}")
    print(f"  {ratio.name:18s} {ratio.value:7.2f}x (target <= 3x)   {ratio.what}")
    print("one tick's stages on their own (median wall us per tick):")
    for f in parts:
        print(f"  {f.name:18s} {f.value:7.1f} us   {f.what}")
    stage_us = {f.name: f.value for f in parts}
    bare_us = stage_us.pop("tick_mj_step_x4")  # the floor is this physics plus the round trip
    bridge_us = sum(stage_us.values())
    round_trip_us = per_tick_us(floor.value) - bare_us
    print(
        f"  stages {bridge_us:.1f} us (Plant.step included) + the floor's round trip {round_trip_us:.1f} us = "
        f"{bridge_us + round_trip_us:.1f} us; measured loop {per_tick_us(echo.value):.1f} us; "
        f"budget at 40x {TICK_BUDGET_US:.0f} us"
    )
    print(
        f"  targets: >= 40x real time -> {'met' if echo.met else 'NOT met'}; "
        f"bridge <= 3x physics -> {'met' if ratio.met else 'NOT met'}"
    )


if __name__ == "__main__":
    main()
