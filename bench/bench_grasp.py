#!/usr/bin/env python3
"""One aerial-grasp flight timed end to end: simulation seconds per wall second, and where the wall
time goes (``atdm-sitl bench`` rows ``grasp_*``).

The session is ``atdm-sitl run --scenario grasp --can --autopilot embedded --speed max`` in its own
process (its embedded autopilot a child of it); the mission (``missions.aerial_grasp.run``: MAVSDK for
the flight, python-can socketcand and dynamixel-sdk for the arm) flies from this process, as
``tools/aerial_grasp.py`` would from another. The flight is timed from the moment the session
publishes ``buses.json`` (the flight stack has engaged lockstep, simulation time ~0) until the
mission returns and the session is stopped; its ``summary.json`` gives the simulation time.

Where the wall time goes: the CPU seconds each of the three processes used during the flight, per
wall second (1.0 = one core kept busy); on 2 cores what is left of 2.0 is idle (the lockstep hand-off,
waits on sockets) or other jobs of the machine.

    .venv/bin/python bench/bench_grasp.py [--instance 88] [--seed 0]

measures the ``atdm_sitl`` that this interpreter imports (``PYTHONPATH=OTHER_CHECKOUT`` measures
another checkout with this script); the session runs with the same interpreter and environment.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

#: Target: the grasp flight at least this many times real time (the hover runs ~40x against an echo
#: peer, ~25x as the full SITL; the arm's buses and the mission's script should cost little more).
TARGET_X_REAL_TIME = 25.0
#: Wall seconds for the session to boot its autopilot and engage lockstep (buses.json).
BOOT_TIMEOUT_S = 120.0


@dataclass(frozen=True, slots=True)
class GraspTiming:
    """One flight: the simulation and wall time it took, the CPU seconds of each process meanwhile,
    and the mission's outcome (its one-line result, or why it failed)."""

    sim_s: float
    wall_s: float
    simulator_cpu_s: float
    autopilot_cpu_s: float
    mission_cpu_s: float
    outcome: str
    ok: bool

    @property
    def x_real_time(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("nan")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc; 0 if it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _descendants(pid: int) -> list[int]:
    """Every live descendant of ``pid`` (its flight stack, and whatever that started)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _own_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _outcome(result) -> str:
    return (
        f"pick surface {result.pick_surface_offset_m * 100:+.1f} cm, place surface "
        f"{result.place_surface_offset_m * 100:+.1f} cm, grip {result.grip_opening:.3f} "
        f"(expected {result.expected_grip_opening:.3f}), landed {result.landed_distance_from_home_m:.2f} m from home"
    )


def fly_grasp(instance: int, out_dir: Path, *, seed: int = 0, timeout_s: float = 90.0) -> GraspTiming:
    """Start the session, fly the grasp mission against it, stop the session; the timing of the flight.
    A failed mission is timed too (its ``outcome`` says why, ``ok`` is False)."""
    from atdm_sitl.missions.aerial_grasp import run as fly
    from atdm_sitl.missions.common import mavsdk_log_to, url_for_instance
    from atdm_sitl.scenarios.scenario import load_scenario

    out_dir = Path(out_dir)
    cmd = [sys.executable, "-c", "from atdm_sitl.cli import main; main()", "run", "--scenario", "grasp", "--can"]
    cmd += ["--autopilot", "embedded", "--speed", "max", "--instance", str(instance), "--seed", str(seed)]
    cmd += ["--duration", "1800", "--out", str(out_dir)]
    with open(out_dir.parent / f"{out_dir.name}.console.log", "wb") as console:
        proc = subprocess.Popen(cmd, stdout=console, stderr=subprocess.STDOUT)
    try:
        buses = out_dir / "buses.json"
        deadline = time.monotonic() + BOOT_TIMEOUT_S
        while not buses.exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the grasp session published no buses.json (see {out_dir / 'run.log'})")
            time.sleep(0.02)
        wall0, mine0 = time.monotonic(), _own_cpu_s()
        sim0 = _cpu_s(proc.pid)
        flight_stack = _descendants(proc.pid)
        stack0 = sum(_cpu_s(p) for p in flight_stack)
        try:
            # MAVSDK's console chatter beside the session's logs, not on the benchmark's output.
            with mavsdk_log_to(out_dir / "mavsdk.log"):
                result = fly(load_scenario("grasp"), buses, url_for_instance(instance), timeout_s=timeout_s)
            outcome, ok = _outcome(result), True
        except Exception as exc:  # a failed flight is a figure too: timed, with its reason
            outcome, ok = f"mission failed: {' '.join(str(exc).split()) or type(exc).__name__}", False
        mine = _own_cpu_s() - mine0
        sim_cpu = _cpu_s(proc.pid) - sim0
        stack_cpu = sum(_cpu_s(p) for p in flight_stack) - stack0
        wall = time.monotonic() - wall0
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    summary = json.loads((out_dir / "summary.json").read_text(encoding="utf-8"))
    return GraspTiming(float(summary["sim_time_s"]), wall, sim_cpu, stack_cpu, mine, outcome, ok)


def describe(t: GraspTiming) -> str:
    """Where the wall time went, in words: cores busy per wall second by process, and each process's
    CPU per simulated second (which a loaded machine changes far less than the wall figures)."""
    parts = {"simulator": t.simulator_cpu_s, "autopilot": t.autopilot_cpu_s, "mission script + MAVSDK": t.mission_cpu_s}
    busy = ", ".join(f"{k} {v / t.wall_s:.2f}" for k, v in parts.items())
    per_sim = ", ".join(f"{k} {v / t.sim_s * 1e3:.0f}" for k, v in parts.items())
    return (
        f"{t.sim_s:.0f} s simulated in {t.wall_s:.1f} s wall; cores busy: {busy}; CPU ms per simulated s: "
        f"{per_sim}; {t.outcome}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instance", type=int, default=88, help="session instance (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="the session's seed (default %(default)s)")
    ap.add_argument("--out", type=Path, default=None, help="keep the session's directory here")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp) / "grasp"
        out.mkdir(parents=True, exist_ok=True)
        t = fly_grasp(args.instance, out, seed=args.seed)
    print(f"grasp_session: {t.x_real_time:.1f}x real time (target >= {TARGET_X_REAL_TIME:g}x)")
    print(describe(t))
    return 0 if t.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
