"""Benchmark: what ``Plant.step`` costs per physics step beside bare ``mujoco.mj_step`` of the same model.

    .venv/bin/python bench/plant_step.py [--steps 2000] [--repeats 3] [--chunk 4]
                                         [--baseline DIR] [--compile]

Prints figures and ratios, no pass/fail. The targets (bench/RESULTS.md) want plant + HIL server >= 40x real time
at 1 kHz physics and at most 3x bare mj_step, so the plant's own cost per physics step must be a small
fraction of a hover mj_step (~9 us on this kind of machine).

Scenes, per variant (atdm, serial):

- ``hover``: the UAV placed at 50 m with gravity off (open loop it would tilt and fall within a few
  seconds), rotors at the hover command, arm stowed and held by its drives; warmed up 300 steps so the
  rotors have spun up. No contacts: the flight case of the HIL benchmark.
- ``ground``: resting on the landing gear, rotors off (four foot contacts every step).

Each measurement starts both loops from the same state: bare ``mj_step`` on a copy of the plant's
MjData (controls and applied forces held as the plant last set them), then ``Plant.step(chunk)`` on
the plant itself (``chunk`` = physics steps per call; 4 = one 250 Hz HIL tick). Process CPU time,
so that time spent descheduled on a shared machine is not counted; still, only ratios taken within
one run mean much. Every measurement runs in a fresh process; with ``--baseline DIR`` (a directory
holding another ``atdm_sitl`` package, e.g. ``git archive <rev> atdm_sitl | tar -x -C DIR``) the same
measurement of that code runs interleaved with ours, repeat by repeat. Figures are medians over the
processes; ``extra`` (Plant.step minus mj_step) and ``ratio`` are taken within each process first.

``--compile`` also times a process's import + construction + first steps of both variants with an
empty numba cache (the first compile) and again with the cache filled (every later process).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = [(v, s) for v in ("atdm", "serial") for s in ("hover", "ground")]


def measure_once(variant: str, scene_name: str, steps: int, chunk: int) -> dict[str, float]:
    """Per-physics-step CPU time (us) of bare mj_step and of Plant.step(chunk) from the same state."""
    import copy

    import mujoco
    import numpy as np

    from atdm_sitl.plant.mjcf import SceneOptions
    from atdm_sitl.plant.plant import Plant
    from atdm_sitl.vehicle.loader import load_vehicle

    start = (0.0, 0.0, 50.0) if scene_name == "hover" else None
    plant = Plant(load_vehicle(), variant, scene=SceneOptions(variant=variant, start_position_nwu_m=start))  # type: ignore[arg-type]
    m = plant.model
    if scene_name == "hover":
        m.opt.gravity[:] = 0.0  # the flight without a controller: nothing to tip it over or bring it down
    plant.set_rotor_commands(np.full(6, plant.hover_command() if scene_name == "hover" else 0.0))
    plant.step(300)
    plant.state_changed()  # collision detection back on: "bare" is MuJoCo's default mj_step
    d = copy.copy(plant.data)
    calls = steps // chunk
    t = time.process_time()
    for _ in range(calls * chunk):
        mujoco.mj_step(m, d)
    bare = time.process_time() - t
    t = time.process_time()
    for _ in range(calls):
        plant.step(chunk)
    stepped = time.process_time() - t
    if scene_name == "hover" and (plant.data.ncon or d.ncon):
        raise RuntimeError("the hover scene touched something: the figures would include contacts")
    n = calls * chunk
    return {"mj_step_us": bare / n * 1e6, "plant_step_us": stepped / n * 1e6}


def _child(src: str | None, variant: str, scene_name: str, steps: int, chunk: int) -> dict[str, float]:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run(
        [sys.executable, __file__, "--child", variant, scene_name, str(steps), str(chunk)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


_STARTUP = """
import time
t = time.perf_counter()
import numpy as np
from atdm_sitl.plant.plant import Plant
from atdm_sitl.vehicle.loader import load_vehicle
v = load_vehicle()
for variant in ("atdm", "serial"):
    p = Plant(v, variant)
    p.set_rotor_commands(np.full(6, 0.5))
    p.step(4)
    p.step_with_joint_torques(np.zeros(4), 4)
    p.tendon_state()
