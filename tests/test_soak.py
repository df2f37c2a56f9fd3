"""Soak (on demand): a long hover with the arm moving, at full speed, memory must not grow.

    ATDM_SOAK_S=3600 .venv/bin/python -m pytest -q -s tests/test_soak.py

Full SITL as a user runs it: a ``Session`` with the embedded autopilot (its own process, lockstep),
a raw-MAVLink ground station arms it and takes off, then the arm sweeps its joints (plant side, every
tick) while the vehicle holds. RSS (VmRSS from /proc) of this process (plant, sensors, HIL server) and
of the autopilot process is sampled every 10 sim seconds; after a warm-up (the first 20 % of the run,
at least 60 s) neither may grow by 10 % or more. Skipped unless ``ATDM_SOAK_S`` (sim seconds) is set.
"""

from __future__ import annotations

import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from support.observers import Hooks
from test_fuzz import RawGcs

from atdm_sitl.mavlink.codec import mavlink
from atdm_sitl.sim.lockstep import LockstepConfig
from atdm_sitl.sim.options import RunOptions
from atdm_sitl.sim.session import Session

SOAK_S = float(os.environ.get("ATDM_SOAK_S", "0"))
pytestmark = pytest.mark.skipif(SOAK_S <= 0, reason="set ATDM_SOAK_S=<sim seconds> to soak")


def rss_kib(pid: int | str = "self") -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for {pid}")


def child_pids() -> list[int]:
    me, out = os.getpid(), []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if int((d / "stat").read_text().rsplit(")", 1)[1].split()[1]) == me:
                    out.append(int(d.name))
            except (OSError, IndexError, ValueError):
                continue
    return out


def growth(samples: list[int], warm: int) -> float:
    """Relative growth of the last tenth of the samples (max) over the first ones after warm-up (median)."""
    base = float(np.median(samples[warm : warm + max(3, len(samples) // 10)]))
    tail = max(samples[-max(3, len(samples) // 10) :])
    return tail / base - 1.0


def test_soak_hover_with_arm_motion_rss_flat(vehicle, tmp_path):
    instance = 88
    sysid = instance + 1
    gcs = RawGcs(instance)
    state: dict = {"airborne": False}
    ours: list[int] = []
    theirs: list[int] = []
    next_sample_us = [0]
    t_air = [None]

    def fly() -> None:
        try:
            deadline = time.monotonic() + 150
            while not gcs.prearm_ok and time.monotonic() < deadline:
                gcs.pump(0.5)
            gcs.command(sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert gcs.wait_ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 5).result == mavlink.MAV_RESULT_ACCEPTED
            gcs.command(sysid, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, *[float("nan")] * 4)
            assert gcs.wait_ack(mavlink.MAV_CMD_NAV_TAKEOFF, 5).result == mavlink.MAV_RESULT_ACCEPTED
            while not gcs.relative_alt_m > 2.0:
                gcs.pump(0.2)
            state["airborne"] = True
            while not state.get("done"):
                gcs.pump(0.5)  # keep reading: the autopilot must not block on us
        except BaseException as exc:
            state["error"] = exc
            state["done"] = True

    def on_tick(plant) -> None:
        t = plant.time_us
        if state["airborne"]:
            if t_air[0] is None:
                t_air[0] = t
            s = (t - t_air[0]) * 1e-6
            # A slow sweep of every joint (0.3 rad, 6-9 s periods) and the gripper.
            angles = 0.3 * np.sin(2 * math.pi * s / np.array([6.0, 7.0, 8.0, 9.0]))
            plant.set_arm_targets(angles, 0.5 + 0.5 * math.sin(2 * math.pi * s / 10.0))
            if s >= SOAK_S:
                state["done"] = True
        if t >= next_sample_us[0]:
            next_sample_us[0] = t + 10_000_000
            if state["airborne"]:
                ours.append(rss_kib())
                kids = child_pids()
                theirs.append(sum(rss_kib(p) for p in kids) if kids else 0)

    flyer = threading.Thread(target=fly, daemon=True)
    flyer.start()
    t0 = time.monotonic()
    try:
        options = RunOptions(
            autopilot="embedded",
            out_dir=tmp_path / "run",
            instance=instance,
            duration_s=SOAK_S + 600,
            lockstep=LockstepConfig(connect_timeout_s=60),
        )
        with Session(options, vehicle, observers=[Hooks(on_tick, lambda: state.get("done", False))]) as session:
            summary = session.run()
    finally:
        state["done"] = True
        flyer.join(10)
        gcs.close()
    wall = time.monotonic() - t0
    assert "error" not in state, state["error"]
    assert summary.ended_by == "done", summary.ended_by
    warm = max(6, len(ours) // 5)
    assert len(ours) > warm + 3, f"only {len(ours)} samples"
    g_ours, g_theirs = growth(ours, warm), growth(theirs, warm)
    print(
        f"\nsoak: {SOAK_S:g} sim s airborne in {wall:.0f} s wall ({summary.real_time_factor:.1f}x), "
        f"altitude at end {gcs.relative_alt_m:.2f} m; RSS plant {ours[0]} (airborne), {ours[warm]} (after "
        f"warm-up) -> {ours[-1]} KiB ({g_ours:+.1%}), autopilot {theirs[0]}, {theirs[warm]} -> {theirs[-1]} KiB "
        f"({g_theirs:+.1%}); "
        f"{summary.lockstep_timeouts} lockstep timeouts"
    )
    assert gcs.relative_alt_m > 1.0, "the vehicle did not hold its hover"
    assert g_ours < 0.10 and g_theirs < 0.10, (ours, theirs)
