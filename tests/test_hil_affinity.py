"""Placing the lockstep ends (atdm_sitl.sim.affinity): policy, per-thread pinning, and what a real
session pins and polls (the simulation thread and the embedded autopilot's HIL thread, nothing else)."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from atdm_sitl.errors import UsageError
from atdm_sitl.sim import affinity
from atdm_sitl.sim.affinity import BUSY_WAIT_S, LockstepPlacement

pytestmark = pytest.mark.skipif(
    not affinity.supported() or len(os.sched_getaffinity(0)) < 2,
    reason="needs sched_setaffinity and at least 2 usable CPUs",
)


def test_auto_spreads_our_own_flight_stacks_on_an_idle_machine_pairs_with_one_core_to_spare_else_nothing():
    allowed = sorted(os.sched_getaffinity(0))
    cores = len(allowed)
    idle, one_spare, busy = cores - 1.5, cores - 1.0, cores + 3.0
    spread = LockstepPlacement(allowed[-1], allowed[-2], BUSY_WAIT_S)
    paired = LockstepPlacement(allowed[-1], allowed[-1], 0.0)
    for stack in ("embedded", "echo"):
        assert affinity.resolve_placement("auto", stack, busy=0.1) == spread
        assert affinity.resolve_placement("auto", stack, busy=idle) == spread
        assert affinity.resolve_placement("auto", stack, busy=idle + 0.01) == paired
        assert affinity.resolve_placement("auto", stack, busy=one_spare) == paired
        assert affinity.resolve_placement("auto", stack, busy=busy) == LockstepPlacement()  # oversubscribed
    for stack in ("px4", "external"):  # not ours: their threading is not ours to decide
        assert affinity.resolve_placement("auto", stack, busy=0.1) == LockstepPlacement()


def test_explicit_policies_apply_whatever_the_load():
    allowed = sorted(os.sched_getaffinity(0))
    busy = len(allowed) + 3.0
    assert affinity.resolve_placement("none", "embedded", busy=0.1) == LockstepPlacement()
    assert affinity.resolve_placement("pair", "embedded", busy=busy) == LockstepPlacement(allowed[-1], allowed[-1])
    assert affinity.resolve_placement("spread", "embedded", busy=busy) == LockstepPlacement(
        allowed[-1], allowed[-2], BUSY_WAIT_S
    )
    # Another flight stack under spread: only the plant's end is pinned and polls.
    assert affinity.resolve_placement("spread", "px4") == LockstepPlacement(allowed[-1], None, BUSY_WAIT_S)
    assert affinity.resolve_placement(allowed[0], "px4", busy=busy) == LockstepPlacement(allowed[0], allowed[0])
    with pytest.raises(UsageError, match="may only use CPUs"):
        affinity.resolve_placement(max(allowed) + 1, "embedded")
    with pytest.raises(UsageError, match="must be one of"):
        affinity.resolve_placement("fast", "embedded")


def test_placement_carries_the_reading_auto_decided_on_and_others_need_none(monkeypatch):
    readings = []
    monkeypatch.setattr(affinity, "busy_cores", lambda: readings.append(0.2) or 0.2)
    assert affinity.resolve_placement("auto", "embedded").busy == 0.2
    assert affinity.resolve_placement("auto", "px4").busy is None  # not ours: nothing to decide on
    assert affinity.resolve_placement("spread", "embedded").busy is None
    assert readings == [0.2]


def test_busy_cores_is_a_share_of_the_usable_cores():
    busy = affinity.busy_cores(0.05)
    assert 0.0 <= busy <= len(os.sched_getaffinity(0))


def test_placement_names_say_what_was_done():
    assert LockstepPlacement().name == "not pinned"
    assert LockstepPlacement(1, 1).name == "paired on core 1"
    assert LockstepPlacement(1, 0, 0.001).name == "spread: plant on core 1, flight stack on core 0, polling 1000 us"


@pytest.mark.parametrize(
    "text, want", [("auto", "auto"), (" NONE ", "none"), ("Spread", "spread"), ("pair", "pair"), ("1", 1)]
)
def test_parse_lockstep_cpu(text, want):
    assert affinity.parse_lockstep_cpu(text) == want


@pytest.mark.parametrize("text", ["", "fast", "-1", "1.5"])
def test_parse_lockstep_cpu_refuses_bad_input(text):
    with pytest.raises(UsageError):
        affinity.parse_lockstep_cpu(text)


def test_thread_pin_confines_the_calling_thread_only_and_restores():
    full = affinity.thread_cpus()
    cpu = max(full)
    seen: dict[str, frozenset[int]] = {}
    release = threading.Event()

    def helper(name: str) -> None:
        seen[name] = affinity.thread_cpus()
        release.wait(5.0)
        seen[name + "_later"] = affinity.thread_cpus()

    before = threading.Thread(target=helper, args=("before",))
    before.start()
    with affinity.ThreadPin(cpu):
        assert affinity.thread_cpus() == {cpu}
        inside = threading.Thread(target=helper, args=("inside",))
        inside.start()
        release.set()
        inside.join(5.0)
    before.join(5.0)
    assert affinity.thread_cpus() == full  # restored
    assert seen["before"] == seen["before_later"] == full  # a helper started earlier is untouched
    assert seen["inside"] == {cpu}  # threads started by a pinned thread inherit its mask (why we pin late)


def _observe_session(tmp_path: Path, vehicle, lockstep_cpu, instance: int):
    """Run a 3 s session with the embedded autopilot; at tick 400 (connected and in lockstep) read
    the simulation thread's cores, the autopilot's pid and every autopilot thread's cores."""
    from atdm_sitl.sim.options import RunOptions
    from atdm_sitl.sim.session import Session

    observed: list[tuple] = []

    class AtTick400:
        ticks = 0

        def on_tick(self, plant) -> None:
            self.ticks += 1
            if self.ticks == 400:
                pid = _autopilot_pid(tmp_path / "run" / "run.log")
                observed.append(
                    (
                        affinity.thread_cpus(),
                        pid,
                        {tid: affinity.thread_cpus(tid) for tid in affinity.thread_ids(pid)},
                        Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0"),
                    )
                )

    options = RunOptions(
        autopilot="embedded", out_dir=tmp_path / "run", instance=instance, duration_s=3.0, lockstep_cpu=lockstep_cpu
    )
    with Session(options, vehicle, observers=[AtTick400()]) as session:
        summary = session.run()
    assert summary.ended_by == "duration" and summary.lockstep_ticks > 100
    assert summary.lockstep_timeouts == 0
    assert observed, "the session never reached 400 ticks"
    return observed[0]


