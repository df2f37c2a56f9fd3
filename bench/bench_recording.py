"""Recording overhead: what FlightRecorder costs, per sample and relative to plant stepping.

    .venv/bin/python bench/bench_recording.py [--sim-seconds 20] [--rate-hz 50] [--repeats 3]

Prints figures (no pass/fail). Each configuration runs ``--repeats`` times and the best run is kept
(the machine is shared; the minimum is the least disturbed). Process CPU time is reported besides
wall time because Rerun encodes and writes in its own threads: that CPU is part of the cost on a
2-core machine even when the loop's thread does not wait for it.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun  # noqa: F401 - imported up front so "recorder open" measures the recorder, not the import

from atdm_sitl.plant.plant import Plant
from atdm_sitl.recording.recorder import FlightRecorder, RecorderOptions, RecordTarget
from atdm_sitl.recording.run import sine_sweep
from atdm_sitl.vehicle.loader import load_vehicle

CONTROL_EVERY = 20  # arm targets at 50 Hz, as the CAN drivers' position loop would update them


def run_plain(plant: Plant, n_steps: int) -> tuple[float, float]:
    motion = sine_sweep()
    plant.reset()
    w, c = time.perf_counter(), time.process_time()
    for k in range(n_steps):
        if k % CONTROL_EVERY == 0:
            plant.set_arm_targets(motion(plant.time_s))
        plant.step()
    return time.perf_counter() - w, time.process_time() - c


def run_recorded(plant: Plant, n_steps: int, options: RecorderOptions, path: Path) -> dict[str, float]:
    motion = sine_sweep()
    plant.reset()
    t = time.perf_counter()
    rec = FlightRecorder(plant, RecordTarget(path=path), options)
    open_s = time.perf_counter() - t
    # Time the batched writes separately (an instance attribute shadowing the method; bench only).
    flush = [0.0, 0]
    inner = rec._flush_all

    def timed_flush(*a):
        t0 = time.perf_counter()
        inner(*a)
        flush[0] += time.perf_counter() - t0
        flush[1] += 1

    rec._flush_all = timed_flush
    due = not_due = 0
    t_due = t_not_due = 0.0
    w, c = time.perf_counter(), time.process_time()
    for k in range(n_steps):
        if k % CONTROL_EVERY == 0:
            angles = motion(plant.time_s)
            plant.set_arm_targets(angles)
            rec.log_arm_targets(plant.time_us, angles)
        plant.step()
        t0 = time.perf_counter()
        took = rec.sample(plant)
        dt = time.perf_counter() - t0
        if took:
            due, t_due = due + 1, t_due + dt
        else:
            not_due, t_not_due = not_due + 1, t_not_due + dt
    t0 = time.perf_counter()
    rec.close()
    close_s = time.perf_counter() - t0
    return dict(
        wall=time.perf_counter() - w,
        cpu=time.process_time() - c,
        open=open_s,
        close=close_s,
        due=due,
        per_sample=t_due / due,
        flush_per_sample=flush[0] / due,
        flushes=flush[1],
        flush_each=flush[0] / max(flush[1], 1),
        not_due=t_not_due / max(not_due, 1),
        size=path.stat().st_size,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-seconds", type=float, default=20.0)
    ap.add_argument("--rate-hz", type=float, default=50.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    plant = Plant(load_vehicle(), fix_uav=True)
    plant.set_rotor_commands(np.full(6, plant.hover_command()))
    n_steps = round(args.sim_seconds / plant.physics_dt_s)
    options = RecorderOptions(sample_rate_hz=args.rate_hz)
    plain = min((run_plain(plant, n_steps) for _ in range(args.repeats)), key=lambda r: r[1])
    with tempfile.TemporaryDirectory() as tmp:
        rec = min(
            (run_recorded(plant, n_steps, options, Path(tmp) / f"bench{i}.rrd") for i in range(args.repeats)),
            key=lambda r: r["cpu"],
        )
    sim = args.sim_seconds
    print(
        f"{sim:g} sim s, physics dt {plant.physics_dt_s * 1e3:g} ms, samples at {args.rate_hz:g} Hz, "
        f"best of {args.repeats}"
    )
    wall_pct, cpu_pct = (rec["wall"] / plain[0] - 1) * 100, (rec["cpu"] / plain[1] - 1) * 100
    print(
        f"plant alone:        wall {plain[0]:6.2f} s  cpu {plain[1]:6.2f} s   ({plain[0] / n_steps * 1e6:.1f} us/step)"
    )
    print(f"plant + recorder:   wall {rec['wall']:6.2f} s  cpu {rec['cpu']:6.2f} s   (incl. close)")
    print(
        f"recording overhead: wall {wall_pct:+6.1f} %   cpu {cpu_pct:+6.1f} %"
        f"   ({(rec['cpu'] - plain[1]) / sim * 1e3:.1f} ms CPU per sim s)"
    )
    print(f"due sample:         {rec['per_sample'] * 1e6:7.1f} us in the loop's thread ({rec['due']} samples)")
    print(
        f"  batched writes:   {rec['flush_per_sample'] * 1e6:7.1f} us per sample "
        f"({rec['flushes']} flushes, {rec['flush_each'] * 1e3:.2f} ms each)"
    )
    print(
        f"  plant readouts:   {(rec['per_sample'] - rec['flush_per_sample']) * 1e6:7.1f} us per sample "
        "(truth, mount wrench, rotors, arm, tendons, shafts, body poses)"
    )
    print(f"sample() not due:   {rec['not_due'] * 1e6:7.3f} us")
    print(f"recorder open:      {rec['open'] * 1e3:7.1f} ms (static scene + blueprint)")
    print(f"close:              {rec['close'] * 1e3:7.1f} ms (drain + footer)")
    print(f"file:               {rec['size'] / 1024:7.1f} KiB ({rec['size'] / 1024 / sim:.1f} KiB per sim s)")


if __name__ == "__main__":
    main()