print(time.perf_counter() - t)
"""


def startup_s(cache_dir: str, src: str | None = None) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    if src is not None:
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    # cwd outside the checkout: `python -c` puts the working directory first on sys.path
    out = subprocess.run(
        [sys.executable, "-c", _STARTUP],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
        cwd=cache_dir,
    )
    return float(out.stdout.strip().splitlines()[-1])


def run(
    steps: int = 2000, repeats: int = 3, chunk: int = 4, baseline: str | None = None, compile_times: bool = False
) -> dict:
    versions: dict[str, str | None] = {"now": None}
    if baseline is not None:
        versions = {"before": str(Path(baseline).resolve()), "now": None}
    got: dict[tuple[str, str, str], list[dict[str, float]]] = {}
    for _ in range(repeats):
        for case in CASES:
            for name, src in versions.items():
                got.setdefault((*case, name), []).append(_child(src, *case, steps, chunk))
    print(
        f"per physics step (us CPU), median of {repeats} fresh processes x {steps} steps, Plant.step({chunk}) per call"
    )
    head = f"{'variant':7s} {'scene':6s} {'mj_step':>8s}"
    for name in versions:
        head += f" {'plant ' + name:>12s} {'extra':>7s} {'ratio':>6s}"
    if baseline is not None:
        head += f" {'extra now/before':>17s}"
    print(head)
    table = {}
    for case in CASES:
        # extra and ratio per process (bare and plant measured side by side in it), then medians
        bare = statistics.median(r["mj_step_us"] for name in versions for r in got[(*case, name)])
        row = f"{case[0]:7s} {case[1]:6s} {bare:8.2f}"
        entry: dict = {"mj_step_us": bare}
        for name in versions:
            rs = got[(*case, name)]
            p = statistics.median(r["plant_step_us"] for r in rs)
            extra = statistics.median(r["plant_step_us"] - r["mj_step_us"] for r in rs)
            ratio = statistics.median(r["plant_step_us"] / r["mj_step_us"] for r in rs)
            entry[name] = {"plant_step_us": p, "extra_us": extra, "ratio": ratio}
            row += f" {p:12.2f} {extra:7.2f} {ratio:5.2f}x"
        if baseline is not None:
            row += f" {entry['now']['extra_us'] / entry['before']['extra_us']:16.2f}x"
        table[f"{case[0]}/{case[1]}"] = entry
        print(row)
    if compile_times:
        with tempfile.TemporaryDirectory() as cache:
            cold = startup_s(cache)
            warm, before = [], []
            for _ in range(3):
                warm.append(startup_s(cache))
                if baseline is not None:
                    before.append(startup_s(cache, versions["before"]))
        line = (
            f"start-up (import + both variants built + first steps), wall: empty numba cache {cold:.2f} s, "
            f"cache filled {statistics.median(warm):.2f} s"
        )
        if before:
            line += f", before {statistics.median(before):.2f} s"
        print(line + " (medians of 3)")
        table["startup_s"] = {
            "cold": cold,
            "cached": statistics.median(warm),
            "before": statistics.median(before) if before else None,
        }
    return table


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        variant, scene_name, steps, chunk = sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
        print(json.dumps(measure_once(variant, scene_name, steps, chunk)))
        return
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=4, help="physics steps per Plant.step call (4 = one HIL tick)")
    ap.add_argument("--baseline", metavar="DIR", help="directory holding another atdm_sitl to measure alongside")
    ap.add_argument("--compile", action="store_true", help="also time start-up with an empty and a filled numba cache")
    ap.add_argument("--json", action="store_true", help="print the table as JSON at the end")
    a = ap.parse_args()
    table = run(a.steps, a.repeats, a.chunk, a.baseline, a.compile)
    if a.json:
        print(json.dumps(table))


if __name__ == "__main__":
    main()