def test_session_pairs_the_simulation_thread_and_the_autopilots_hil_thread_only(tmp_path: Path, vehicle):
    """An explicit core: the simulation thread and the autopilot's main (HIL) thread share it and
    sleep in turn; the autopilot's other threads (ground link) and the caller's thread after the
    session keep every core. ("auto" would not pin on a loaded machine; the CI host may be one.)"""
    full = affinity.thread_cpus()
    cpu = max(full)
    sim_thread, pid, threads, cmdline = _observe_session(tmp_path, vehicle, cpu, 47)
    assert sim_thread == {cpu}
    assert threads[pid] == {cpu}  # the autopilot's HIL loop (its main thread)
    others = [mask for tid, mask in threads.items() if tid != pid]
    assert others and all(mask == full for mask in others)  # ground link etc. untouched
    assert affinity.thread_cpus() == full  # the caller's thread is restored after the session
    assert b"--busy-wait-us" not in cmdline  # paired ends must sleep: polling would starve the other
    assert f"paired on core {cpu}" in (tmp_path / "run" / "run.log").read_text()


def test_session_spread_puts_the_ends_on_two_cores_and_both_poll(tmp_path: Path, vehicle):
    allowed = sorted(affinity.thread_cpus())
    sim_thread, pid, threads, cmdline = _observe_session(tmp_path, vehicle, "spread", 48)
    assert sim_thread == {allowed[-1]}
    assert threads[pid] == {allowed[-2]}
    others = [mask for tid, mask in threads.items() if tid != pid]
    assert others and all(mask == frozenset(allowed) for mask in others)
    assert cmdline[cmdline.index(b"--busy-wait-us") + 1] == str(round(BUSY_WAIT_S * 1e6)).encode()
    assert "spread: plant on core" in (tmp_path / "run" / "run.log").read_text()


def _autopilot_pid(run_log: Path) -> int:
    import re

    m = re.search(r"pid (\d+)\) pinned to core", run_log.read_text())
    assert m, run_log.read_text()[-2000:]
    return int(m.group(1))
